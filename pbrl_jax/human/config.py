"""The ``human`` config block (host-only: it never reaches a compiled program) and the checks of a
human-feedback run beyond ``config.validate``."""

from __future__ import annotations

import ml_collections

from pbrl_jax.config import ConfigError, validate
from pbrl_jax.prefppo import first_session


def human_defaults() -> ml_collections.ConfigDict:
    """The ``human`` block (host-side only: nothing here reaches a compiled program)."""
    h = ml_collections.ConfigDict()
    h.host = "127.0.0.1"  # where the labelling page listens (0.0.0.0: every interface)
    h.port = 8765  # 0: any free port (printed)
    h.token = ""  # if set, every request must carry it (?token=… or Authorization: Bearer …)
    h.serve = True  # serve the page from the trainer; False: run `pbrl label --run DIR` yourself
    h.timeout_s = 0.0  # > 0: a session ends this long after it was published once min_answers are in
    h.min_answers = 0  # answers a session needs before its time-out may end it
    h.poll_s = 0.2  # how often the trainer looks for new labels
    h.db = ""  # the SQLite file (default <run dir>/human/labels.sqlite)
    h.width = 240  # video frame size (even)
    h.height = 240
    h.fps = 10.0
    h.camera = "front"  # MuJoCo camera (the arm scenes: front, top)
    return h


def human_block(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """``config.human`` over the defaults (a config without the block gets the defaults)."""
    h = human_defaults()
    given = config.get("human")
    if given is not None:
        unknown = sorted(set(given.keys()) - set(h.keys()))
        if unknown:
            raise ConfigError(f"unknown human.* fields {unknown}; known: {sorted(h.keys())}")
        h.update(given.to_dict())
    return h


def core_config(config: ml_collections.ConfigDict) -> ml_collections.ConfigDict:
    """The learner's config: ``config`` without the host-only ``human`` block, and with the
    on-device source ``"scripted"`` (the human learner never calls it: its sessions are the
    host's), so that ``config.validate`` checks the rest as for any PrefPPO run."""
    d = config.to_dict()
    d.pop("human", None)
    d["feedback"]["source"] = "scripted"
    return ml_collections.ConfigDict(d)


def check(config: ml_collections.ConfigDict) -> None:
    """What a human run needs beyond ``config.validate``."""
    validate(core_config(config))
    h, problems = human_block(config), []
    if config.learner != "ppo":
        problems.append(f"human feedback is built for PrefPPO (learner='ppo'), not {config.learner!r}")
    if config.num_seeds != 1:
        problems.append(f"a human labels one run: num_seeds must be 1, got {config.num_seeds}")
    if config.reward_source != "learned":
        problems.append("human feedback trains on the learned reward (reward_source='learned')")
    if config.learner == "ppo" and first_session(core_config(config)) < 1:
        problems.append("the first session must come after at least one iteration (the pool is empty "
                        "before it): set prefppo.pretrain_steps > 0 or feedback.first_session ≥ 1")
    if h.width % 2 or h.height % 2 or h.width <= 0 or h.height <= 0:
        problems.append(f"human.width and human.height must be even and positive, got {h.width}×{h.height}")
    if h.timeout_s < 0 or h.min_answers < 0 or h.poll_s <= 0 or h.fps <= 0:
        problems.append("human.timeout_s and human.min_answers must be ≥ 0, human.poll_s and fps > 0")
    if problems:
        raise ConfigError("invalid human-feedback config:\n  - " + "\n  - ".join(problems))
