"""RUNE (Liang et al., 2022): PEBBLE + the ensemble-std exploration bonus β₀ (1 − ρ)^t (β₀ = 0.05,
ρ = 1e-5 per env step).

    pbrl train --config configs/methods/rune.py
    pbrl sweep --config configs/methods/rune.py --grid teacher=oracle,mistake --seeds 4

PrefPPO with the same switches: ``pbrl_jax.methods.apply(pbrl_jax.default_config("ppo"), "rune")``.
All methods side by side, one compile each:
``pbrl sweep --config configs/arm_reach_pebble.py --grid method=pebble,surf,rune,qpa,rime``.
"""

from pbrl_jax import methods
from pbrl_jax.config import default_config


def get_config():
    c = methods.apply(default_config("sac"), "rune")
    return c
