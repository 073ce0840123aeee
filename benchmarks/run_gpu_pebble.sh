#!/usr/bin/env bash
# The GPU figures of the PEBBLE issue, in one command (run from the project root on a GPU host):
#   bash benchmarks/run_gpu_pebble.sh [OUT_DIR]        (default benchmarks/results)
# 1. the learning run: PEBBLE, 16 seeds × 32 envs, 512k env steps and 1,000 oracle labels each;
# 2. GT-SAC on the same budget (same config, reward_source=ground_truth);
# 3. GT-SAC and PEBBLE env steps/s and gradient updates/s for 1, 4 and 16 seeds in one vmapped
#    program each, the state memory per seed and the largest seed count that fits the device.
set -euo pipefail
out=${1:-benchmarks/results}
mkdir -p "$out/pebble_gpu" "$out/gt_sac_gpu"
python3 -m pbrl_jax.cli train --config configs/arm_reach_pebble_gpu.py --no-progress --out "$out/pebble_gpu"
python3 -m pbrl_jax.cli train --config configs/arm_reach_pebble_gpu.py --no-progress \
  --set reward_source=ground_truth --out "$out/gt_sac_gpu"
python3 benchmarks/steps_per_sec.py --config configs/arm_reach_pebble_gpu.py --num-seeds 1 4 16 \
  --iters 40 --repeats 1 --out "$out/pebble_steps_per_sec_gpu.json"
