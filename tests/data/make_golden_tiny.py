"""Regenerates tests/data/golden_tiny_runs.json at commit 2428b99 (run from that worktree)."""
import json
import os
import sys

sys.path.insert(0, os.path.join(os.getcwd(), "tests"))  # the old commit's tests and code
sys.path.insert(0, os.getcwd())

import jax  # noqa: E402
import numpy as np  # noqa: E402

jax.config.update("jax_platforms", "cpu")
import conftest  # noqa: E402
from test_pebble import TinyPebble  # noqa: E402


def runs(metrics):
    return {k: [float(x).hex() for x in np.asarray(v, np.float64).ravel()] for k, v in metrics.items()}


tiny = conftest.Tiny()
pp = runs(tiny.two_seed_run[3])
pb = TinyPebble()
peb = runs(pb.run[1])
out = {"jax": jax.__version__, "source_commit": sys.argv[2], "prefppo_two_seed": pp, "pebble": peb}
json.dump(out, open(sys.argv[1], "w"), indent=1)
print("written", sys.argv[1], len(pp), len(peb))
