"""Batched sweeps: a sweep row equals the single run with the same key, one compile serves the
whole grid (and later sweeps of the same static config), several devices give the same numbers
as one, bad grids and over-sized sweeps are refused before compiling, and the results table
round-trips. One compiled tiny program is shared by every test here (module fixture + the
sweep's program cache)."""

import importlib
import json
import os
import socket
import subprocess
import sys

import jax
import numpy as np
import pandas as pd
import pytest
from conftest import ChunkTraces

import pbrl_jax
from pbrl_jax import config as config_lib
from pbrl_jax.cli import main
from pbrl_jax.config import ConfigError
from pbrl_jax.engine import compiled
from pbrl_jax.engine import grid as grid_lib
from pbrl_jax.feedback import teachers
from pbrl_jax.report.results import Results, t975

sweep_lib = importlib.import_module("pbrl_jax.engine.sweep")  # pbrl_jax.sweep is the function
TEACHERS = ["oracle", "mistake"]
SEEDS = 2
COMPARED = ["env_steps", "labels_used", "eval_gt_return", "eval_success", "reward_acc",
            "policy_loss", "value_loss"]
TESTS_DIR = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(TESTS_DIR)


SUBPROCESS = """
import os, sys
os.environ["XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=3"
sys.path.insert(0, {tests!r})
import jax
from conftest import tiny_config
import pbrl_jax
assert len(jax.devices()) == 3, jax.devices()
r = pbrl_jax.sweep(tiny_config(), seeds={seeds}, grid={{"teacher": {teachers!r}}}, progress=False)
r.save({out!r})
"""


# Two processes on this host, one CPU device each, joined by jax.distributed (gloo collectives
# on CPU): the multi-host path of ``pbrl sweep --distributed``. Each process gets its own out
# dir so that what each one wrote can be told apart; the test saves each one's metrics itself.
DISTRIBUTED = """
import os, sys
sys.path.insert(0, {tests!r})
import jax
jax.config.update("jax_platforms", "cpu")
pid = int(sys.argv[1])
jax.distributed.initialize(coordinator_address="127.0.0.1:{port}", num_processes=2, process_id=pid)
from conftest import tiny_config
import pbrl_jax
assert jax.process_count() == 2 and len(jax.devices()) == 2, jax.devices()
r = pbrl_jax.sweep(tiny_config(), seeds={seeds}, grid={{"teacher": {teachers!r}}}, progress=False,
                   out_dir=os.path.join({out!r}, f"process{{pid}}"))
r.metrics.to_csv(os.path.join({report!r}, f"metrics{{pid}}.csv"), index=False)
"""


class Validations:
    """Counts ``config.validate`` calls (each runs ``key_problems`` once) while ``mp`` is active."""

    def __init__(self, mp):
        self.count, original = 0, config_lib.key_problems

        def counted(c):
            self.count += 1
            return original(c)

        mp.setattr(config_lib, "key_problems", counted)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def distributed_run(tmp_path_factory):
    """The sweep over 2 processes (``jax.distributed.initialize``, coordinator on 127.0.0.1),
    started with the other compiles so that they overlap."""
    tmp = tmp_path_factory.mktemp("distributed")
    out, report = tmp / "out", tmp / "report"
    report.mkdir()
    code = DISTRIBUTED.format(tests=TESTS_DIR, port=_free_port(), seeds=SEEDS, teachers=TEACHERS,
                              out=str(out), report=str(report))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([REPO, os.environ.get("PYTHONPATH", "")])}
    procs = []
    for pid in range(2):
        with open(tmp / f"log{pid}.txt", "w") as f:
            procs.append(subprocess.Popen([sys.executable, "-c", code, str(pid)], cwd=REPO, env=env,
                                          stdout=f, stderr=subprocess.STDOUT))
    yield procs, out, report, tmp
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def multi_device_run(tmp_path_factory):
    """The same sweep over 3 forced CPU devices in a subprocess (XLA flags must precede the
    import of jax), started before the in-process compile so the two compiles overlap."""
    tmp = tmp_path_factory.mktemp("multi")
    out, log = str(tmp / "results"), tmp / "log.txt"
    code = SUBPROCESS.format(tests=TESTS_DIR, seeds=SEEDS, teachers=TEACHERS, out=out)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([REPO, os.environ.get("PYTHONPATH", "")])}
    with open(log, "w") as f:  # a file, not a pipe: a full pipe would block the child
        proc = subprocess.Popen([sys.executable, "-c", code], cwd=REPO, env=env, stdout=f,
                                stderr=subprocess.STDOUT)
    yield proc, out, log
    if proc.poll() is None:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="module")
