#!/usr/bin/env bash
# GPU figures of the arm-suite issue in one command (project root, GPU host):
#   bash benchmarks/calibrate_tasks.sh [OUT_DIR] [TASK ...]     (default benchmarks/results, all arm tasks)
# 1. raw env steps/s per task at 4096 and 16384 envs;
# 2. GT-reward PPO per task (configs/arm_tasks_gt_ppo_gpu.py: 4 seeds × 2048 envs, 20M steps/seed),
#    one run directory per task with summary.json (final success mean ± std) and curve.png.
set -euo pipefail
out=${1:-benchmarks/results}
shift || true
tasks=${*:-arm_reach arm_push arm_pick_place arm_button_press arm_drawer_open arm_door_open}
mkdir -p "$out/calibration"
python3 benchmarks/env_steps_per_sec.py --num-envs 4096 16384 --out "$out/env_steps_per_sec_gpu.json"
for task in $tasks; do
  python3 -m pbrl_jax.cli train --config configs/arm_tasks_gt_ppo_gpu.py --no-progress \
    --set env="$task" --out "$out/calibration/$task" | tail -1
done
