"""PrefPPO on walker_walk at B-Pref's settings: 1,000 oracle labels, 100 a session, 4M env steps.

Source: rll-research/BPref at f3ece2e, `scripts/walker_walk/1000/oracle/run_PrefPPO.sh`
(`train_PrefPPO.py --lr 0.00005 --batch-size 64 --n-envs 32 --ent-coef 0.0 --n-steps 500
--total-timesteps 4000000 --num-layer 3 --hidden-dim 256 --clip-init 0.4 --gae-lambda 0.92
--re-feed-type 1 --re-segment 50 --unsuper-step 32000 --unsuper-n-epochs 50 --re-max-feed 1000
--re-batch 100`) and `train_PrefPPO.py`'s defaults for what the script leaves out (`--n-epochs 20`,
`--re-update 100`, `--re-large-batch 10`, SB3's γ 0.99, value coefficient 0.5, gradient clip 0.5,
tanh MLPs for policy and value).

- 32 envs a seed, 500 steps each per PPO iteration: one iteration is 16,000 env steps, 250 in 4M.
- PPO: separate 3 × 256 tanh policy and value networks, lr 5e-5, 20 epochs of minibatches of 64
  (250 minibatches an iteration), clip 0.4, GAE λ 0.92, γ 0.99, no entropy bonus.
- Unsupervised pre-training on the k-NN state entropy for 32,000 env steps (2 iterations).
- Reward model: 3 members × 3 × 256, Adam 3e-4, batch 100 (B-Pref's `mb_size = re_batch`), up to
  100 epochs a session with PEBBLE's 97 % early stop.
- Feedback: segments of 50, 100 disagreement queries a session among 10 × 100 candidates, a session
  every iteration (16,000 steps: the script's interval is its `$1`, not given; 16,000 is
  `--re-num-interaction`'s default) until the 1,000 labels are spent; the query pool holds the
  newest 100 episodes' segments (2,000).
- Evaluation every 4 iterations (64,000 steps) over 10 episodes of the deterministic policy.

Where this differs from the reference (docs/methods.md, "The DeepMind Control Suite settings"):
no gSDE exploration (`use_sde=1`, resampled every 4 steps: here a state-independent Gaussian), the
clip range held at 0.4 (SB3 decays it linearly to 0 over the run), and the pre-training's epochs
are PPO's 20 (the reference: 50). Observations are normalised by a running mean and std, as
`VecNormalize(norm_reward=False)` does.

`--set reward_source=ground_truth` gives B-Pref's PPO baseline (`scripts/walker_walk/run_ppo.sh`,
the same PPO settings) on the same code path.
"""

from pbrl_jax.config import default_config

EPISODE = 1000
ITER = 32 * 500  # env steps a PPO iteration


def get_config():
    c = default_config("ppo")
    c.env = "dmc_walker_walk"
    c.episode_length = EPISODE
    c.num_seeds = 5
    c.num_envs = 32
    c.rollout_length = 500
    c.stagger_episodes = False  # SB3's vector envs all start at step 0
    c.total_env_steps = 4_000_000
    c.eval_every = 4
    c.num_eval_envs = 10
    c.ppo.hidden = (256, 256, 256)
    c.ppo.activation = "tanh"
    c.ppo.learning_rate = 5e-5
    c.ppo.epochs = 20
    c.ppo.num_minibatches = ITER // 64
    c.ppo.entropy_coef = 0.0
    c.ppo.clip_eps = 0.4
    c.ppo.gae_lambda = 0.92
    c.ppo.gamma = 0.99
    c.ppo.value_coef = 0.5
    c.ppo.max_grad_norm = 0.5
    c.prefppo.pretrain_steps = 32_000
    c.reward_model.ensemble_size = 3
    c.reward_model.hidden = (256, 256, 256)
    c.reward_model.learning_rate = 3e-4
    c.reward_model.batch_size = 100
    c.reward_model.fit = "epochs"
    c.reward_model.max_epochs = 100
    c.reward_model.stop_accuracy = 0.97
    c.feedback.segment_length = 50
    c.feedback.budget = 1000
    c.feedback.queries_per_session = 100
    c.feedback.query_method = "disagreement"
    c.feedback.candidates_factor = 10
    c.feedback.first_session = 0
    c.feedback.session_every = 1
    c.feedback.segments_per_iter = ITER // 50
    c.feedback.pool_capacity = 100 * EPISODE // 50
    return c