def swept(tiny, multi_device_run, distributed_run):
    """2 teachers × 2 seeds of the tiny config, compiled afresh; (results, chunk traces)."""
    compiled.clear_cache()
    with pytest.MonkeyPatch.context() as mp:
        traces = ChunkTraces(mp)
        results = pbrl_jax.sweep(tiny.config, seeds=SEEDS, grid={"teacher": TEACHERS},
                                 progress=False)
    return results, traces.count


def _rows(results, teacher, seed):
    df = results.metrics
    return df[(df["teacher"] == teacher) & (df["seed"] == seed)].sort_values("chunk")


def test_sweep_rows_equal_single_runs(tiny, swept):
    """Run (teacher t, seed s) of the sweep == the pure program.train on seed s's key with
    teacher t (4 separate runs, same numbers). The single runs are the shared unvmapped
    ``tiny.train`` (one compile for the four, fast XLA flags like the sweep's programs; test_train.py
    checks it against the vmapped train)."""
    results, _ = swept
    assert len(results.runs) == len(TEACHERS) * SEEDS
    keys = grid_lib.seed_keys(tiny.config, SEEDS)
    for teacher in TEACHERS:
        hp = tiny.hparams.replace(teacher=teachers.preset(teacher))
        for s in range(SEEDS):
            key_init = jax.random.split(keys[s], 3)[0]  # as train splits a seed key
            _, ref = tiny.train(key_init, hp)  # [chunk]
            rows = _rows(results, teacher, s)
            assert list(rows["chunk"]) == list(range(tiny.program.num_chunks + 1))
            for col in COMPARED:
                np.testing.assert_allclose(rows[col].to_numpy()[1:], np.asarray(ref[col]),
                                           rtol=1e-5, atol=1e-6, err_msg=f"{teacher} seed {s} {col}")


def test_a_sweep_row_is_reproduced_by_train(tiny, swept, tmp_path):
    """``pbrl_jax.train`` of the mistake config: its seeds 0, 1 are the sweep's mistake rows —
    also with num_seeds=4 (the key of seed s does not depend on the seed count). Same static
    config and run count as the sweep, so it reuses the compiled programs."""
    results, _ = swept
    config = pbrl_jax.default_config()
    config.update(tiny.config.to_dict())
    config.teacher = pbrl_jax.feedback.teachers.teacher_config("mistake")
    config.num_seeds = 4
    with pytest.MonkeyPatch.context() as mp:
        traces, validations = ChunkTraces(mp), Validations(mp)
        run = pbrl_jax.train(config, out_dir=str(tmp_path / "run"), progress=False)
    assert traces.count == 0, "the sweep's compiled programs were not reused"
    assert validations.count == 1  # once, at the entry point
    for s in range(SEEDS):
        single = run.metrics[run.metrics["seed"] == s].sort_values("chunk")
        for col in COMPARED:
            np.testing.assert_allclose(single[col].to_numpy(), _rows(results, "mistake", s)[col].to_numpy(),
                                       rtol=1e-6, atol=1e-7, err_msg=f"seed {s} {col}")


