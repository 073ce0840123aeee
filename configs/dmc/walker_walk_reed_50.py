"""REED on walker_walk with 50 oracle labels (5 a session every 20k steps, 10 sessions), 500k steps.

Source: apple/ml-reed `reed/experiment_configs/tasks/walker_walk.yaml` (`distillation_reed`:
SGD lr 1e-3, 20 epochs, batch 12, state / action embeddings 20 / 10; `contrastive_reed`: the same
with the NT-Xent loss at temperature 0.5) and `train_REED.yaml` (`sfc_train_interval` 1, 80 / 20
train / validation split, 3 × 256 trunk, tanh head). REED's paper sets 50 labels beside PEBBLE's
500 on walker_walk. Per REED update we draw 10,000 transitions of the replay buffer (REED: the
whole buffer; docs/methods.md "REED"). The PEBBLE baseline: `bpref_pebble.py` with the same
budget (`get_config(budget=50, per_session=5)`). Contrastive: `--set reed.variant=contrast`.
`walker_walk_reed_500.py` is this file's `get_config(budget=500, per_session=50)`.
"""

import os

from pbrl_jax import methods
from pbrl_jax.cli import load_module

bpref = load_module(os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpref_pebble.py")).get_config


def get_config(budget: int = 50, per_session: int = 5):
    c = methods.apply(bpref(env="dmc_walker_walk", budget=budget, per_session=per_session), "reed")
    c.reed.epochs = 20
    c.reed.batch_size = 12
    c.reed.transitions = 10_000
    c.reed.learning_rate = 1e-3
    c.reed.temperature = 0.5
    c.reward_model.state_embed, c.reward_model.action_embed = 20, 10
    return c
