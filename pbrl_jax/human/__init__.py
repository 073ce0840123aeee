"""Real human feedback for pbrl_jax (``--teacher human``): a SQLite label store (``store``), a
local labelling web page (``server``), query-pair videos (``video``) and the host loop that
stops the learner at each feedback session (``loop``). Host code; nothing here is traced."""
