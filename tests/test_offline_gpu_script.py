"""benchmarks/offline_gpu.sh, the offline arm-task table's one GPU command, at its CPU toy sizes
(``--toy``: point_mass, one tiny GT-SAC run for the bundles and the replay buffer): every (task,
dataset, learner, label budget) row of the table is there with finite numbers, a dataset is remade
bit for bit from the command its manifest records, and a step cut by its timeout leaves what
finished before it in the tarball and in the table (its rows "missing"), the steps done before
skipped."""

import csv
import json
import os
import subprocess
import sys
import tarfile

import numpy as np
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TASK = "point_mass"
DATASETS = ["medium", "expert", "medium_replay", "medium_expert"]
# the toy's budgets (8 and 24 of its 24 pairs): bc and iql have one row, pt / ipl / cpl one a budget
ROWS = {(TASK, d, learner, labels) for d in DATASETS
        for learner, labels in [("bc", ""), ("iql", ""), ("pt", "8"), ("pt", "24"), ("ipl", "8"),
                                ("ipl", "24"), ("cpl", "8"), ("cpl", "24")]}


def _script(out, work, *args, timeout=600):
    env = {**os.environ, "PYTHON": sys.executable, "OFFLINE_WORK": str(work),
           "PYTHONPATH": ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")}
    env.pop("OFFLINE_SET", None)
    for key in ("TASKS", "DATASETS", "LEARNERS"):
        env.pop(f"OFFLINE_{key}", None)
    return subprocess.run(["bash", "benchmarks/offline_gpu.sh", str(out), *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=timeout)


def _driver():
    """benchmarks/offline_gpu.py as a module (its plan and table functions, no JAX)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("offline_gpu", f"{ROOT}/benchmarks/offline_gpu.py")
    drv = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(drv)
    return drv


def _steps(out):
    return [json.loads(line) for line in (out / "steps.jsonl").read_text().splitlines()]


def _table(out):
    with open(out / "offline_table.csv", newline="") as fh:
        return {(r["task"], r["dataset"], r["learner"], r["labels"]): r for r in csv.DictReader(fh)}


def _names(tgz):
    with tarfile.open(tgz) as t:
        return set(t.getnames())


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    base = tmp_path_factory.mktemp("offline_gpu")
    out, work = base / "out", base / "work"
    proc = _script(out, work, "--toy")
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, work


def test_the_toy_table_has_every_row_with_finite_numbers(toy):
    out, work = toy
    assert [(s["step"], s["rc"]) for s in _steps(out)] == [
        ("point_mass.run", 0), ("point_mass.data", 0), ("point_mass.learn", 0)]
    table = _table(out)
    assert set(table) == ROWS and len(table) == 32
    for key, r in table.items():
        assert r["status"] == "ok" and r["seeds"] == "2" and r["device"] == "cpu", key
        for col in ("return_mean", "return_std", "score_mean", "dataset_return"):
            assert np.isfinite(float(r[col])), (key, col)
        assert len(r["returns"].split()) == 2, key  # one final return per seed
        assert r["transitions"] == "160", key  # every dataset the replay run's 160 steps
    assert all(np.isfinite(float(r["reward_acc"])) for k, r in table.items() if k[2] == "pt")
    meta = json.loads((out / "offline_table.json").read_text())
    assert meta["command"].startswith("bash benchmarks/offline_gpu.sh") and meta["command"].endswith("--toy")
    assert meta["devices"] == ["cpu"] and meta["jax_versions"] and meta["missing"] == 0
    md = (out / "offline_table.md").read_text()
    assert md.count("\n| pt | 8 |") == 1 and "missing" not in md.split("rows missing")[1]
    # the tarball: every learner's results, the manifests and labels, no hdf5 nor checkpoints
    names = _names(out / "offline.tgz")
    top = work.name
    for d in DATASETS:
        for learner in ("bc", "iql", "pt", "ipl", "cpl"):
            assert f"{top}/results/{TASK}/{d}/{learner}/summary.json" in names, (d, learner)
        assert f"{top}/{TASK}/data/{d}/labels/oracle-n24-h4-s0.npz" in names
    assert f"{top}/{TASK}/datasets.json" in names
    assert not [n for n in names if n.endswith(".hdf5") or "/checkpoints" in n]


def test_the_datasets_are_what_their_manifest_says_and_remade_bit_for_bit(toy, tmp_path):
    from pbrl_jax import cli
    from pbrl_jax.offline import dataset as ds

    _, work = toy
    manifest = json.loads((work / TASK / "datasets.json").read_text())
    b = manifest["bundles"]
    assert b["medium"].endswith("experts/chunk_0001") and b["expert"].endswith("run/expert")
    assert b["medium_env_steps"] == 80 and b["expert_env_steps"] == 160
    assert manifest["medium_expert"]["command"].count("--policy") == 2
    assert "--episodes 8" in manifest["medium_expert"]["command"]  # half of the 16 from each bundle
    assert manifest["medium_replay"]["command"].endswith(f"--policy replay:{work}/{TASK}/run --out "
                                                         f"{work}/{TASK}/data/medium_replay")
    for d in DATASETS:
        assert manifest[d]["transitions"] == 160 and manifest[d]["labels_answered"] == 24, d
    original = ds.load(str(work / TASK / "data" / "medium_expert"))
    argv = manifest["medium_expert"]["command"].split()[1:]
    argv[argv.index("--out") + 1] = str(tmp_path / "again")
    assert cli.main(argv) == 0
    again = ds.load(str(tmp_path / "again"))
    assert len(again.episodes) == len(original.episodes) == 16
    for e0, e1 in zip(original.episodes, again.episodes, strict=True):
        for field in ("observations", "actions", "rewards"):
            np.testing.assert_array_equal(getattr(e0, field), getattr(e1, field))


def test_a_step_cut_by_its_timeout_keeps_what_finished_before(toy, tmp_path):
    """Rerun on the same work directory with one learner's results removed, every step under a
    1 s limit: the run and data steps are done and skipped, the learn step is cut (rc 124) before
    it can redo that learner, and the tarball and the table still hold every other result."""
    import shutil

    out, work = toy
    cut = tmp_path / "cut"
    shutil.copytree(work, cut, symlinks=True)
    shutil.rmtree(cut / "results" / TASK / "medium_expert" / "cpl")
    (cut / "done" / "point_mass.learn").unlink()
    proc = _script(tmp_path / "out2", cut, "--toy", "--limit", "1", timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    steps = _steps(tmp_path / "out2")
    assert [(s["step"], s["rc"]) for s in steps] == [
        ("point_mass.run", "done before"), ("point_mass.data", "done before"), ("point_mass.learn", 124)]
    assert steps[-1]["limit_s"] == 1
    table = _table(tmp_path / "out2")
    assert set(table) == ROWS
    gone = {(TASK, "medium_expert", "cpl", "8"), (TASK, "medium_expert", "cpl", "24")}
    assert {k for k, r in table.items() if r["status"] == "missing"} == gone
    before = _table(out)
    for k in ROWS - gone:  # the earlier results, unchanged
        assert table[k]["return_mean"] == before[k]["return_mean"], k
    names = _names(tmp_path / "out2" / "offline.tgz")
    assert f"cut/results/{TASK}/medium_expert/ipl/summary.json" in names
    assert f"cut/results/{TASK}/medium/bc/summary.json" in names
    assert not [n for n in names if "/medium_expert/cpl" in n and n.endswith("summary.json")]


def test_the_gpu_plan_and_a_table_of_nothing():
    """The full plan: per task a data step, the learners on the medium and expert data (one process,
    one compile a learner), then the replay run and its dataset, then the learners on medium-replay
    and medium-expert; with no results every row is "missing"."""
    drv = _driver()
    s = drv.SETTINGS["full"] | {"mode": "full"}
    names = [n for n, _, _ in drv.plan(s)]
    tasks = ("arm_push", "arm_button_press")
    assert names == ([f"{t}.data" for t in tasks] + [f"{t}.medium+expert" for t in tasks]
                     + [x for t in tasks for x in (f"{t}.run", f"{t}.data_replay")]
                     + [f"{t}.medium_replay+medium_expert" for t in tasks])
    rows = drv.table_rows(s, "/nonexistent")
    assert len(rows) == 2 * 4 * (2 + 3 * 3) and {r["status"] for r in rows} == {"missing"}
    assert {r["labels"] for r in rows if r["learner"] == "cpl"} == {100, 500, 2000}


def test_the_plan_keeps_only_the_chosen_datasets_and_learners(monkeypatch):
    """OFFLINE_DATASETS / OFFLINE_LEARNERS: without medium_replay there is no replay run; the
    learners named run, in the settings' order; a name not in the settings is refused."""
    drv = _driver()
    monkeypatch.delenv("OFFLINE_TASKS", raising=False)
    monkeypatch.setenv("OFFLINE_DATASETS", "medium_expert,expert")
    monkeypatch.setenv("OFFLINE_LEARNERS", "iql,bc")
    s = drv.settings(False)
    assert s["datasets"] == ["expert", "medium_expert"] and s["learners"] == ["bc", "iql"]
    tasks = ("arm_push", "arm_button_press")
    assert [n for n, _, _ in drv.plan(s)] == ([f"{t}.data" for t in tasks] + [f"{t}.expert" for t in tasks]
                                               + [f"{t}.medium_expert" for t in tasks])
    assert len(drv.table_rows(s, "/nonexistent")) == 2 * 2 * 2
    monkeypatch.setenv("OFFLINE_LEARNERS", "iql,sac")
    with pytest.raises(SystemExit, match=r"OFFLINE_LEARNERS names \['sac'\]"):
        drv.settings(False)
