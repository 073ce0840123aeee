"""The B-Pref teacher table with PEBBLE on one GPU: the six scripted teachers × 8 seeds = 48 runs
of configs/arm_reach_pebble_gpu.py (32 envs, 512k env steps and 1,000 labels per run, SAC 2 × 256
at 4 updates per env step) in ONE compiled program:

    pbrl sweep --config configs/bpref_teachers_pebble.py

Teacher fields are traced, so the teacher axis costs no recompile; GRID and SEEDS are the
defaults of `pbrl sweep` for this file."""

import os

from pbrl_jax.cli import load_config

GRID = {"teacher": ["oracle", "stochastic", "myopic", "mistake", "skip", "equal"]}
SEEDS = 8


def get_config():
    c = load_config(os.path.join(os.path.dirname(os.path.abspath(__file__)), "arm_reach_pebble_gpu.py"))
    c.num_seeds = SEEDS
    c.reward_model.fit = "epochs"  # B-Pref's reward schedule, early stop at 97 % training accuracy
    c.reward_model.max_epochs = 50
    return c
