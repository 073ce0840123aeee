"""The once-called programs' compile options (``compiled.compile_options``): init and evaluate at
LLVM level 1 on CPU, the chunk at XLA's defaults, ``XLA_FLAGS`` left to win; and level 1 computes
init's and evaluate's outputs bit for bit as XLA's defaults do."""

import jax
import numpy as np
from conftest import XLA_DEFAULTS, tiny_config

from pbrl_jax import learners
from pbrl_jax.config import hparams_from_config
from pbrl_jax.engine import compiled, grid


def test_only_the_once_programs_get_options_and_xla_flags_win(monkeypatch):
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_use_fusion_emitters=false")
    assert compiled.compile_options("init") == {"xla_backend_optimization_level": 1}
    assert compiled.compile_options("evaluate") == {"xla_backend_optimization_level": 1}
    assert compiled.compile_options("chunk") == {}
    # a caller's level (the suite's own FAST_XLA_FLAGS set 0) is not overridden
    monkeypatch.setenv("XLA_FLAGS", "--xla_backend_optimization_level=0")
    assert compiled.compile_options("init") == {}
    monkeypatch.delenv("XLA_FLAGS")
    assert compiled.compile_options("evaluate") == {"xla_backend_optimization_level": 1}


def test_level_one_gives_init_and_evaluate_bit_for_bit():
    config = tiny_config()
    program = learners.build(config, None)
    n = config.num_seeds
    runs = compiled.runs_sharding()
    put = lambda tree: jax.tree.map(lambda x: compiled.to_global(np.asarray(x), runs), tree)
    hp = put(grid.stack_hparams([hparams_from_config(config)] * n))
    keys = put(np.asarray(grid.seed_keys(config, n)))
    lowered = compiled.lowered_programs(program, hp, keys, n)
    outs = {}
    for label, level in (("defaults", XLA_DEFAULTS), ("once", {**XLA_DEFAULTS, **compiled.ONCE_CPU_OPTIONS})):
        init = lowered["init"]().compile(level)
        evaluate = lowered["evaluate"]().compile(level)
        ts = init(keys, hp)
        use_random = jax.device_put(np.bool_(False), evaluate.input_shardings[0][2])
        outs[label] = (jax.tree.leaves(ts), evaluate(ts, keys, use_random))
    level = "xla_backend_optimization_level"
    assert compiled.ONCE_CPU_OPTIONS[level] < XLA_DEFAULTS[level]
    # Not vacuous: at level 0 (the suite's own flags) 5 of these 106 outputs differ in their bits
    # (jax 0.10.2, 2 CPU cores); the fusion emitters off or fast math also change them.
    (ts0, ev0), (ts1, ev1) = outs["defaults"], outs["once"]
    assert len(ts0) == len(ts1) > 10
    for a, b in zip(ts0, ts1, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert set(ev0) == set(ev1) >= {"gt_return"}
    for k in ev0:
        np.testing.assert_array_equal(np.asarray(ev0[k]), np.asarray(ev1[k]))
