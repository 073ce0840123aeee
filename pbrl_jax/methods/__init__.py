"""PbRL methods after PEBBLE, each a switch on the shared feedback / reward machinery: a config
block with a static ``enabled`` and traced coefficients, declared in the method's own module
(``pbrl_jax.config.components``), on for both learners where the paper's mechanism applies. They compose
(e.g. SURF + RIME) and leave the learner bit-for-bit unchanged when off.

- ``crop``: temporal crop augmentation (SURF's TDA, used by SURF's and QPA's presets).
- ``surf``: pseudo-labels for confident unlabelled pairs (SURF).
- ``rime``: denoising discriminator in the reward fit, and (PEBBLE) the warm start of the reward
  model from the pre-training bonus (RIME).
- ``rune``: reward-uncertainty exploration bonus (RUNE).
- ``qpa``: policy-aligned queries and hybrid replay (QPA).
- ``mrn``: (PEBBLE) the bi-level step of the reward model through a pseudo-updated critic (MRN).
- ``reed``: self-predictive (next-state) representations of the reward model's shared state and
  action encoders, trained on unlabelled transitions before the sessions (REED).

Presets with each paper's settings: ``configs/methods/*.py``.
"""

from pbrl_jax.methods import crop, mrn, qpa, reed, rime, rune, surf  # noqa: F401  (each registers itself)


def _pebble(c):
    return c


def _surf(c):
    c.surf.enabled = c.crop.enabled = True  # SURF = pseudo-labels + temporal crop
    return c


def _rune(c):
    c.rune.enabled = True
    return c


RIME_LEAST_REWARD_UPDATE = 5  # RIME's Meta-World scripts (reward_update 10, early stop at acc > 0.98)


def _rime(c):
    c.rime.enabled = True
    c.rime.warm_start = c.learner == "sac"  # RIME's warm start needs PEBBLE's pre-training
    # RIME's reward schedule (Meta-World): ≤ 10 passes a session, re-selecting before each, the
    # early stop at accuracy > 0.98 only once `epoch > least` (epochs counted from 0), i.e. from
    # the (least + 2)-th pass on; the learning rate warms up over its
    # int(max_feedback / reward_batch × least / 3 + 0.5) passes.
    r, least = c.reward_model, RIME_LEAST_REWARD_UPDATE
    r.fit, r.max_epochs, r.min_epochs, r.stop_accuracy = "epochs", 10, least + 2, 0.98
    c.rime.lr_warmup_passes = float(int(c.feedback.budget / c.feedback.queries_per_session * least / 3 + 0.5))
    return c


def _qpa(c):
    c.qpa.enabled = c.crop.enabled = True  # QPA's data augmentation is the temporal crop
    c.reward_model.ensemble_size = 1  # QPA: a single reward model …
    c.feedback.query_method = "uniform"  # … and queries drawn uniformly from the policy-aligned window
    return c


def _mrn(c):
    if c.learner != "sac":
        raise ValueError(f"MRN steps the reward model through PEBBLE's critic (learner 'sac'); learner "
                         f"{c.learner!r} has no Q-function")
    c.mrn.enabled = True
    # MRN's reward_batch is both its session size and the outer loss's newest labelled pairs
    c.mrn.reward_batch = min(c.feedback.queries_per_session, c.feedback.budget)
    return c


def _reed(c):
    c.reed.enabled = True
    c.reward_model.architecture = "fusion"  # REED's state and action encoders feed the trunks
    # one encoder per member, as REED's ensemble has: with one shared by all, the self-predictive
    # updates pushed whole ensembles into the tanh-saturation trap (results/methods_cpu/reed_fit/)
    c.reward_model.shared_encoder = False
    return c


# name -> the switches it sets on a config (learner and sizes untouched); "a+b" composes
PRESETS = {"pebble": _pebble, "surf": _surf, "rune": _rune, "rime": _rime, "qpa": _qpa, "mrn": _mrn,
           "reed": _reed}


# presets of some learners only (the rest apply to both)
PRESET_LEARNERS = {"mrn": ("sac",)}


def preset_applies(name: str, learner: str) -> bool:
    """Whether the preset ``name`` exists for ``learner`` (MRN: PEBBLE's only)."""
    return learner in PRESET_LEARNERS.get(name, (learner,))


def apply(config, name: str):
    """A copy of ``config`` with the method preset ``name`` (``PRESETS``; ``"surf+rime"``
    composes presets left to right). ``"pebble"``/``"prefppo"``: the learner as it is."""
    import ml_collections

    c = ml_collections.ConfigDict(config.to_dict())
    for part in name.split("+"):
        part = "pebble" if part == "prefppo" else part
        if part not in PRESETS:
            raise ValueError(f"unknown method {part!r}; choose from {sorted(PRESETS)} (or 'a+b')")
        c = PRESETS[part](c)
    return c
