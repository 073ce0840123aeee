"""Real human feedback for pbrl_jax (``--teacher human``): a SQLite label store (``store``), a
local labelling web page (``server``), query-pair videos (``video``), the learner with its
session off the device (``program``) and the host loop that stops it at each feedback session
(``loop``). ``feedback.source = "human"`` is not a registered on-device source: ``pbrl_jax.train``
sends such a config to ``loop.train_human``, whose learner holds no session on device. Host code."""