def test_one_compile_for_the_grid_and_for_later_grids(tiny, swept):
    results, traces = swept
    assert traces == 1  # 2 teachers × 2 seeds: the chunk program was traced once
    with pytest.MonkeyPatch.context() as mp:
        later, validations = ChunkTraces(mp), Validations(mp)
        other = pbrl_jax.sweep(tiny.config, seeds=SEEDS, progress=False,
                               grid={"reward_model.learning_rate": [3e-4, 1e-3]})
    assert later.count == 0 and other.info["compile_s"] < 5.0
    assert validations.count == 1 + 2  # the config once, then each of the 2 grid points
    assert list(other.summary()["reward_model.learning_rate"]) == [3e-4, 1e-3]
    # same keys, same teacher (oracle), same reward lr → the same run as the sweep's oracle row
    base = other.metrics[other.metrics["reward_model.learning_rate"] == 3e-4]
    np.testing.assert_allclose(base.sort_values(["seed", "chunk"])["eval_gt_return"],
                               results.metrics[results.metrics["teacher"] == "oracle"]
                               .sort_values(["seed", "chunk"])["eval_gt_return"], rtol=1e-6)


def test_a_list_of_grid_points_trains_those_points_only(tiny, swept):
    """``grid=[{...}, {...}]``: those points in that order, not the product of their values —
    here the mistake teacher first, then the oracle, each with the default reward learning rate:
    its rows are the product sweep's, from the same compiled program (same run count)."""
    results, _ = swept
    lr = tiny.config.reward_model.learning_rate
    points = [{"teacher.eps_mistake": 0.1, "reward_model.learning_rate": lr},
              {"teacher.eps_mistake": 0.0, "reward_model.learning_rate": lr}]
    with pytest.MonkeyPatch.context() as mp:
        traces = ChunkTraces(mp)
        listed = pbrl_jax.sweep(tiny.config, seeds=SEEDS, grid=points, progress=False)
    assert traces.count == 0
    assert listed.grid == {"teacher.eps_mistake": [0.1, 0.0], "reward_model.learning_rate": [lr]}
    assert list(listed.runs["teacher.eps_mistake"]) == [0.1, 0.1, 0.0, 0.0]
    assert list(listed.summary()["teacher.eps_mistake"]) == [0.1, 0.0]
    for eps, teacher in ((0.1, "mistake"), (0.0, "oracle")):
        mine = listed.metrics[listed.metrics["teacher.eps_mistake"] == eps]
        for s in range(SEEDS):
            rows = mine[mine["seed"] == s].sort_values("chunk")
            for col in COMPARED:
                np.testing.assert_allclose(rows[col].to_numpy(), _rows(results, teacher, s)[col].to_numpy(),
                                           rtol=1e-6, atol=1e-7, err_msg=f"{teacher} seed {s} {col}")


def test_three_devices_match_one(swept, multi_device_run):
    """4 runs over 3 forced CPU devices (padded to 6) give the 1-device numbers."""
    results, _ = swept
    proc, out, log = multi_device_run
    assert proc.wait(timeout=600) == 0, log.read_text()[-3000:]
    multi = Results.load(out)
    assert multi.info["num_devices"] == 3 and multi.info["num_padded_runs"] == 6
    assert len(multi.runs) == 4
    pd.testing.assert_frame_equal(multi.runs, results.runs, check_dtype=False)
    for col in COMPARED:
        np.testing.assert_allclose(multi.metrics[col], results.metrics[col], rtol=1e-4, atol=1e-5,
                                   err_msg=col)


def test_two_processes_match_one_and_only_process_0_writes(swept, distributed_run):
    """The 2-process sweep (one CPU device each): every process ends with the single-process
    sweep's metrics; process 0 wrote the results and checkpoints, process 1 wrote nothing."""
    results, _ = swept
    procs, out, report, tmp = distributed_run
    for pid, proc in enumerate(procs):
        assert proc.wait(timeout=600) == 0, (tmp / f"log{pid}.txt").read_text()[-3000:]
    for pid in range(2):
        metrics = pd.read_csv(report / f"metrics{pid}.csv")
        assert len(metrics) == len(results.metrics)
        for col in COMPARED:
            np.testing.assert_allclose(metrics[col], results.metrics[col], rtol=1e-4, atol=1e-5,
                                       err_msg=f"process {pid} {col}")
    assert sorted(os.listdir(out)) == ["process0"]  # process 1 created nothing
    written = set(os.listdir(out / "process0"))
    assert {"metrics.csv", "runs.csv", "summary.csv", "summary.md", "info.json", "curves.png",
            "checkpoints"} <= written
    info = json.loads((out / "process0" / "info.json").read_text())
    assert info["num_processes"] == 2 and info["num_devices"] == 2 and info["checkpoints_saved"] == 1
    saved = Results.load(str(out / "process0"))
    labels = ["run", "teacher", "seed"]
    pd.testing.assert_frame_equal(saved.runs[labels], results.runs[labels])


