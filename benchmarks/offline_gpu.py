"""The offline arm-task table of issue 44, step by step: what ``benchmarks/offline_gpu.sh`` runs,
each step a process under its own timeout (read that script's header first).

    python benchmarks/offline_gpu.py plan [--toy]                  # the steps: NAME LIMIT_S ARGS
    python benchmarks/offline_gpu.py run TASK --work W [--toy]     # GT-SAC run (replay buffer)
    python benchmarks/offline_gpu.py data TASK --work W [--toy] [--datasets a,b]
    python benchmarks/offline_gpu.py learn TASK DATASET --work W [--toy]
    python benchmarks/offline_gpu.py table --work W --out OUT [--toy]

Per task, the datasets (``pbrl dataset`` in-process, one seed each; ``SETTINGS`` holds the sizes):

- ``expert``: the final expert bundle, action noise N(0, 0.1²);
- ``medium``: an intermediate bundle of the same GT-SAC run (arm tasks: the committed
  ``experts/chunk_0008``, after 128k of the run's 512k env steps), noise 0.1;
- ``medium_replay``: the replay buffer of a GT-SAC run stopped at the medium point (``run``: a
  fresh run with the committed experts' settings, 128k env steps, 1 seed; everything it stored,
  its random warm-up included);
- ``medium_expert``: half the episodes from each of the two bundles.

Every dataset of a task has the same number of transitions (the replay run's env steps), so every
learner compiles one program per task and the later datasets load it from the compile cache.
Labels: ``labels`` pairs of ``horizon`` steps per dataset by the oracle teacher (made in the data
step, saved beside the dataset); pt, ipl and cpl run every budget of ``budgets`` in one program
(traced ``num_labels``: the first N pairs), ``num_seeds`` seeds vmapped; bc and iql (true reward)
run their seeds as one program. ``learn`` writes each learner's results as soon as it finishes
and skips a learner whose results are there, so a cut step keeps, and a rerun continues, what
finished. ``table`` needs no JAX: the stdlib reads the results, so it runs after every step.

``--toy``: the same steps on point_mass at tiny sizes, its bundles and replay buffer from one tiny
GT-SAC run (``run``), for ``tests/test_offline_gpu_script.py`` on CPU.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import os
import sys
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERTS = os.path.join(ROOT, "benchmarks/results/gpu/run12_session40/rlif_vs_rlhf_work/experts")
MEDIUM_CHUNK = "chunk_0008"  # 128k of 512k env steps; its return: see docs/offline.md
LEARNERS = ["bc", "iql", "pt", "ipl", "cpl"]
PREF_LEARNERS = ("pt", "ipl", "cpl")
DATASETS = ["medium", "expert", "medium_replay", "medium_expert"]
# the committed experts' run (config.json there) at 128k env steps and 1 seed: 400 iterations of
# 32 envs × 10 steps, 8 chunks (the medium bundle's point), a buffer that keeps every transition
RUN_SET = ["num_envs=32", "num_eval_envs=64", "eval_every=50", "rollout_length=10", "sac.batch_size=512",
           "sac.hidden=(256, 256)", "sac.buffer_capacity=128000", "total_env_steps=128000", "num_seeds=1"]

SETTINGS = {
    "full": {
        "tasks": ["arm_push", "arm_button_press"], "datasets": DATASETS, "learners": LEARNERS,
        "episodes": 1280, "episode_length": 100, "noise": 0.1, "run_set": RUN_SET, "run_checkpoints": 0,
        "run_eval_episodes": 128, "labels": 2000, "budgets": [100, 500, 2000], "horizon": 25,
        "teacher": "oracle",
        "learner_set": ["num_seeds=4", "num_updates=10000", "eval_every=2500"],
        "limits": {"run": 240, "data": 240, "learn": 420},
    },
    "toy": {
        "tasks": ["point_mass"], "datasets": DATASETS, "learners": LEARNERS,
        "episodes": 16, "episode_length": 10, "noise": 0.1,
        # 8 iterations of 4 envs × 5 steps = 160 transitions = 16 episodes of 10 steps
        "run_set": ["num_envs=4", "num_eval_envs=4", "rollout_length=5", "total_env_steps=160",
                    "eval_every=4", "episode_length=10", "sac.hidden=(16, 16)", "sac.batch_size=16",
                    "sac.buffer_capacity=160", "pebble.random_steps=40", "pebble.pretrain_steps=0",
                    "feedback.segment_length=4", "feedback.query_window=40", "num_seeds=1"],
        "run_checkpoints": 2, "run_eval_episodes": 4, "labels": 24, "budgets": [8, 24], "horizon": 4,
        "teacher": "oracle",
        "learner_set": ["num_seeds=2", "num_updates=10", "eval_every=5", "hidden=(16, 16)",
                        "batch_size=8", "num_eval_envs=2", "episode_length=10", "pt.reward_updates=5",
                        "pt.reward_hidden=(8,)", "pt.reward_ensemble=2", "ipl.pair_batch=4",
                        "cpl.pair_batch=4"],
        "limits": {"run": 300, "data": 300, "learn": 300},
    },
}


def settings(toy: bool) -> dict:
    s = json.loads(json.dumps(SETTINGS["toy" if toy else "full"]))
    s["mode"] = "toy" if toy else "full"
    s["learner_set"] += os.environ.get("OFFLINE_SET", "").split()  # extra overrides for every learner
    for key in ("tasks", "datasets", "learners"):  # OFFLINE_TASKS, OFFLINE_DATASETS, OFFLINE_LEARNERS
        chosen = os.environ.get(f"OFFLINE_{key.upper()}", "").split(",")
        if chosen != [""]:
            known = SETTINGS[s["mode"]][key]
            unknown = [c for c in chosen if c not in known]
            if unknown:
                raise SystemExit(f"offline_gpu.py: OFFLINE_{key.upper()} names {unknown}; known: {known}")
            s[key] = [c for c in known if c in chosen]
    return s


# --- the plan -----------------------------------------------------------------------------------
def plan(s: dict) -> list[tuple[str, int, list[str]]]:
    """(step name, limit s, driver arguments) in order: the cheap datasets and the learners on the
    medium and expert data of every task first, the replay runs after, medium-expert last, so a cut
    call's table is filled across tasks. The toy: its run (its bundles and replay buffer) first,
    then one data and one learn step for all its datasets."""
    lim = s["limits"]
    if s["mode"] == "toy":  # one process a kind of step: a toy step's cost is mostly its start-up
        every = ",".join(s["datasets"])
        return [(f"{t}.{k}", lim[k], args) for t in s["tasks"] for k, args in
                (("run", ["run", t]), ("data", ["data", t]), ("learn", ["learn", t, every]))]
    steps = []
    bundled = [d for d in ("medium", "expert") if d in s["datasets"]]
    later = [d for d in ("medium_replay", "medium_expert") if d in s["datasets"]]
    others = [d for d in s["datasets"] if d != "medium_replay"]
    steps += [(f"{t}.data", lim["data"], ["data", t, "--datasets", ",".join(others)]) for t in s["tasks"]]
    steps += [(f"{t}.{'+'.join(bundled)}", lim["learn"], ["learn", t, ",".join(bundled)]) for t in s["tasks"]]
    if "medium_replay" in s["datasets"]:
        for t in s["tasks"]:
            steps.append((f"{t}.run", lim["run"], ["run", t]))
            steps.append((f"{t}.data_replay", lim["data"], ["data", t, "--datasets", "medium_replay"]))
    if later:
        steps += [(f"{t}.{'+'.join(later)}", lim["learn"], ["learn", t, ",".join(later)]) for t in s["tasks"]]
    return steps


# --- where things are ---------------------------------------------------------------------------
def run_dir(work: str, task: str) -> str:
    return os.path.join(work, task, "run")


def dataset_dir(work: str, task: str, name: str) -> str:
    return os.path.join(work, task, "data", name)


def result_dir(work: str, task: str, name: str, learner: str) -> str:
    return os.path.join(work, "results", task, name, learner)


def bundles(s: dict, work: str, task: str) -> dict:
    """{"expert": path, "medium": path, "random_return": R, "expert_return": R, ...} for a task:
    the committed GT-SAC experts (arm tasks) or the toy run's."""
    base = run_dir(work, task) if s["mode"] == "toy" else os.path.join(EXPERTS, task)
    with open(os.path.join(base, "experts.json")) as fh:
        index = json.load(fh)
    with open(os.path.join(base, "summary.json")) as fh:
        summary = json.load(fh)
    final = next(e for e in index if e["final"])
    if s["mode"] == "toy":
        medium = next(e for e in index if not e["final"])
        medium_path = os.path.join(base, "experts", f"chunk_{medium['chunk']:04d}")
    else:
        medium = next(e for e in index if e["path"].endswith(MEDIUM_CHUNK))
        medium_path = os.path.join(base, "experts", MEDIUM_CHUNK)
    return {"expert": os.path.join(base, "expert"), "medium": medium_path,
            "expert_return": final["gt_return"], "expert_success": final["success"],
            "medium_return": medium["gt_return"], "medium_success": medium["success"],
            "medium_env_steps": medium["env_steps"], "expert_env_steps": final["env_steps"],
            "random_return": summary["random_gt_return"]}


