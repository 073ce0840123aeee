"""Shared, session-scoped compiled programs: XLA compiles dominate the suite's time on CPU."""

import functools
import json
import os
import shutil
import tempfile

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import pbrl_jax
from pbrl_jax.config import hparams_from_config
from pbrl_jax.engine import compile_cache
from pbrl_jax.learners import prefppo

jax.config.update("jax_platforms", "cpu")

# XLA:CPU spends most of a compile in LLVM, and the suite's programs are small: it compiles them
# without LLVM's optimisations and with XLA:CPU's older elemental emitters instead of its MLIR
# fusion emitters (``FAST_XLA_FLAGS``, set for the whole run, subprocesses included): measured on
# 2 CPU cores, the tiny PrefPPO train compiles in 6.4 CPU s instead of 12.8 (O0 alone) and 26
# (XLA's defaults), an MJX arm task's rollout in 6.3 instead of 11.6
# (benchmarks/results/suite_xla_flags_cpu.json), and runs up to 2x slower. Programs whose bits are
# compared with golden runs (made with XLA's defaults) or that run long jit with
# ``compiler_options=XLA_DEFAULTS``.
FAST_XLA_FLAGS = ("--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true "
                  "--xla_cpu_use_fusion_emitters=false")
XLA_DEFAULTS = {"xla_backend_optimization_level": 3, "xla_llvm_disable_expensive_passes": False,
                "xla_cpu_use_fusion_emitters": True}
# The fusion emitters alone, at the fast flags' level 0: for a program whose test compares two
# outputs of it bit for bit that the elemental emitters compute in two fusions rounded apart
# (1 ulp: the human learner's render pool against its segment pool).
FUSION_EMITTERS = {"xla_cpu_use_fusion_emitters": True}


def pytest_configure(config):
    """``FAST_XLA_FLAGS`` (unless ``XLA_FLAGS`` already sets the optimisation level) and one
    compilation-cache directory for the whole run, both set before pytest-xdist starts its workers
    and before any backend starts, so that every worker and every subprocess a test starts
    inherits them: a program one worker has compiled, the other loads. The cache is removed at the
    end of the run."""
    if hasattr(config, "workerinput"):
        return  # a worker: it inherits the controller's environment
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_backend_optimization_level" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {FAST_XLA_FLAGS}".strip()
    if compile_cache.ENV_VAR in os.environ:
        return  # set outside
    path = tempfile.mkdtemp(prefix="pbrl_jax_test_xla_cache_")
    os.environ[compile_cache.ENV_VAR] = path
    config.add_cleanup(lambda: shutil.rmtree(path, ignore_errors=True))


REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUITE_TIMES = os.path.join(REPO, "benchmarks", "results", "suite_time_cpu.json")


def pytest_collection_modifyitems(config, items):
    """The test files in the order of their measured CPU seconds, the costliest first
    (``SUITE_TIMES``, written by ``benchmarks/suite_time.py``; files it does not name after them,
    in collection order), each file's tests in their own order. pytest-xdist's ``--dist loadfile``
    (with ``--no-loadscope-reorder``) hands the files out in this order, so the long ones start
    first and the two workers finish together instead of one waiting on a long file dealt last."""
    try:
        with open(SUITE_TIMES) as f:
            cost = {path: row["cpu_s"] for path, row in json.load(f)["files"].items()}
    except (OSError, ValueError, KeyError, TypeError):
        return
    first = {}
    for i, item in enumerate(items):
        first.setdefault(item.nodeid.split("::")[0], i)

    def key(item):
        path = item.nodeid.split("::")[0]
        return -cost.get(path, 0.0), first[path]

    items.sort(key=key)


@pytest.fixture(scope="session", autouse=True)
def suite_compile_cache():
    """One persistent compilation cache for the whole session, shared with the subprocesses
    that tests start (CLI runs, killed-and-resumed runs), so a program the suite has compiled
    once is loaded, not compiled again. ``PBRL_JAX_CACHE_DIR`` set outside points it at a
    directory that outlives the session (or ``off``). What each test proves does not depend on
    it: reuse is checked by trace counts and cache events, not by compile times.

    Whole compiled programs (``compile_cache.load_programs``) are loaded only in the subprocesses:
    in this process tests count traces of programs they expect to be built, and some swap a
    program's pieces at run time, which no source digest sees; test_compile_cache.py turns them
    on where it tests them."""
    compile_cache.executables_enabled = False
    return compile_cache.enable()


def tiny_config():
    """PrefPPO on point_mass with every size small (a few seconds to compile)."""
    c = pbrl_jax.default_config()
    c.env = "point_mass"
    c.num_seeds = 2
    c.num_envs = 8
    c.episode_length = 20
    c.rollout_length = 20
    c.total_env_steps = 8 * 20 * 8  # 8 iterations
    c.eval_every = 4
    c.num_eval_envs = 4
    c.ppo.hidden = (16, 16)
    c.ppo.num_minibatches = 2
    c.ppo.epochs = 2
    c.reward_model.hidden = (16, 16)
    c.reward_model.batch_size = 8
    c.reward_model.updates_per_session = 5
    c.feedback.budget = 12  # not a multiple of the session size: the last session is partial
    c.feedback.queries_per_session = 5
    c.feedback.session_every = 2
    c.feedback.segment_length = 10
    c.feedback.segments_per_iter = 8
    c.feedback.pool_capacity = 32
    c.feedback.candidates_factor = 4
    c.prefppo.pretrain_steps = 8 * 20  # one iteration of k-NN pre-training: sessions at 1, 3, 5
    c.prefppo.knn_samples = 32
    return c


