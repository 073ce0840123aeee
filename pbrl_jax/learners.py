"""One entry point for every learner: ``make_train(config, env)`` validates the config and
builds the program of ``config.learner`` (``"ppo"`` → PrefPPO, ``"sac"`` → PEBBLE). Every
program has the same interface:
``init(key, hp)``, ``chunk(state, hp, it0)`` (``eval_every`` iterations then an evaluation; ``it0``
unbatched), ``evaluate``, ``evaluate_random``, ``train(key, hp)``, ``num_chunks``; its traced
hparams come from ``config.hparams_from_config(config)``."""

from __future__ import annotations

from typing import Any

import ml_collections


def make_train(config: ml_collections.ConfigDict, env: Any = None):
    """Validate ``config`` and build its program. ``env``: a brax ``Env`` instance; default
    ``envs.make(config.env)``."""
    from pbrl_jax.config import validate

    validate(config)
    if env is None:
        import envs

        env = envs.make(config.env)
    if config.learner == "sac":
        from pbrl_jax.pebble import Train
    else:
        from pbrl_jax.prefppo import Train
    return Train(config, env)