def check_settings(s: dict, work: str) -> None:
    """A work directory holds one mode's results: refuse another's settings there."""
    path = os.path.join(work, "settings.json")
    keep = {k: v for k, v in s.items() if k != "limits"}
    if os.path.exists(path):
        with open(path) as fh:
            old = json.load(fh)
        if old != keep:
            raise SystemExit(f"{work} holds results made with other settings ({path}); use another "
                             "OFFLINE_WORK or remove it")
    else:
        os.makedirs(work, exist_ok=True)
        with open(path, "w") as fh:
            json.dump(keep, fh, indent=1)


def _pbrl(argv: list[str]) -> None:
    from pbrl_jax import cli

    print("pbrl " + " ".join(argv), flush=True)
    rc = cli.main(argv)
    if rc:
        raise SystemExit(f"pbrl {' '.join(argv)} exited {rc}")


# --- steps --------------------------------------------------------------------------------------
def step_run(s: dict, work: str, task: str) -> None:
    """The GT-SAC run: the toy's bundles and every mode's replay buffer (its final checkpoint)."""
    out = run_dir(work, task)
    argv = ["expert", "--env", task, "--no-progress", "--out", out,
            "--eval-episodes", str(s["run_eval_episodes"]), "--set", *s["run_set"]]
    if s["run_checkpoints"]:
        argv[3:3] = ["--checkpoints", str(s["run_checkpoints"])]
    _pbrl(argv)


