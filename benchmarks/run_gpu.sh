#!/usr/bin/env bash
# The GPU figures of the PrefPPO issue, in one command (run from the project root on a GPU host):
#   bash benchmarks/run_gpu.sh [OUT_DIR]        (default benchmarks/results)
# 1. steps/s of raw physics, GT-reward PPO and PrefPPO at 4096 envs (same code, same device);
# 2. the learning run: PrefPPO, 4 seeds x 4096 envs, 1,000 oracle labels, arm_reach;
# 3. GT-reward PPO on the same budget (same config, reward_source=ground_truth).
set -euo pipefail
out=${1:-benchmarks/results}
mkdir -p "$out/prefppo_gpu" "$out/gt_ppo_gpu"
python3 benchmarks/steps_per_sec.py --config configs/arm_reach_prefppo_gpu.py --num-envs 4096 \
  --out "$out/steps_per_sec_gpu.json"
python3 -m pbrl_jax.cli train --config configs/arm_reach_prefppo_gpu.py --no-progress --out "$out/prefppo_gpu"
python3 -m pbrl_jax.cli train --config configs/arm_reach_prefppo_gpu.py --no-progress \
  --set reward_source=ground_truth --out "$out/gt_ppo_gpu"
