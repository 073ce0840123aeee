"""``benchmarks/dmc_gpu.sh``'s control flow, with a stand-in for Python: what each step runs.

The GPU script is only ever run on a device, where a wrong command costs a 10-minute call. Here
``PYTHON`` is a stub that records its arguments, answers ``fit_budget.py`` and, as a sweep would,
leaves a checkpoint in the run directory, so the script's choices are checked exactly: the
overrides of ``DMC_ENVS``, QPA's window per env, and ``DMC_CKPT``'s resume of a cut run.
"""

from __future__ import annotations

import json
import os
import pathlib
import stat
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "dmc_gpu.sh"

STUB = """#!/usr/bin/env bash
echo "XLA_FLAGS=${XLA_FLAGS:-} $*" >> "$CALLS"
if [ "$1" = benchmarks/fit_budget.py ]; then echo feedback.budget=70; exit 0; fi
dir=""
while [ $# -gt 0 ]; do
  case "$1" in --out|--resume) dir=$2; shift ;; esac
  shift
done
mkdir -p "$dir/checkpoints/3" && echo ok > "$dir/metrics.csv"
"""


@pytest.fixture()
def stub(tmp_path):
    py = tmp_path / "py"
    py.write_text(STUB)
    py.chmod(py.stat().st_mode | stat.S_IEXEC)
    return py