def test_bad_grids_are_refused_before_compiling(tiny):
    with pytest.raises(ConfigError, match="'num_envs' is a static config field") as e:
        pbrl_jax.sweep(tiny.config, grid={"num_envs": [8, 16]})
    assert "teacher.eps_mistake" in str(e.value) and "reward_model.learning_rate" in str(e.value)
    with pytest.raises(ConfigError, match="did you mean 'teacher.eps_mistake'"):
        pbrl_jax.sweep(tiny.config, grid={"teacher.eps_mistak": [0.0, 0.1]})
    with pytest.raises(ConfigError, match="preset names"):
        pbrl_jax.sweep(tiny.config, grid={"teacher": ["oracle", "liar"]})
    with pytest.raises(ConfigError, match=r"teacher.eps_mistake must be in \[0, 1\]"):
        pbrl_jax.sweep(tiny.config, grid={"teacher.eps_mistake": [0.1, 1.5]})
    # a list of grid points: each point's values checked as an axis's, the points distinct and alike
    with pytest.raises(ConfigError, match="grid points repeat"):
        pbrl_jax.sweep(tiny.config, grid=[{"teacher.eps_mistake": 0.1}, {"teacher.eps_mistake": 0.1}])
    with pytest.raises(ConfigError, match=r"needs the keys \['teacher.eps_mistake'\]"):
        pbrl_jax.sweep(tiny.config, grid=[{"teacher.eps_mistake": 0.1}, {"reward_model.learning_rate": 0.1}])
    with pytest.raises(ConfigError, match="'num_envs' is a static config field"):
        pbrl_jax.sweep(tiny.config, grid=[{"num_envs": 8}, {"num_envs": 16}])
    with pytest.raises(ConfigError, match=r"grid point \{'teacher.eps_mistake': 1.5\}"):
        pbrl_jax.sweep(tiny.config, grid=[{"teacher.eps_mistake": 0.1}, {"teacher.eps_mistake": 1.5}])
    with pytest.raises(ConfigError, match=r"takes numbers, got \[True\]"):  # not merged with 1
        pbrl_jax.sweep(tiny.config, grid=[{"teacher.eps_mistake": 0.1, "reward_model.learning_rate": 1},
                                          {"teacher.eps_mistake": 0.2, "reward_model.learning_rate": True}])
    with pytest.raises(ConfigError, match="'ppo.hidden' is a static config field"):  # a list value
        pbrl_jax.sweep(tiny.config, grid=[{"ppo.hidden": [64, 64]}])
    with pytest.raises(ConfigError, match="holds dicts"):
        pbrl_jax.sweep(tiny.config, grid=[{"teacher.eps_mistake": 0.1}, 0.2])