def tiny_pebble_config():
    """PEBBLE on point_mass, small enough to learn in a few seconds after compiling."""
    c = pbrl_jax.default_config("sac")
    c.env = "point_mass"
    c.num_seeds = 1
    c.num_envs = 8
    c.episode_length = 50
    c.rollout_length = 10
    c.total_env_steps = 32_000  # 400 iterations
    c.eval_every = 50
    c.num_eval_envs = 16
    c.sac.hidden = (64, 64)
    c.sac.batch_size = 128
    c.sac.buffer_capacity = 16_000
    c.pebble.random_steps = 400
    c.pebble.pretrain_steps = 1_600
    c.pebble.knn_samples = 256
    c.reward_model.hidden = (64, 64, 64)
    c.reward_model.batch_size = 32
    c.reward_model.updates_per_session = 200
    c.feedback.budget = 390  # 4 × 80 + 70: the last session is partial
    c.feedback.queries_per_session = 80
    c.feedback.session_every = 20
    c.feedback.segment_length = 25
    c.feedback.query_window = 200
    return c


# --- golden runs (tests/data/, tests/data/README.md) ---------------------------------------------
DATA = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data")


def golden_runs(metrics: dict) -> dict:
    return {k: [float(x).hex() for x in np.asarray(v, np.float64).ravel()] for k, v in metrics.items()}


def assert_equals_a_golden_variant(path: str, now: dict[str, dict]) -> None:
    """``now`` (``{run name: golden_runs(metrics)}``) equals, bit for bit on every metric the golden
    file holds, the runs of one of its ``variants``: the old code's runs, each made on one kind of
    machine (XLA's CPU code, and so float rounding, differs between machines; see
    tests/data/README.md). Skips on another JAX version."""
    golden = json.load(open(path))
    if golden["jax"] != jax.__version__:
        pytest.skip(f"golden runs are from JAX {golden['jax']}; bitwise equality needs the same version")
    misses = []
    for variant in golden["variants"]:
        bad = []
        for name, now_run in now.items():
            then = variant[name]
            assert set(then) <= set(now_run)  # metrics added since (e.g. ``effort``) are new columns
            bad += [f"{name}.{k}" for k in then if now_run[k] != then[k]]
        if not bad:
            return
        misses.append(f"{variant['machine']}: {', '.join(bad)}")
    pytest.fail("matches no golden variant (a code change, or a kind of machine without a variant: "
                "tests/data/README.md says how to make one)\n" + "\n".join(misses))


def stack(tree, n):
    return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + jnp.shape(x)), tree)


class Tiny:
    """The tiny program with its jitted pieces, built once per session."""

    def __init__(self):
        self.config = tiny_config()
        self.program = pbrl_jax.make_train(self.config)
        self.hparams = hparams_from_config(self.config)
        self.trace_count = 0

        def counted_train(key, hp):
            self.trace_count += 1
            return self.program.train(key, hp)

        self.train = jax.jit(counted_train)  # FAST_XLA_FLAGS: no golden bits compared
        self.train_vmapped = jax.jit(jax.vmap(self.program.train), compiler_options=XLA_DEFAULTS)

    @functools.cached_property
    def two_seed_run(self):
        """(keys, hparams, final state, metrics) of the vmapped train over 2 seeds."""
        keys = jax.random.split(jax.random.PRNGKey(0), 2)
        hps = stack(self.hparams, 2)
        state, metrics = self.train_vmapped(keys, hps)
        return keys, hps, state, metrics


@pytest.fixture(scope="session")
def tiny():
    return Tiny()


class TinyPebble:
    """The tiny PEBBLE program and its jitted train, built once per session."""

    def __init__(self):
        self.config = tiny_pebble_config()
        self.program = pbrl_jax.make_train(self.config)
        self.hparams = hparams_from_config(self.config)
        self.trace_count = 0

        def counted(key, hp):
            self.trace_count += 1
            return self.program.train(key, hp)

        self.train = jax.jit(counted, compiler_options=XLA_DEFAULTS)  # golden bits; 400 iterations

    @functools.cached_property
    def run(self):
        return self.train(jax.random.PRNGKey(0), self.hparams)

    @functools.cached_property
    def initial_state(self):
        """``program.init(PRNGKey(0), hparams)``, compiled once (eager, the op-by-op init costs
        ~20 s on CPU)."""
        return jax.jit(self.program.init)(jax.random.PRNGKey(0), self.hparams)

    def initial_state_for(self, program, hp):
        """``program.init(PRNGKey(0), hp)`` for a program of the tiny config with methods switched
        on (same sizes, same init keys): the shared initial state with the program's own fit-hook
        and learner-hook states, checked against the program's init structure."""
        ts = self.initial_state.replace(fit_state=program.fb.init_hook_states(),
                                        hook_states=tuple(h.init() for h in getattr(program, "hooks", ())))
        want = jax.eval_shape(program.init, jax.random.PRNGKey(0), hp)
        assert jax.tree.structure(ts) == jax.tree.structure(want)
        pairs = zip(jax.tree.leaves(ts), jax.tree.leaves(want), strict=True)
        assert all(a.shape == b.shape and a.dtype == b.dtype for a, b in pairs)
        return ts


@pytest.fixture(scope="session")
def tiny_pebble():
    return TinyPebble()


class ChunkTraces:
    """Counts traces of PrefPPO's ``train_chunk`` (one per compile of the host loop's chunk
    program) while the ``pytest.MonkeyPatch`` ``mp`` is active: 0 proves the compiled programs
    were reused."""

    def __init__(self, mp):
        self.count, original = 0, prefppo.PrefPPO.train_chunk

        def counted(program, *args):
            self.count += 1
            return original(program, *args)

        mp.setattr(prefppo.PrefPPO, "train_chunk", counted)