def run(tmp_path, stub, *args, **env):
    calls = tmp_path / "calls.txt"
    full = {**os.environ, "PYTHON": str(stub), "CALLS": str(calls), "DMC_WORK": str(tmp_path / "work"), **env}
    for k in ("DMC_ENVS", "DMC_CKPT", "DMC_ONLY", "DMC_SET", "XLA_FLAGS"):
        if k not in env:
            full.pop(k, None)
    p = subprocess.run(["bash", str(SCRIPT), str(tmp_path / "out"), *args], cwd=ROOT, env=full,
                       capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    calls = calls.read_text().splitlines()  # each command the stub ran, with its XLA_FLAGS
    steps = [json.loads(line) for line in (tmp_path / "out" / "steps.jsonl").read_text().splitlines()]
    return calls, steps


def sweeps_of(calls):
    """The argument lists of the ``pbrl_jax.cli`` commands among ``calls``."""
    return [line.split() for line in calls if "pbrl_jax.cli" in line]


def sets_of(argv):
    return dict(a.split("=", 1) for a in argv[argv.index("--set") + 1:])


def test_ten_envs_keep_one_update_per_transition_and_qpa_gets_ten_episodes(tmp_path, stub):
    calls, steps = run(tmp_path, stub, "methods", "150000", DMC_ENVS="10", DMC_ONLY="qpa_100")
    sweeps = sweeps_of(calls)
    assert len(sweeps) == 1 and [s["step"] for s in steps] == ["walker_qpa_100"]
    s = sets_of(sweeps[0])
    assert (s["num_envs"], s["sac.utd"], s["rollout_length"]) == ("10", "10", "5")  # 10 × 5 = 50 a step
    assert s["feedback.query_window"] == "10000"  # 100 episodes of 1,000 steps in rows of 10 envs
    assert s["qpa.window"] == "1000"  # QPA's 10 episodes: 10,000 transitions / 10 envs
    assert s["feedback.budget"] == "70" and s["total_env_steps"] == "150000"
    assert s["checkpoint_every"] == "0"


def test_a_second_call_resumes_the_cut_run_only_with_dmc_ckpt(tmp_path, stub):
    first = sweeps_of(run(tmp_path, stub, "gtsac", "500000", DMC_CKPT="2")[0])
    assert sets_of(first[0])["checkpoint_every"] == "2" and "--resume" not in first[0]
    calls, steps = run(tmp_path, stub, "gtsac", "500000", DMC_CKPT="2")
    both = sweeps_of(calls)
    work = str(tmp_path / "work" / "walker_gt_sac")
    assert both[1][both[1].index("sweep"):] == ["sweep", "--resume", work, "--no-progress"]
    assert [s["rc"] for s in steps] == [0, 0]
    log = (tmp_path / "work" / "walker_gt_sac.log").read_text()
    assert log.count("== ") == 2  # the resumed step's log follows the first call's
    # without DMC_CKPT a rerun starts again from step 0 (the checkpoint left by the stub is ignored)
    again = sweeps_of(run(tmp_path, stub, "gtsac", "500000")[0])
    assert "--resume" not in again[2] and sets_of(again[2])["checkpoint_every"] == "0"


def test_the_compile_part_measures_both_gpu_configs_with_and_without_autotuning(tmp_path, stub):
    calls, steps = run(tmp_path, stub, "compile")
    assert [s["step"] for s in steps] == [
        "compile_arm_reach_prefppo_gpu", "compile_arm_reach_prefppo_gpu_autotune0",
        "compile_arm_reach_pebble_gpu", "compile_arm_reach_pebble_gpu_autotune0"]
    for line, s in zip(calls, steps, strict=True):
        config = "configs/" + s["step"].removeprefix("compile_").removesuffix("_autotune0") + ".py"
        assert f"benchmarks/compile_s.py --config {config} --skip-parallel" in line
        assert ("--xla_gpu_autotune_level=0" in line) == s["step"].endswith("_autotune0")


def test_cheetah_dtypes_runs_gt_sac_on_cheetah_once_per_dtype_and_dmc_only_picks_one(tmp_path, stub):
    calls, steps = run(tmp_path, stub, "cheetah_dtypes", "150000", DMC_ENVS="10")
    sweeps = sweeps_of(calls)
    assert [s["step"] for s in steps] == ["cheetah_gt_sac_float32", "cheetah_gt_sac_bfloat16"]
    for argv, dtype in zip(sweeps, ("float32", "bfloat16"), strict=True):
        assert argv[argv.index("--config") + 1] == "configs/dmc/cheetah_run_sac.py"
        assert argv[argv.index("--out") + 1].endswith(f"cheetah_gt_sac_{dtype}")
        s = sets_of(argv)
        assert s["sac.compute_dtype"] == dtype and s["num_envs"] == "10"
    (tmp_path / "b").mkdir()
    only = run(tmp_path / "b", stub, "cheetah_dtypes", "150000", DMC_ONLY="bfloat16")[1]
    assert [s["step"] for s in only] == ["cheetah_gt_sac_bfloat16"]


def test_the_carry_part_times_both_carried_states_at_bprefs_sizes(tmp_path, stub):
    calls, steps = run(tmp_path, stub, "carry")
    assert [s["step"] for s in steps] == ["carried_state"] and len(calls) == 1
    assert "benchmarks/carried_state.py --gpu-sizes --seeds 5" in calls[0]


def test_the_resets_part_times_both_draw_schedules_at_bprefs_sizes(tmp_path, stub):
    calls, steps = run(tmp_path, stub, "resets")
    assert [s["step"] for s in steps] == ["fresh_resets"] and len(calls) == 1
    assert "benchmarks/fresh_resets.py --gpu-sizes --seeds 5" in calls[0]


def test_reeds_pebble_baselines_ask_reeds_budgets_a_session(tmp_path, stub):
    calls, steps = run(tmp_path, stub, "methods", "150000", DMC_ONLY="pebble_50 pebble_500")
    assert [s["step"] for s in steps] == ["walker_pebble_50", "walker_pebble_500"]
    budgets = [line for line in calls if "fit_budget.py" in line]
    for argv, line, config, budget, per in zip(
            sweeps_of(calls), budgets, ("walker_walk_pebble_100.py", "walker_walk_pebble.py"),
            ("50", "500"), ("5", "50"), strict=True):
        assert argv[argv.index("--config") + 1] == f"configs/dmc/{config}"
        assert f"feedback.budget={budget} feedback.queries_per_session={per}" in line  # the budget fitted
        assert sets_of(argv)["feedback.queries_per_session"] == per


def test_the_cmdbuf_part_times_step_and_iteration_with_and_without_command_buffers(tmp_path, stub):
    calls, steps = run(tmp_path, stub, "cmdbuf")
    assert [s["step"] for s in steps] == ["env_steps_default", "iteration_default", "env_steps_graphs",
                                          "iteration_graphs"]
    cb = "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"
    for line, s in zip(calls, steps, strict=True):  # the stub logs "XLA_FLAGS=<its value> <args>"
        graphs = s["step"].endswith("_graphs")
        assert line.startswith(f"XLA_FLAGS={cb} " if graphs else "XLA_FLAGS= ")  # unset, not blank
        script = ("env_steps_per_sec.py" if s["step"].startswith("env_steps")
                  else "fresh_resets.py --gpu-sizes")
        assert f"benchmarks/{script}" in line and "dmc_walker_walk" in line
    (tmp_path / "b").mkdir()  # the caller's own flags are kept, the mode's added after them
    calls, _ = run(tmp_path / "b", stub, "cmdbuf", XLA_FLAGS="--xla_dump_to=/tmp/x")
    assert [line.split(" benchmarks/")[0] for line in calls] == [
        "XLA_FLAGS=--xla_dump_to=/tmp/x", "XLA_FLAGS=--xla_dump_to=/tmp/x",
        f"XLA_FLAGS=--xla_dump_to=/tmp/x {cb}", f"XLA_FLAGS=--xla_dump_to=/tmp/x {cb}"]
