"""SURF on walker_walk: 100 oracle labels (10 a session every 20k steps), 500k steps.

Source: alinlab/SURF README (walker_walk: `max_feedback=100`, `reward_batch=10`,
`inv_label_ratio=100`, `reward_update=1000`, `threshold_u=0.99`, `mu=4`) and
`config/train_PEBBLE_semi_dataaug.yaml` (λ 1, crop window 5, H ± 5, disagreement sampling over
`large_batch` 10 × the queries). Its fit (`semi_train_reward`) is ceil(1000 × labels / 128) Adam
steps a session with no early stop, each on all the labels while they are fewer than 128 (79
steps at 10 labels, 782 at 100): `fit = "iterations"` with `max_epochs` 1000 (before 2026-12-25 this
file ran 1,000 passes, i.e. 1,000 steps, at every session: 12.7× the reference's at 10 labels).
Each session draws 1,000 unlabelled pairs (`inv_label_ratio` × 10): `surf.unlabelled_factor`
100, i.e. 2,000 recent segments. The PEBBLE baseline at the same budget: `walker_walk_pebble_100.py`.
"""

import os

from pbrl_jax import methods
from pbrl_jax.cli import load_module

bpref = load_module(os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpref_pebble.py")).get_config


def get_config():
    c = methods.apply(bpref(env="dmc_walker_walk", budget=100, per_session=10), "surf")
    c.reward_model.fit = "iterations"
    c.reward_model.max_epochs = 1000  # SURF's reward_update
    c.surf.unlabelled_factor = 100  # SURF's inv_label_ratio
    return c