def step_data(s: dict, work: str, task: str, names: list[str]) -> None:
    """The datasets ``names`` of ``task`` (``pbrl dataset``) and their labels, with a manifest."""
    from pbrl_jax.offline import dataset as ds
    from pbrl_jax.offline import prefs

    b = bundles(s, work, task)
    n, length = s["episodes"], str(s["episode_length"])
    common = ["--env", task, "--episode-length", length]
    recipes = {
        "expert": ["--policy", b["expert"], "--noise", str(s["noise"]), "--episodes", str(n), "--seed", "0"],
        "medium": ["--policy", b["medium"], "--noise", str(s["noise"]), "--episodes", str(n), "--seed", "1"],
        "medium_expert": ["--policy", b["medium"], "--policy", b["expert"], "--noise", str(s["noise"]),
                          "--episodes", str(n // 2), "--seed", "2"],
        "medium_replay": ["--policy", "replay:" + run_dir(work, task)],
    }
    manifest_path = os.path.join(work, task, "datasets.json")
    manifest = {}
    if os.path.exists(manifest_path):
        with open(manifest_path) as fh:
            manifest = json.load(fh)
    manifest["bundles"] = b
    for name in names:
        path = dataset_dir(work, task, name)
        argv = ["dataset", *common, *recipes[name], "--out", path]
        t0 = time.perf_counter()
        _pbrl(argv)
        data = ds.load(path)
        labels, labels_path, _ = prefs.labels_for(path, data, s["labels"], s["horizon"], s["teacher"], 0)
        r = data.returns()
        manifest[name] = {"command": "pbrl " + " ".join(argv), "episodes": len(data.episodes),
                          "transitions": data.total_steps, "return_mean": float(r.mean()),
                          "return_std": float(r.std()), "labels": labels_path, "labels_answered":
                          int(labels.labelled.sum()), "wall_s": time.perf_counter() - t0}
        with open(manifest_path, "w") as fh:
            json.dump(manifest, fh, indent=1)


def step_learn(s: dict, work: str, task: str, names: str) -> None:
    """Every learner on each dataset of ``names`` (comma-separated), each written when it
    finishes (a finished one is skipped)."""
    import shutil

    import jax

    from pbrl_jax.engine import compile_cache
    from pbrl_jax.offline import train

    compile_cache.enable(True)
    fns = {}  # each learner's compiled program, reused by the step's later datasets (same shapes)
    for name in names.split(","):
        path = dataset_dir(work, task, name)
        for learner in s["learners"]:
            dest = result_dir(work, task, name, learner)
            if os.path.exists(os.path.join(dest, "summary.json")):
                print(f"{task} {name} {learner}: done before", flush=True)
                continue
            partial = dest + ".partial"
            shutil.rmtree(partial, ignore_errors=True)
            grid = {"num_labels": [float(v) for v in s["budgets"]]} if learner in PREF_LEARNERS else None
            t0 = time.perf_counter()
            echo = lambda line, at=f"{task} {name}": print(at, line, flush=True)  # noqa: E731
            table, _, _ = train.run_offline(path, [learner], s["learner_set"], num_labels=s["labels"],
                                            teacher=s["teacher"], horizon=s["horizon"], label_seed=0,
                                            out_dir=partial, grid=grid, train_fns=fns, echo=echo)
            with open(os.path.join(partial, "device.json"), "w") as fh:
                json.dump({"device": jax.devices()[0].device_kind, "platform": jax.devices()[0].platform,
                           "jax_version": jax.__version__, "step_wall_s": time.perf_counter() - t0}, fh)
            os.replace(partial, dest)
            print(f"== {task} {name} {learner}\n{train.markdown(table)}", flush=True)


# --- the table (stdlib only) -------------------------------------------------------------------------
def _read_csv(path: str) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _num(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def table_rows(s: dict, work: str) -> list[dict]:
    """One row per (task, dataset, learner, label budget) of the settings, found or not."""
    rows = []
    for task in s["tasks"]:
        manifest = {}
        mpath = os.path.join(work, task, "datasets.json")
        if os.path.exists(mpath):
            with open(mpath) as fh:
                manifest = json.load(fh)
        b = manifest.get("bundles", {})
        lo, hi = b.get("random_return", float("nan")), b.get("expert_return", float("nan"))
        for name in s["datasets"]:
            info = manifest.get(name, {})
            for learner in s["learners"]:
                dest = result_dir(work, task, name, learner)
                found = _read_csv(os.path.join(dest, "offline_table.csv")) \
                    if os.path.exists(os.path.join(dest, "summary.json")) else []
                device = {}
                if found and os.path.exists(os.path.join(dest, "device.json")):
                    with open(os.path.join(dest, "device.json")) as fh:
                        device = json.load(fh)
                for budget in (s["budgets"] if learner in PREF_LEARNERS else [None]):
                    got = [r for r in found if budget is None or _num(r.get("num_labels")) == budget]
                    row = {"task": task, "dataset": name, "learner": learner,
                           "labels": "" if budget is None else budget, "status": "ok" if got else "missing",
                           "dataset_return": info.get("return_mean", float("nan")),
                           "dataset_episodes": info.get("episodes", ""),
                           "transitions": info.get("transitions", "")}
                    r = got[0] if got else {}
                    mean, std = _num(r.get("return_mean")), _num(r.get("return_std"))
                    row.update(seeds=r.get("seeds", ""), return_mean=mean, return_std=std,
                               score_mean=100 * (mean - lo) / (hi - lo) if hi != lo else float("nan"),
                               score_std=100 * std / abs(hi - lo) if hi != lo else float("nan"),
                               success_mean=_num(r.get("success_mean")),
                               success_std=_num(r.get("success_std")),
                               reward_corr=_num(r.get("reward_corr")), reward_acc=_num(r.get("reward_acc")),
                               returns=r.get("returns", ""), wall_s=_num(r.get("wall_s")),
                               device=device.get("device", ""))
                    rows.append(row)
    return rows


def _fmt(v) -> str:
    if isinstance(v, float):
        return "—" if math.isnan(v) else f"{v:.3g}"
    return str(v)


def write_table(s: dict, work: str, out: str) -> list[dict]:
    rows = table_rows(s, work)
    os.makedirs(out, exist_ok=True)
    cols = list(rows[0]) if rows else []
    with open(os.path.join(out, "offline_table.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, cols)
        w.writeheader()
        w.writerows(rows)
    devices, versions = set(), set()
    for task in s["tasks"]:
        for root, _, files in os.walk(os.path.join(work, "results", task)):
            if "device.json" in files and not root.endswith(".partial"):
                with open(os.path.join(root, "device.json")) as fh:
                    d = json.load(fh)
                devices.add(d["device"])
                versions.add(d["jax_version"])
    manifests = {}
    for task in s["tasks"]:
        mpath = os.path.join(work, task, "datasets.json")
        if os.path.exists(mpath):
            with open(mpath) as fh:
                manifests[task] = json.load(fh)
    steps = []
    if os.path.exists(os.path.join(out, "steps.jsonl")):
        with open(os.path.join(out, "steps.jsonl")) as fh:
            steps = [json.loads(line) for line in fh if line.strip()]
    meta = {"command": os.environ.get("OFFLINE_COMMAND", "python benchmarks/offline_gpu.py table"),
            "devices": sorted(devices), "jax_versions": sorted(versions), "settings": s,
            "datasets": manifests, "steps": steps,
            "missing": sum(r["status"] == "missing" for r in rows), "rows": rows}
    with open(os.path.join(out, "offline_table.json"), "w") as fh:
        json.dump(meta, fh, indent=1, default=str)
    lines = [f"# Offline PbRL table ({s['mode']})", "",
             f"`{meta['command']}`; device {', '.join(meta['devices']) or '?'}, jax "
             f"{', '.join(meta['jax_versions']) or '?'}; {meta['missing']} of {len(rows)} rows missing. "
             "score: 100 (R − R_random) / (R_expert − R_random), R_expert the final expert bundle's "
             "return.", ""]
    for task in s["tasks"]:
        b = manifests.get(task, {}).get("bundles", {})
        ref = {k: _fmt(b.get(f"{k}_return", float("nan"))) for k in ("random", "medium", "expert")}
        lines.append(f"## {task}: return of random {ref['random']}, the medium bundle {ref['medium']}, "
                     f"the expert {ref['expert']}")
        lines.append("")
        names = list(s["datasets"])
        info = manifests.get(task, {})
        lines.append("| learner | labels | " + " | ".join(
            f"{d} ({_fmt(info.get(d, {}).get('return_mean', float('nan')))})" for d in names) + " |")
        lines.append("|---|---|" + "---|" * len(names))
        for learner in s["learners"]:
            for budget in (s["budgets"] if learner in PREF_LEARNERS else [None]):
                cells = []
                for d in names:
                    r = next(x for x in rows if (x["task"], x["dataset"], x["learner"]) == (task, d, learner)
                             and x["labels"] == ("" if budget is None else budget))
                    cells.append("missing" if r["status"] == "missing" else
                                 f"{_fmt(r['return_mean'])} ± {_fmt(r['return_std'])} "
                                 f"[{_fmt(r['score_mean'])}] ({_fmt(r['success_mean'])})")
                label = "" if budget is None else budget
                lines.append(f"| {learner} | {label} | " + " | ".join(cells) + " |")
        lines.append("")
    lines.append("Cells: final return mean ± std over seeds [score] (success); the header: each "
                 "dataset's mean return.")
    with open(os.path.join(out, "offline_table.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("what", choices=["plan", "run", "data", "learn", "table"])
    p.add_argument("args", nargs="*")
    p.add_argument("--toy", action="store_true")
    p.add_argument("--work", default=os.environ.get("OFFLINE_WORK", "/tmp/offline_gpu_work"))
    p.add_argument("--out", help="table: where offline_table.{md,csv,json} go")
    p.add_argument("--datasets", help="data: which (default every one of the settings)")
    a = p.parse_args(argv)
    s = settings(a.toy)
    if a.what == "plan":
        for name, limit, args in plan(s):
            print(name, limit, *args)
        return 0
    if a.what == "table":
        write_table(s, a.work, a.out or a.work)
        return 0
    sys.path.insert(0, ROOT)
    check_settings(s, a.work)
    if a.what == "run":
        step_run(s, a.work, *a.args)
    elif a.what == "data":
        step_data(s, a.work, a.args[0], a.datasets.split(",") if a.datasets else s["datasets"])
    else:
        step_learn(s, a.work, *a.args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
