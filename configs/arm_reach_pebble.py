"""PEBBLE on arm_reach, CPU-sized: 2 seeds × 16 envs, 100k env steps per seed, 400 oracle labels
(1,000 random steps, 9,000 steps of k-NN entropy pre-training, then a session of 40 queries every
25 iterations = 4,000 env steps), SAC 2 × 128 with 4 updates per env step.

    pbrl train --config configs/arm_reach_pebble.py
    pbrl train --config configs/arm_reach_pebble.py --set reward_source=ground_truth   # GT-SAC

Traced fields (sweepable without a recompile) are each component's `traced` (`pbrl_jax.config.traced_fields`)."""

from pbrl_jax.config import default_config


def get_config():
    config = default_config("sac")
    config.lock()
    return config
