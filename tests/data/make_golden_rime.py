"""Regenerates tests/data/golden_rime_run.json at commit 59cddb8 (run from that worktree)."""
import json
import os
import sys

sys.path.insert(0, os.path.join(os.getcwd(), "tests"))  # the old commit's tests and code
sys.path.insert(0, os.getcwd())

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_platforms", "cpu")
from conftest import tiny_pebble_config  # noqa: E402

import pbrl_jax  # noqa: E402
from pbrl_jax.config import hparams_from_config  # noqa: E402


def runs(metrics):
    return {k: [float(x).hex() for x in np.asarray(v, np.float64).ravel()] for k, v in metrics.items()}


c = tiny_pebble_config()
c.rime.enabled = True
c.total_env_steps, c.eval_every, c.feedback.session_every, c.feedback.budget = 3200, 20, 10, 160
program = pbrl_jax.make_train(c)
_, m = jax.jit(program.train)(jax.random.PRNGKey(0), hparams_from_config(c))
out = {"jax": jax.__version__, "source_commit": sys.argv[2], "pebble_rime": runs(m)}
json.dump(out, open(sys.argv[1], "w"), indent=1)
print("written", sys.argv[1], len(out["pebble_rime"]))
