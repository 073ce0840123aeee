"""MRN (Liu et al., 2022): PEBBLE + a bi-level step of the reward model every 1,000 env steps while
labels remain — one pseudo SGD step of the critic on the learned reward, then the Bradley–Terry
loss of the pseudo-updated critic's Q on the newest session's labelled pairs (weight 0.1) steps
the reward ensemble's Adam.

    pbrl train --config configs/methods/mrn.py
    pbrl sweep --config configs/methods/mrn.py --grid mrn.outer_weight=0.1,0.5 --seeds 4

PEBBLE only (the step needs a Q-function). Beside the other methods, one compile each:
``pbrl sweep --config configs/arm_reach_pebble.py --grid method=pebble,surf,rune,qpa,rime,mrn``.
"""

from pbrl_jax import methods
from pbrl_jax.config import default_config


def get_config():
    return methods.apply(default_config("sac"), "mrn")
