"""QPA (Hu et al., 2024): PEBBLE + policy-aligned queries and hybrid replay from the newest 200 env
steps per env (half of every SAC batch), temporal crop, one reward model, uniform queries.

    pbrl train --config configs/methods/qpa.py
    pbrl sweep --config configs/methods/qpa.py --grid teacher=oracle,mistake --seeds 4

PrefPPO with the same switches: ``pbrl_jax.methods.apply(pbrl_jax.default_config("ppo"), "qpa")``.
All methods side by side, one compile each:
``pbrl sweep --config configs/arm_reach_pebble.py --grid method=pebble,surf,rune,qpa,rime``.
"""

from pbrl_jax import methods
from pbrl_jax.config import default_config


def get_config():
    c = methods.apply(default_config("sac"), "qpa")
    return c
