"""PrefPPO on arm_reach for one GPU: 4 seeds × 4096 envs in one vmapped program, 1,000 oracle
labels per seed (20 sessions of 50, disagreement sampling), reference-sized reward ensemble
(3 × 256 LeakyReLU, batch 128). Ground-truth baseline on the same budget:
`pbrl train --config configs/arm_reach_prefppo_gpu.py --set reward_source=ground_truth`."""

from pbrl_jax.config import default_config


def get_config():
    c = default_config()
    c.num_seeds = 4
    c.num_envs = 4096
    c.rollout_length = 50
    c.total_env_steps = 20_480_000  # 100 iterations of 4096 × 50
    c.eval_every = 10
    c.num_eval_envs = 256
    c.ppo.hidden = (128, 128)
    c.ppo.num_minibatches = 32
    c.ppo.epochs = 4
    c.ppo.learning_rate = 1e-3
    c.reward_model.hidden = (256, 256, 256)
    c.reward_model.batch_size = 128
    c.reward_model.updates_per_session = 200
    c.feedback.budget = 1000
    c.feedback.queries_per_session = 50
    c.feedback.session_every = 4
    c.feedback.segments_per_iter = 1024
    c.feedback.pool_capacity = 8192
    c.lock()
    return c
