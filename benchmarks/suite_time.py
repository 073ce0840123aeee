"""CPU seconds and JAX compile seconds of the test suite, per test file and per test.

    python benchmarks/suite_time.py [--out benchmarks/results/suite_time_cpu.json] [PYTEST ARGS]

Runs ``pytest`` (the suite's own ``addopts``: 2 xdist workers, ``-m 'not slow'``) with
``benchmarks/suite_time/suite_time_plugin.py`` loaded, which records, for each test (setup, call
and teardown) and each test file's collection, the worker's CPU seconds (its threads and its
reaped subprocesses) and JAX's trace/lower/compile seconds and compile count. Writes the
per-file and per-test table, the whole run's wall and CPU seconds and the load average before and
after. CPU seconds are what to compare between runs on shared cores; wall depends on neighbours.
"""

import argparse
import collections
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PLUGIN_DIR = os.path.join(ROOT, "benchmarks", "suite_time")
SUMMED = ("wall_s", "cpu_self_s", "cpu_children_s", "trace_s", "lower_s", "compile_s", "n_compiles",
          "n_cache_hits")


def _sum(rows):
    out = {k: round(sum(r[k] for r in rows), 3) for k in SUMMED}
    out["cpu_s"] = round(out["cpu_self_s"] + out["cpu_children_s"], 3)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=os.path.join(ROOT, "benchmarks", "results", "suite_time_cpu.json"))
    ap.add_argument("--label", default="", help="a note stored with the results")
    args, pytest_args = ap.parse_known_args(argv)
    tmp = tempfile.mkdtemp(prefix="suite_time_")
    env = dict(os.environ, PBRL_JAX_SUITE_TIMES=tmp,
               PYTHONPATH=os.pathsep.join(p for p in (ROOT, PLUGIN_DIR, os.environ.get("PYTHONPATH")) if p))
    cmd = [sys.executable, "-m", "pytest", "-p", "suite_time_plugin", *pytest_args]
    load_before = os.getloadavg()
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env)
    wall = time.perf_counter() - t0
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    rows = []
    for name in sorted(os.listdir(tmp)):
        with open(os.path.join(tmp, name)) as f:
            rows += [json.loads(line) for line in f]
    tests = [r for r in rows if r["kind"] == "test"]
    by_file = collections.defaultdict(list)
    for r in rows:
        by_file[r["nodeid"].split("::")[0]].append(r)
    files = {}
    for path, rs in by_file.items():
        coll = [r for r in rs if r["kind"] == "collect"]
        files[path] = {**_sum(rs), "tests": sum(r["kind"] == "test" for r in rs),
                       "collect_cpu_s": round(sum(r["cpu_self_s"] for r in coll), 3),
                       "workers": sorted({r["worker"] for r in rs if r["kind"] == "test"})}
    workers = collections.defaultdict(list)
    for r in rows:
        workers[r["worker"]].append(r)
    result = {
        "command": " ".join(["python", "benchmarks/suite_time.py",
                             *(sys.argv[1:] if argv is None else argv)]),
        "pytest_command": " ".join(cmd[1:]), "label": args.label, "returncode": proc.returncode,
        "host": platform.node(), "cpu_count": os.cpu_count(), "time": time.strftime("%Y-%m-%d %H:%M:%S"),
        "loadavg_before": [round(x, 2) for x in load_before],
        "loadavg_after": [round(x, 2) for x in os.getloadavg()],
        "wall_s": round(wall, 1), "cpu_s_all_processes": round(ru.ru_utime + ru.ru_stime, 1),
        "n_tests": len(tests),
        "outcomes": dict(collections.Counter(r["outcome"] or "passed" for r in tests)),
        "totals": _sum(rows),
        "workers": {w: {**_sum(rs), "tests": sum(r["kind"] == "test" for r in rs)}
                    for w, rs in sorted(workers.items())},
        "files": dict(sorted(files.items(), key=lambda kv: -kv[1]["cpu_s"])),
        "tests": sorted(({k: v for k, v in r.items() if k != "kind"} for r in tests),
                        key=lambda r: -r["cpu_self_s"] - r["cpu_children_s"]),
        "collections": [r for r in rows if r["kind"] == "collect" and r["cpu_self_s"] >= 0.5],
    }
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wall {wall:.0f} s, CPU {result['cpu_s_all_processes']:.0f} s (all processes), "
          f"{len(tests)} tests, load {result['loadavg_before']} -> {result['loadavg_after']}: {args.out}")
    return proc.returncode


if __name__ == "__main__":
    sys.exit(main())
