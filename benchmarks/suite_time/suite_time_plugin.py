"""pytest plugin: CPU seconds and JAX compile seconds of every test and of every test file's
collection (its module-level imports and compiles), one JSON line per item, per xdist worker.

Loaded by ``benchmarks/suite_time.py`` (``-p suite_time_plugin``, ``PBRL_JAX_SUITE_TIMES=DIR``).
CPU seconds are ``resource.getrusage`` of this process (all its threads: XLA's compile and
run threads) plus its reaped children (the subprocesses a test starts), over the test's setup,
call and teardown. Compile seconds are JAX's monitoring durations in this process: tracing,
lowering to MLIR and the backend compile (a persistent-cache load counts as a compile, flagged
``hit``). A subprocess's compiles are in its CPU seconds only.
"""

import json
import os
import resource
import time

import pytest

_DIR = os.environ.get("PBRL_JAX_SUITE_TIMES")
_EVENTS = {"/jax/core/compile/jaxpr_trace_duration": "trace_s",
           "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower_s",
           "/jax/core/compile/backend_compile_duration": "compile_s"}
MIN_LISTED_S = 0.5  # compiles at least this long are listed by name


class _Recorder:
    def __init__(self):
        self.reset()
        self.pending_hit = False

    def reset(self):
        self.sums = {v: 0.0 for v in _EVENTS.values()}
        self.n_compiles = self.n_hits = 0
        self.compiles = []  # [name, seconds, hit] for compiles >= MIN_LISTED_S

    def event(self, event, **kw):
        if event == "/jax/compilation_cache/cache_hits":
            self.pending_hit = True

    def duration(self, event, duration, fun_name=None, **kw):
        name = _EVENTS.get(event)
        if name is None:
            return
        self.sums[name] += duration
        if name == "compile_s":
            hit, self.pending_hit = self.pending_hit, False
            self.n_compiles += 1
            self.n_hits += hit
            if duration >= MIN_LISTED_S:
                self.compiles.append([fun_name, round(duration, 3), hit])


_rec = _Recorder()
_out = None


def _cpu():
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime, c.ru_utime + c.ru_stime


def _write(kind, nodeid, t0, cpu0, extra=None):
    self_cpu, child_cpu = _cpu()
    row = {"kind": kind, "nodeid": nodeid, "wall_s": round(time.perf_counter() - t0, 3),
           "cpu_self_s": round(self_cpu - cpu0[0], 3), "cpu_children_s": round(child_cpu - cpu0[1], 3),
           **{k: round(v, 3) for k, v in _rec.sums.items()},
           "n_compiles": _rec.n_compiles, "n_cache_hits": _rec.n_hits, "compiles": _rec.compiles,
           "worker": os.environ.get("PYTEST_XDIST_WORKER", "main"), **(extra or {})}
    _out.write(json.dumps(row) + "\n")
    _out.flush()


def pytest_configure(config):
    global _out
    if not _DIR:
        return
    import jax.monitoring

    jax.monitoring.register_event_listener(_rec.event)
    jax.monitoring.register_event_duration_secs_listener(_rec.duration)
    os.makedirs(_DIR, exist_ok=True)
    _out = open(os.path.join(_DIR, f"{os.environ.get('PYTEST_XDIST_WORKER', 'main')}.jsonl"), "a")


@pytest.hookimpl(hookwrapper=True)
def pytest_make_collect_report(collector):
    if _out is None or not isinstance(collector, pytest.Module):
        yield
        return
    _rec.reset()
    t0, cpu0 = time.perf_counter(), _cpu()
    yield
    _write("collect", collector.nodeid, t0, cpu0)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_protocol(item, nextitem):
    if _out is None:
        yield
        return
    _rec.reset()
    t0, cpu0 = time.perf_counter(), _cpu()
    outcomes = []
    item.stash[_OUTCOMES] = outcomes
    yield
    _write("test", item.nodeid, t0, cpu0, {"outcome": "/".join(outcomes)})


_OUTCOMES = pytest.StashKey[list]()


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    report = (yield).get_result()
    if _out is not None and (call.when == "call" or report.outcome != "passed"):
        item.stash.get(_OUTCOMES, []).append(f"{call.when}:{report.outcome}")
