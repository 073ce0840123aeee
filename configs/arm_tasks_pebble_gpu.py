"""PEBBLE on a manipulation task for one GPU (issue 13, figure 4: PEBBLE and PrefPPO on arm_push and
one more task, ≤ 2,000 oracle labels a seed, ≥ 4 seeds in one program): 4 seeds × 32 envs, 1.02M
env steps per seed, 100-step episodes; SAC 256 × 256, batch 512, 16 gradient updates per step of
the 32 envs (0.5 per transition: 512k updates a seed); 2,000 oracle labels in 40 sessions of 50,
one every 40 iterations (12,800 env steps) after the 10k random and pre-training steps, so all are
asked by ~520k steps; segments of 50 steps (B-Pref's H; half a 100-step episode); a 3 × 256 reward
ensemble. Pick the task with `--set env=arm_button_press`; the GT-SAC baseline is
`--set reward_source=ground_truth`. `bash benchmarks/gpu_all.sh OUT --full 9` runs both
on arm_push, `--full 10` on arm_button_press.

Why these sizes: on CPU (1 seed × 16 envs, 500k steps; benchmarks/results/cpu_pebble_manip/) GT-SAC
learned arm_button_press by 80k steps but reached only 0.73 on arm_push at 500k, still rising, so
the run is twice as long. PEBBLE learned button with 1,000 labels (1.00, 3 × 128 or 3 × 256 alike)
and did not learn push with 1,000 or 2,000 (0.17, 0.25): the issue's cap of 2,000 is used here.
The buffer holds the whole run, as in the arm_reach config.

Why 16 updates a step, not arm_reach's 4: GT-SAC on arm_push is starved of updates at 4. On CPU
(16 envs, SAC 128 × 128) 16 updates a step (1 per transition, as PEBBLE) reached 0.62 success at
300k steps (2 seeds: 0.91, 0.34; 300k updates) against 0.30 with 4 (4 seeds; 75k updates), and 4
for 1M steps (250k updates) reached 0.58 (`benchmarks/results/cpu_pebble_manip/`): success tracks
the number of updates more than the env steps. At 32 envs, 4 would be 128k updates a seed.

Why 50-step segments, not the default 25: H = 50 is B-Pref's segment length, so the figure is
at the published setting. It did not measure better on CPU (same scale, 2,000 labels, 16 updates
a step, 300k steps): PEBBLE reached 0.44 ± 0.23 success on arm_push with H = 50 (6 seeds) against
0.33 ± 0.13 with H = 25 (2 seeds), intervals that overlap almost entirely; GT-SAC 0.67 ± 0.21 (6
seeds)."""

import os

from pbrl_jax.cli import load_config


def get_config():
    c = load_config(os.path.join(os.path.dirname(os.path.abspath(__file__)), "arm_reach_pebble_gpu.py"))
    c.unlock()
    c.env = "arm_push"
    c.episode_length = 100
    c.num_seeds = 4
    c.total_env_steps = 1_024_000  # 64 chunks of 50 iterations × 32 envs × 10 steps
    c.sac.buffer_capacity = 1_024_000
    c.sac.utd = 16.0
    c.feedback.budget = 2000
    c.feedback.queries_per_session = 50
    c.feedback.session_every = 40
    c.feedback.segment_length = 50
    c.lock()
    return c
