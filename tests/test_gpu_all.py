"""benchmarks/gpu_all.sh, the one command for every GPU figure, at CPU toy sizes: each step's
result is written and packed as soon as it exists, a step over its limit is recorded (rc 124) with
what it wrote before the cut kept, the next step still runs, and every benchmark JSON names its
device, JAX version and command. Its training step uses tests/test_cli.py's TINY config: whichever
of the two runs first compiles those programs into the suite's shared compile cache, and the other
loads them (the two files may run on either worker, in either order)."""

import json
import os
import signal
import subprocess
import sys
import tarfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_gpu_all_toy_run(tmp_path):
    out, tar = tmp_path / "res", tmp_path / "res.tgz"
    path = ROOT + os.pathsep + os.environ.get("PYTHONPATH", "")
    env = {**os.environ, "PYTHON": sys.executable, "PYTHONPATH": path}
    proc = subprocess.run(["bash", "benchmarks/gpu_all.sh", str(out), "--toy", "--tar", str(tar)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    steps = [json.loads(line) for line in (out / "steps.jsonl").read_text().splitlines()]
    assert [(s["step"], s["rc"]) for s in steps] == [("env_steps", 0), ("over_limit", 124), ("train_tiny", 0),
                                                     ("compare_spec", 0)]
    assert (out / "over_limit" / "metrics.csv").read_text() == "partial\n"  # a cut step's results so far
    assert "rlif_value" in (out / "log.txt").read_text()  # pbrl compare's spec, printed by its step
    records = json.loads((out / "env_steps_per_sec.json").read_text())
    assert records and all({"device", "jax_version", "command"} <= set(r) for r in records)
    summary = json.loads((out / "tiny" / "summary.json").read_text())
    assert summary["labels_used"] == 12
    assert not (out / "tiny" / "checkpoints").exists()  # checkpoints stay in scratch, outside OUT
    with tarfile.open(tar) as t:
        names = t.getnames()
    assert "res/tiny/summary.json" in names and "res/steps.jsonl" in names


def test_only_runs_the_named_steps_and_refuses_an_unknown_name(tmp_path):
    out = tmp_path / "res"
    env = {**os.environ, "PYTHON": sys.executable}
    args = ["bash", "benchmarks/gpu_all.sh", str(out), "--toy", "--only", "over_limit,no_such_step"]
    proc = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    steps = [json.loads(line)["step"] for line in (out / "steps.jsonl").read_text().splitlines()]
    assert steps == ["over_limit"]  # env_steps, train_tiny and compare_spec were skipped
    assert proc.returncode == 2 and "no step named no_such_step" in proc.stderr


def test_limit_replaces_every_step_s_own_timeout_and_refuses_a_bad_value(tmp_path):
    out = tmp_path / "res"
    env = {**os.environ, "PYTHON": sys.executable}
    args = ["bash", "benchmarks/gpu_all.sh", str(out), "--toy", "--only", "over_limit", "--limit", "1"]
    proc = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    (step,) = [json.loads(line) for line in (out / "steps.jsonl").read_text().splitlines()]
    # over_limit's own limit is 3 s; under --limit 1 it is cut at 1 s (its sleep is 30 s)
    assert (step["step"], step["rc"], step["limit_s"]) == ("over_limit", 124, 1)
    assert step["wall_s"] < 3
    for bad, says in [(["0"], "--limit takes a whole number"), (["5s"], "--limit takes a whole number"),
                      ([""], "--limit takes a whole number"), ([], "--limit needs a value")]:
        args = ["bash", "benchmarks/gpu_all.sh", str(tmp_path / "bad"), "--toy", "--limit", *bad]
        proc = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and says in proc.stderr, (bad, proc.stderr)
        assert not (tmp_path / "bad").exists()


def test_compare_from_seeds_the_work_directory_and_the_pack_leaves_checkpoints_out(tmp_path):
    """--compare-from copies an earlier call's comparison work directory (experts, finished arms)
    into OUT/rlif_vs_rlhf/work, where `pbrl compare` reuses them; the pack brings the work
    directory back without its train-state checkpoints."""
    earlier = tmp_path / "earlier"
    (earlier / "experts" / "arm_push").mkdir(parents=True)
    (earlier / "experts" / "arm_push" / "experts.json").write_text("[]")
    (earlier / "runs" / "arm_push" / "gt_sac" / "checkpoints").mkdir(parents=True)
    (earlier / "runs" / "arm_push" / "gt_sac" / "checkpoints" / "state").write_text("big")
    out = tmp_path / "res"
    env = {**os.environ, "PYTHON": sys.executable}
    args = ["bash", "benchmarks/gpu_all.sh", str(out), "--toy", "--only", "over_limit", "--compare-from",
            str(earlier)]
    proc = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    work = out / "rlif_vs_rlhf" / "work"
    assert (work / "experts" / "arm_push" / "experts.json").read_text() == "[]"
    with tarfile.open(out / "results.tgz") as t:
        names = t.getnames()
    assert "res/rlif_vs_rlhf/work/experts/arm_push/experts.json" in names
    assert "res/rlif_vs_rlhf/work/runs/arm_push/gt_sac" in names
    assert not [n for n in names if "checkpoints" in n]
    proc = subprocess.run(["bash", "benchmarks/gpu_all.sh", str(tmp_path / "bad"), "--toy", "--compare-from",
                           str(tmp_path / "missing")], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "is not a directory" in proc.stderr and not (tmp_path / "bad").exists()
    # OUT already holds a work directory (a rerun on a warm machine): not merged into, refused
    proc = subprocess.run(args, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 2 and "is not empty" in proc.stderr, proc.stderr


def test_a_step_s_results_so_far_reach_out_while_it_runs(tmp_path):
    """A device call cut mid-step (the whole script killed, not the step's own timeout) still
    returns what the step wrote: the keeper collects and packs every GPU_ALL_KEEP_S seconds — by
    default into OUT/results.tgz, which holds everything under OUT but itself."""
    out = tmp_path / "res"
    tar = out / "results.tgz"
    env = {**os.environ, "PYTHON": sys.executable, "GPU_ALL_KEEP_S": "1"}
    args = ["bash", "benchmarks/gpu_all.sh", str(out), "--toy", "--only", "over_limit"]
    proc = subprocess.Popen(args, cwd=ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while not (tar.exists() and (out / "over_limit" / "metrics.csv").exists()):
            assert proc.poll() is None and time.monotonic() < deadline, "nothing reached OUT mid-step"
            time.sleep(0.1)
        # Still inside the step: it has not been recorded yet, so the copy came from the keeper.
        assert not (out / "steps.jsonl").exists()
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the device's cut: nothing after this runs
        proc.wait()
    assert (out / "over_limit" / "metrics.csv").read_text() == "partial\n"
    with tarfile.open(tar) as t:
        assert "res/over_limit/metrics.csv" in t.getnames()
        assert not [n for n in t.getnames() if "results.tgz" in n]


def test_an_unknown_part_is_refused_before_anything_runs(tmp_path):
    out = tmp_path / "res"
    proc = subprocess.run(["bash", "benchmarks/gpu_all.sh", str(out), "--full", "19"], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "no part 19" in proc.stderr
    assert not out.exists()  # nothing ran, nothing was written
    env = {**os.environ, "GPU_ALL_KEEP_S": "0"}
    proc = subprocess.run(["bash", "benchmarks/gpu_all.sh", str(out), "--toy"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "GPU_ALL_KEEP_S" in proc.stderr
    assert not out.exists()


def test_plan_lists_a_part_s_steps_and_limits_and_runs_nothing(tmp_path):
    """--plan prints each step with its limit and their sum (the most device time the part can
    take), as --only and --limit would shape them, and creates nothing."""
    out = tmp_path / "res"

    def plan(*args):
        proc = subprocess.run(["bash", "benchmarks/gpu_all.sh", str(out), *args, "--plan"], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        return proc.stdout.splitlines()

    lines = plan("--full", "6")
    assert [ln.split()[:2] for ln in lines[:2]] == [["methods_pebble", "240"], ["methods_surf", "310"]]
    assert lines[-1].startswith("part full6: at most 550 s of steps")
    assert plan("--full", "6", "--only", "methods_surf", "--limit", "100")[-1].startswith(
        "part full6: at most 100 s of steps")
    assert len(plan("--full", "8")) == 3  # a step per task, then the sum
    # figure 1's whole runs end with their ratios, read on the host from the runs just collected
    lines = plan("--full", "17")
    assert lines[-2].split() == ["fig1_whole_runs", "20", "s", "bash", "-c", "whole_runs"]
    assert lines[-1].startswith("part full17: at most 520 s of steps")
    # --compare-set reaches pbrl compare as --set, every pair in order; a word a shell would read is refused
    lines = plan("--full", "8", "--compare-set", "seeds=8", "--compare-set", "pebble.feedback.budget=2000")
    assert lines[0].endswith("--tasks arm_push --set seeds=8 pebble.feedback.budget=2000"), lines[0]
    # --compare-config names the spec file instead of configs/rlif_vs_rlhf_gpu.py
    lines = plan("--full", "8", "--compare-config", "configs/rlif_vs_rlhf_gpu_labels.py")
    assert lines[1].endswith("compare_copy configs/rlif_vs_rlhf_gpu_labels.py --tasks arm_button_press")
    bad = "--compare-set takes KEY=VALUE"
    for args, says in ((["--full", "8", "--compare-set", "seeds=8;touch x"], bad),
                       (["--full", "8", "--compare-set", "metrics=(success,)"], bad),
                       (["--full", "8", "--compare-config", "configs/none.py"], "a spec file under configs/"),
                       (["--full", "8", "--compare-config", "/etc/x.py"], "a spec file under configs/"),
                       (["--full", "8", "--compare-config", "configs/../tests/conftest.py"],
                        "a spec file under configs/"),
                       (["--full", "9", "--compare-set", "seeds=8"], "for --full 8"),
                       (["--full", "9", "--compare-config", "configs/rlif_vs_rlhf_gpu.py"], "for --full 8")):
        proc = subprocess.run(["bash", "benchmarks/gpu_all.sh", str(out), *args, "--plan"], cwd=ROOT,
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2 and says in proc.stderr, (args, proc.stderr)
    assert not out.exists()


def test_flag_parts_unset_a_blank_xla_flags_and_join_the_caller_s(tmp_path):
    """The default-flags steps of parts 14 and 15 must not pass XLA a blank XLA_FLAGS (XLA reads
    " " as a file name and stops at start: session 35 lost both default steps so); with the
    caller's own XLA_FLAGS, every step keeps them and the compared flag is added after them."""
    def plan(part, **env):
        cmd = ["bash", "benchmarks/gpu_all.sh", str(tmp_path / "res"), "--full", part, "--plan"]
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=60,
                              env={**{k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}, **env})
        assert proc.returncode == 0, proc.stderr
        return {ln.split()[0]: ln for ln in proc.stdout.splitlines()[:-1]}

    for part, mode, flag in (("14", "graphs", "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL"),
                             ("15", "noautotune", "--xla_gpu_autotune_level=0")):
        steps = plan(part)
        assert len(steps) == 4
        for name, line in steps.items():
            if name.endswith("_default"):
                assert " env -u XLA_FLAGS " in line and "XLA_FLAGS=" not in line
            else:
                assert name.endswith(f"_{mode}") and f" env XLA_FLAGS={flag} " in line
        for name, line in plan(part, XLA_FLAGS="--xla_dump_to=/tmp/x").items():
            want = "--xla_dump_to=/tmp/x" + (f" {flag}" if name.endswith(f"_{mode}") else "")
            assert f" env XLA_FLAGS={want} " in line


def test_xla_env_gives_env_one_argument_holding_every_flag():
    """gpu_all.sh's xla_env, run alone: the caller's flags and the step's in ONE argument of
    env(1), blanks collapsed (a word-split array would hand env the second flag as a command), and
    `-u XLA_FLAGS` where both are blank."""
    script = open(os.path.join(ROOT, "benchmarks", "gpu_all.sh")).read()
    start = script.index("xla_env() {")
    helper = script[start:script.index("\n}\n", start) + 3]

    def xenv(caller, flags):
        prog = helper + f'xla_env "{flags}"\nprintf "[%s]" "${{xenv[@]}}"\n'
        env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
        if caller is not None:
            env["XLA_FLAGS"] = caller
        return subprocess.run(["bash", "-uc", prog], env=env, capture_output=True, text=True,
                              check=True).stdout

    assert xenv(" --a   --b ", "--c") == "[XLA_FLAGS=--a --b --c]"
    assert xenv(None, "--c") == "[XLA_FLAGS=--c]"
    assert xenv(" ", "") == xenv(None, "") == "[-u][XLA_FLAGS]"