def test_summary_plot_save_load(swept, tmp_path):
    results, _ = swept
    s = results.summary()
    assert list(s["teacher"]) == TEACHERS and list(s["seeds"]) == [SEEDS, SEEDS]
    final = results.final
    for teacher, row in zip(TEACHERS, s.itertuples(), strict=True):
        g = final[final["teacher"] == teacher]["eval_gt_return"].to_numpy()
        assert row.gt_return_mean == pytest.approx(g.mean())
        assert row.gt_return_std == pytest.approx(g.std(ddof=1))
        # 2 seeds a, b: std |a − b| / √2, CI half-width t(1) · std / √2 = 12.706 · |a − b| / 2
        assert row.gt_return_ci95 == pytest.approx(12.706 * abs(g[0] - g[1]) / 2)
        assert row.labels_used == 12 and row.env_steps == 8 * 20 * 8
    assert t975(1) == 12.706 and t975(35) == t975(30) and t975(10_000) == 1.96
    table = results.to_markdown()
    assert table.startswith("| teacher | seeds |") and "mistake" in table
    path = tmp_path / "curves.png"
    results.plot(str(path))
    assert path.stat().st_size > 1000
    results.save(str(tmp_path / "res"))
    loaded = Results.load(str(tmp_path / "res"))
    pd.testing.assert_frame_equal(loaded.metrics, results.metrics, check_dtype=False)
    pd.testing.assert_frame_equal(loaded.summary(), s, check_dtype=False)
    assert loaded.grid == {"teacher": TEACHERS} and loaded.config["env"] == "point_mass"
    assert (tmp_path / "res" / "summary.md").read_text().strip() == table


def test_memory_guard_refuses_oversized_sweeps(tiny, swept, monkeypatch):
    results, _ = swept
    state, chunk = results.info["state_bytes_per_device"], results.info["program_bytes_per_device"]["chunk"]
    assert chunk > state > 0
    # a limit below the train state: refused before compiling (another static config, not cached)
    monkeypatch.setattr(compiled, "device_memory_limit", lambda: state // 2)
    small = pbrl_jax.default_config()
    small.update(tiny.config.to_dict())
    small.num_eval_envs = 8
    with pytest.raises(ConfigError, match=r"train state \(before compiling\) needs") as e:
        pbrl_jax.sweep(small, seeds=SEEDS, grid={"teacher": TEACHERS}, progress=False)
    assert f"{state // 2} bytes" in str(e.value)
    # a limit the state fits but the compiled chunk program does not
    monkeypatch.setattr(compiled, "device_memory_limit", lambda: state + 1)
    with pytest.raises(ConfigError, match="chunk program needs .* per device"):
        pbrl_jax.sweep(tiny.config, seeds=SEEDS, grid={"teacher": TEACHERS}, progress=False)


CONFIG_FILE = """
import sys
sys.path.insert(0, {tests!r})
from conftest import tiny_config

GRID = {{"teacher": {teachers!r}}}
SEEDS = {seeds}


def get_config():
    return tiny_config()
"""


def test_cli_sweep(swept, tmp_path, capsys):
    results, _ = swept
    cfg = tmp_path / "tiny_sweep.py"
    cfg.write_text(CONFIG_FILE.format(tests=TESTS_DIR, teachers=TEACHERS, seeds=SEEDS))
    out = tmp_path / "sweep"
    # GRID and SEEDS of the file are the defaults; --set overrides a field (to its own value)
    assert main(["sweep", "--config", str(cfg), "--no-progress", "--out", str(out),
                 "--set", "feedback.budget=12"]) == 0
    stdout = capsys.readouterr().out
    assert "| teacher | seeds |" in stdout and "| mistake |" in stdout and "4 runs" in stdout
    for name in ("metrics.csv", "runs.csv", "summary.csv", "summary.md", "config.json", "grid.json",
                 "info.json", "curves.png"):
        assert (out / name).exists(), name
    assert json.loads((out / "grid.json").read_text()) == {"teacher": TEACHERS}
    df = pd.read_csv(out / "metrics.csv")
    np.testing.assert_allclose(df["eval_gt_return"], results.metrics["eval_gt_return"], rtol=1e-6)
    # explicit --grid / --seeds, numbers parsed; then a static axis: exit 2 with the message
    assert main(["sweep", "--config", str(cfg), "--no-progress", "--out", str(tmp_path / "g"),
                 "--seeds", "2", "--grid", "teacher.eps_mistake=0,0.3"]) == 0
    summary = pd.read_csv(tmp_path / "g" / "summary.csv")
    assert list(summary["teacher.eps_mistake"]) == [0.0, 0.3]
    capsys.readouterr()
    assert main(["sweep", "--config", str(cfg), "--grid", "num_envs=8,16"]) == 2
    assert "static config field" in capsys.readouterr().err
