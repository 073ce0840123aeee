"""RIME (Cheng et al., 2024): PEBBLE + the denoising discriminator (α = 0.5, β 3 → 1 over 600 passes,
τ = 0.001), with RIME's reward schedule (epoch fit re-selecting before every epoch, 7–10 epochs a
session, stop above 0.98, the learning rate warmed up over the first third of its passes), and
RIME's warm start of the reward model from the pre-training bonus (5 MSE steps per pre-training
SAC update). All of it is the ``rime`` preset (``pbrl_jax.methods``).

    pbrl train --config configs/methods/rime.py
    pbrl sweep --config configs/methods/rime.py --grid teacher=oracle,mistake --seeds 4

PrefPPO with the same switches: ``pbrl_jax.methods.apply(pbrl_jax.default_config("ppo"), "rime")``
(the filter only: PrefPPO has no warm start, ``rime.warm_start`` on is rejected there).
All methods side by side, one compile each:
``pbrl sweep --config configs/arm_reach_pebble.py --grid method=pebble,surf,rune,qpa,rime``.
"""

from pbrl_jax import methods
from pbrl_jax.config import default_config


def get_config():
    return methods.apply(default_config("sac"), "rime")
