"""REED on walker_walk with 500 oracle labels (50 a session every 20k steps, 10 sessions), 500k steps:
`walker_walk_reed_50.py`'s REED settings (source and differences there) at PEBBLE's budget of
REED's comparison. The PEBBLE baseline: `bpref_pebble.py`'s `get_config(budget=500, per_session=50)`.
"""

import os

from pbrl_jax.cli import load_module

HERE = os.path.dirname(os.path.abspath(__file__))
reed = load_module(os.path.join(HERE, "walker_walk_reed_50.py")).get_config


def get_config():
    return reed(budget=500, per_session=50)
