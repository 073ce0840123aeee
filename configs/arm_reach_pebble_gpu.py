"""PEBBLE on arm_reach for one GPU: 16 seeds × 32 envs in one vmapped program, 512k env steps
per seed, 1,000 oracle labels per seed (20 sessions of 50, disagreement sampling, one every 40
iterations = 12,800 env steps after pre-training), SAC 256 × 256 with batch 512 and 4 gradient
updates per env step (40 a 10-step iteration, 64k per seed), reference-sized reward ensemble (3 × 256).
GT-SAC baseline: `--set reward_source=ground_truth`."""

from pbrl_jax.config import default_config


def get_config():
    c = default_config("sac")
    c.num_seeds = 16
    c.num_envs = 32
    c.rollout_length = 10
    c.total_env_steps = 500_000  # rounded up to 32 chunks of 50 iterations = 512,000
    c.eval_every = 50
    c.num_eval_envs = 64
    c.sac.hidden = (256, 256)
    c.sac.batch_size = 512
    c.sac.utd = 4.0
    c.sac.buffer_capacity = 512_000  # the whole run: nothing is evicted
    c.reward_model.hidden = (256, 256, 256)
    c.reward_model.batch_size = 128
    c.reward_model.updates_per_session = 200
    c.feedback.budget = 1000
    c.feedback.queries_per_session = 50
    c.feedback.session_every = 40
    c.feedback.query_window = 400  # ≈ the last 128 episodes of all envs
    c.lock()
    return c
