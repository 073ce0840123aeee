"""PEBBLE on the DeepMind Control Suite at B-Pref's settings (the base of every `configs/dmc/` file).

Source: B-Pref (Lee et al., NeurIPS 2021 Datasets & Benchmarks) / PEBBLE (Lee et al., ICML 2021),
the reference code rll-research/BPref at f3ece2e: `scripts/walker_walk/1000/oracle/run_PEBBLE.sh`,
`config/train_PEBBLE.yaml`, `config/agent/sac.yaml` (read for `docs/published_results.md`).

- Task: `dmc_walker_walk` (MuJoCo Playground's MJX port of dm_control's walker-walk), 1,000-step
  episodes at action repeat 1 (dmc2gym's default, which B-Pref uses).
- SAC: 2 × 1024 ReLU, batch 1024, actor and critic lr 5e-4 (walker/cheetah scripts), α lr 1e-4,
  initial temperature 0.1, τ 0.005, target every 2 updates, γ 0.99; one env per seed and one
  update per env step (`utd = 1`); the buffer holds the whole run.
- PEBBLE: 1,000 random steps, 9,000 steps of unsupervised pre-training on the k-NN (k = 5) state
  entropy, then the critic reset and 100 extra updates.
- Reward model: 3 members × 3 × 256 LeakyReLU, Adam 3e-4, batch 128, up to 50 epochs a session
  (`reward_update = 50`), stopping at 97 % training accuracy.
- Feedback: segments of 50 steps, 1,000 labels in sessions of 100 every 20,000 env steps,
  disagreement sampling over 10 × 100 candidates (the first session uniform), candidates from the
  newest 100 episodes (100,000 steps of the one env).
- Reset states drawn once an episode (`fresh_per_episode`), not every unroll: exact here, as DMC
  episodes end only at the time limit (runs 13–16 on walker drew them every unroll).
- 500,000 env steps a seed; evaluation every 10,000 steps over 10 episodes of the deterministic
  policy, the true episode return (0–1,000) as the papers report it.

Where pbrl_jax differs from the reference on these settings (docs/methods.md "DMC" lists them):
the env steps of an iteration (`rollout_length` = 50) are collected before its 50 updates, not
interleaved one by one; the reward model standardises its inputs per session (`renormalize =
refit`; B-Pref feeds raw observations); the k-NN bonus looks at `knn_samples` buffered states, not
the whole buffer; skip/equal thresholds use ε × margin in every session (B-Pref: ε² after the first).

`--set reward_source=ground_truth` gives GT-SAC on the same code path (B-Pref's SAC upper bound
uses 5,000 random steps instead of 1,000: `configs/dmc/walker_walk_sac.py`, `cheetah_run_sac.py`).
"""

from pbrl_jax.config import default_config

EPISODE = 1000
ROLLOUT = 50  # env steps (and SAC updates) per iteration


def get_config(env: str = "dmc_walker_walk", steps: int = 500_000, budget: int = 1000, per_session: int = 100,
               sac_lr: float = 5e-4):
    c = default_config("sac")
    c.env = env
    c.episode_length = EPISODE
    c.num_seeds = 5
    c.num_envs = 1
    c.rollout_length = ROLLOUT
    c.stagger_episodes = False  # one env: its episode starts at step 0
    # DMC episodes end only at the time limit, so one draw of reset states an episode is exact; it
    # matters where a reset is costly (Playground's cheetah settles 200 physics steps) and an unroll
    # short (DMC_ENVS=10: 5 steps)
    c.fresh_per_episode = True
    c.total_env_steps = steps
    c.eval_every = 10_000 // ROLLOUT
    c.num_eval_envs = 10
    c.sac.hidden = (1024, 1024)
    c.sac.batch_size = 1024
    c.sac.actor_lr = c.sac.critic_lr = sac_lr
    c.sac.alpha_lr = 1e-4
    c.sac.init_temperature = 0.1
    c.sac.tau = 0.005
    c.sac.target_update_every = 2
    c.sac.gamma = 0.99
    c.sac.utd = 1.0
    c.sac.buffer_capacity = steps
    c.pebble.random_steps = 1000
    c.pebble.pretrain_steps = 9000
    c.pebble.knn_k = 5
    c.pebble.reset_update = 100
    c.reward_model.ensemble_size = 3
    c.reward_model.hidden = (256, 256, 256)
    c.reward_model.learning_rate = 3e-4
    c.reward_model.batch_size = 128
    c.reward_model.fit = "epochs"
    c.reward_model.max_epochs = 50
    c.reward_model.stop_accuracy = 0.97
    c.feedback.segment_length = 50
    c.feedback.budget = budget
    c.feedback.queries_per_session = per_session
    c.feedback.session_every = 20_000 // ROLLOUT
    c.feedback.query_method = "disagreement"
    c.feedback.candidates_factor = 10
    c.feedback.query_window = 100 * EPISODE
    return c
