"""REED (Metcalf et al., 2023): PEBBLE with the fusion reward model (state and action encoders, one
per member as in REED's ensemble) and, before every session, 20 epochs of the self-predictive (SimSiam-style
"distill") objective on transitions of the replay buffer (plain SGD, lr 1e-3). The contrastive
variant: ``--set reed.variant=contrast`` (NT-Xent, temperature 0.5).

    pbrl train --config configs/methods/reed.py
    pbrl sweep --config configs/methods/reed.py --grid reed.learning_rate=1e-3,1e-2 --seeds 4

PrefPPO with the same switches (REED on its rollout pool):
``pbrl_jax.methods.apply(pbrl_jax.default_config("ppo"), "reed")``.
All methods side by side, one compile each:
``pbrl sweep --config configs/arm_reach_pebble.py --grid method=pebble,surf,rune,qpa,rime,reed``.
"""

from pbrl_jax import methods
from pbrl_jax.config import default_config


def get_config():
    return methods.apply(default_config("sac"), "reed")
