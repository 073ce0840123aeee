"""QPA on walker_walk: 100 oracle labels (10 a session every 20k steps), 500k steps.

Source: huxiao09/QPA `run_QPA.sh` and `config/train_QPA.yaml`: one reward model, queries drawn
uniformly from the newest 10 episodes (`max_reward_buffer_size = 10`: 10,000 steps of the one env;
with N envs a seed the window must be 10,000 / N steps per env, `benchmarks/dmc_gpu.sh` sets it),
hybrid replay with half of each SAC batch from the same window (`her_ratio = 0.5`). Its DMC fit
(`train_reward_iter`) is ceil(2000 × labels / 128) Adam steps, each on all the labels while they
are fewer than 128, ending early once the accuracy pooled over the session's steps reaches 0.98:
`fit = "iterations"`, `max_epochs` 2000, `iteration_stop`, `stop_accuracy` 0.98 (before 2026-12-25 this
file ran 2,000 passes with no stop). QPA's DMC augmentation is 20 crops of 35–45 steps inside the
segment; pbrl_jax's `crop` stores 5 steps of context and crops H ± 5 once per fit step
(docs/methods.md says how they differ).
"""

import os

from pbrl_jax import methods
from pbrl_jax.cli import load_module

bpref = load_module(os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpref_pebble.py")).get_config


def get_config():
    c = methods.apply(bpref(env="dmc_walker_walk", budget=100, per_session=10), "qpa")
    c.qpa.window = 10_000
    c.qpa.hybrid_fraction = 0.5
    r = c.reward_model
    r.fit, r.max_epochs, r.iteration_stop, r.stop_accuracy = "iterations", 2000, True, 0.98
    return c
