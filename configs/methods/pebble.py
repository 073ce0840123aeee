"""PEBBLE (Lee et al., 2021): the learner as it is — the baseline the other presets switch on.

    pbrl train --config configs/methods/pebble.py
    pbrl sweep --config configs/methods/pebble.py --grid teacher=oracle,mistake --seeds 4

PrefPPO with the same switches: ``pbrl_jax.methods.apply(pbrl_jax.default_config("ppo"), "pebble")``.
All methods side by side, one compile each:
``pbrl sweep --config configs/arm_reach_pebble.py --grid method=pebble,surf,rune,qpa,rime``.
"""

from pbrl_jax import methods
from pbrl_jax.config import default_config


def get_config():
    c = methods.apply(default_config("sac"), "pebble")
    return c
