"""SURF (Park et al., 2022): PEBBLE + pseudo-labels for confident unlabelled pairs (τ = 0.99, 4 unlabelled
per labelled pair, weight 1) + temporal crop (stored context 5, crop lengths H ± 5).

    pbrl train --config configs/methods/surf.py
    pbrl sweep --config configs/methods/surf.py --grid teacher=oracle,mistake --seeds 4

PrefPPO with the same switches: ``pbrl_jax.methods.apply(pbrl_jax.default_config("ppo"), "surf")``.
All methods side by side, one compile each:
``pbrl sweep --config configs/arm_reach_pebble.py --grid method=pebble,surf,rune,qpa,rime``.
"""

from pbrl_jax import methods
from pbrl_jax.config import default_config


def get_config():
    c = methods.apply(default_config("sac"), "surf")
    return c
