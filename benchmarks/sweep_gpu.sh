#!/usr/bin/env bash
# The B-Pref teacher table on one GPU, in one command (run from the project root on a GPU host):
#   bash benchmarks/sweep_gpu.sh [OUT_DIR] [extra `pbrl sweep` args, e.g. --set total_env_steps=2048000]
# (default OUT_DIR benchmarks/results/bpref_teachers_gpu). PrefPPO on arm_reach, six teachers
# (oracle, stochastic, myopic, mistake, skip, equal) × 8 seeds = 48 runs × 1,024 envs in one
# compiled program (configs/bpref_teachers.py says how it is sized: well under 10 min on an H100).
# Writes OUT_DIR/{metrics.csv, runs.csv, summary.csv, summary.md, curves.png, config.json,
# grid.json, info.json} and OUT_DIR/sweep_gpu.json (device kind, jax version, wall time, runs/s,
# aggregate env steps/s, command). metrics.csv is rewritten after every chunk, so a run cut short
# still leaves its learning curves.
set -euo pipefail
out=${1:-benchmarks/results/bpref_teachers_gpu}
shift || true
mkdir -p "$out"
cmd=(python3 -m pbrl_jax.cli sweep --config configs/bpref_teachers.py --no-progress --out "$out" "$@")
start=$(date +%s.%N)
"${cmd[@]}" | tee "$out/stdout.txt"
end=$(date +%s.%N)
python3 - "$out" "$start" "$end" "${cmd[*]}" <<'PY'
import json, os, sys

out, start, end, command = sys.argv[1], float(sys.argv[2]), float(sys.argv[3]), sys.argv[4]
with open(os.path.join(out, "info.json")) as f:
    info = json.load(f)
record = {
    "device": info["device"], "platform": info["platform"], "num_devices": info["num_devices"],
    "jax_version": info["jax_version"], "num_runs": info["num_runs"],
    "num_envs_per_run": info["num_envs_per_run"], "env_steps_per_run": info["env_steps_per_run"],
    "process_wall_s": round(end - start, 2),  # the whole command: imports, compile, training
    "sweep_wall_s": info["wall_s"], "compile_s": info["compile_s"], "train_s": info["train_s"],
    "runs_per_s": info["num_runs"] / (end - start),
    "env_steps_per_s": info["env_steps_per_s"],  # all runs together, compile excluded
    "env_steps_per_s_incl_compile": info["num_runs"] * info["env_steps_per_run"] / info["wall_s"],
    "bytes_limit_per_device": info["bytes_limit_per_device"],
    "program_bytes_per_device": info["program_bytes_per_device"],
    "checkpoint_bytes": info.get("checkpoint_bytes"), "checkpoint_save_s": info.get("checkpoint_save_s"),
    "command": command,
}
with open(os.path.join(out, "sweep_gpu.json"), "w") as f:
    json.dump(record, f, indent=2)
print(json.dumps(record, indent=2))
PY
