"""One entry point for every learner: ``make_train(config, env)`` validates the config and
builds the program registered under ``config.learner`` (``program.register_learner``): ``"ppo"``
→ PrefPPO (``prefppo.py``), ``"sac"`` → PEBBLE (``pebble.py``). The program interface and the
registry live in ``program.py``; importing this module registers the built-in learners."""

from __future__ import annotations

from typing import Any

import ml_collections

from pbrl_jax import pebble, prefppo, rlif  # noqa: F401  (the built-in learners register themselves)
from pbrl_jax.human import config as _human_config  # noqa: F401  (the host-only human block, its sources)
from pbrl_jax.program import Program, learner_class, register_learner, registered_learners

__all__ = ["Program", "build", "learner_class", "make_train", "register_learner", "registered_learners"]


def build(config: ml_collections.ConfigDict, env: Any = None):
    """The program of an already validated ``config`` (the host loop validates once, at its
    entry point). ``env``: a brax ``Env`` instance; default ``envs.make(config.env)``."""
    if env is None:
        import envs

        env = envs.make(config.env)
    return learner_class(config.learner)(config, env)


def make_train(config: ml_collections.ConfigDict, env: Any = None):
    """Validate ``config`` and build its program. ``env``: a brax ``Env`` instance; default
    ``envs.make(config.env)``."""
    from pbrl_jax.config import validate_on_device

    validate_on_device(config)
    return build(config, env)
