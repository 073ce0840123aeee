"""PEBBLE on arm_reach, CPU-sized: 2 seeds × 16 envs, 200k env steps per seed, 400 oracle labels
(1,000 random steps, 9,000 steps of k-NN entropy pre-training, then a session of 40 queries every
10 iterations). `pbrl train --config configs/arm_reach_pebble.py`. GT-SAC baseline on the same
code path: add `--set reward_source=ground_truth`. Traced fields (sweepable without a recompile)
are marked in pbrl_jax/config.py (`pebble_config`)."""

from pbrl_jax.config import default_config


def get_config():
    config = default_config("sac")
    config.lock()
    return config
