"""PbRL methods after PEBBLE, each a switch on the shared feedback / reward machinery: a config
block with a static ``enabled`` and traced coefficients, declared in the method's own module
(``pbrl_jax.configlib``), on for both learners where the paper's mechanism applies. They compose
(e.g. SURF + RIME) and leave the learner bit-for-bit unchanged when off.

- ``crop``: temporal crop augmentation (SURF's TDA, used by SURF's and QPA's presets).
- ``surf``: pseudo-labels for confident unlabelled pairs (SURF).
- ``rime``: denoising discriminator in the reward fit (RIME).
- ``rune``: reward-uncertainty exploration bonus (RUNE).
- ``qpa``: policy-aligned queries and hybrid replay (QPA).

Presets with each paper's settings: ``configs/methods/*.py``.
"""

from pbrl_jax.methods import crop, qpa, rime, rune, surf  # noqa: F401  (each registers itself)
