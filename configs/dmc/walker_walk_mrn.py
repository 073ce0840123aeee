"""MRN on walker_walk: 100 oracle labels (10 a session every 20k steps), a bi-level step every
1,000 env steps while labels remain, outer weight 0.1, 500k steps.

Source: RyanLiu112/MRN's README (walker_walk: `actor_lr = critic_lr = 0.0005`,
`num_unsup_steps=9000`, `num_interact=20000`, `max_feedback=100`, `reward_batch=10`,
`reward_update=50`, `feed_type=1`, `num_meta_steps=1000`; `outer_weight: 0.1` in
`config/train_MRN.yaml`), on B-Pref's PEBBLE settings (`bpref_pebble.py`). MRN runs 1M steps:
`--set total_env_steps=1000000 sac.buffer_capacity=1000000`. The baseline at the same budget:
`walker_walk_pebble_100.py`.
"""

import os

from pbrl_jax import methods
from pbrl_jax.cli import load_module

bpref = load_module(os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpref_pebble.py")).get_config


def get_config():
    c = methods.apply(bpref(env="dmc_walker_walk", budget=100, per_session=10), "mrn")
    c.mrn.meta_every = 1000
    c.mrn.reward_batch = 10
    c.mrn.outer_weight = 0.1
    return c
