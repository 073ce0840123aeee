"""PrefPPO on a manipulation task for one GPU (issue: PbRL on manipulation, ≤ 2,000 oracle labels,
≥ 4 seeds in one program): the GT-PPO calibration config (configs/arm_tasks_gt_ppo_gpu.py) on the
learned reward, 2,000 labels in 40 sessions of 50, a 3 × 128 ensemble with batch 128. Pick the task
with `--set env=arm_button_press`; compare with the same config's `reward_source=ground_truth`.

The ensemble is 128 wide, not B-Pref's 256: at reduced scale on CPU (1 seed × 128 envs, 2M steps,
1,000 labels on arm_button_press; benchmarks/results/cpu_pbrl_manip/) every 3 × 256 run failed
(0.03-0.11 success, batch 64 or 128) and every 3 × 128 run learned (1.00, batch 64 or 128). On
the states of the two policies that learned, the wide models barely told the steps with the button
pressed from the rest (mean r̂ 0.54-1.00 against 0.58-0.98) and tracked the true reward poorly
(Pearson 0.18-0.39); the narrow ones separated them (0.58-0.95 against 0.01-0.39; Pearson
0.75-0.88). `benchmarks/learned_reward_vs_true.py` measures this.
`--set 'reward_model.hidden=(256,256,256)'` gives the reference width back.

PPO trains on the learned reward unscaled (`ppo.reward_scale = 1`): it is in [-1, 1] already; the
GT config's 0.1 is for the true reward's 1-10 a step."""

import os

from pbrl_jax.cli import load_config


def get_config():
    c = load_config(os.path.join(os.path.dirname(os.path.abspath(__file__)), "arm_tasks_gt_ppo_gpu.py"))
    c.unlock()
    c.reward_source = "learned"
    c.ppo.reward_scale = 1.0  # the learned reward is in [-1, 1]; the GT config scales the true one
    c.reward_model.hidden = (128, 128, 128)  # not 256: see above
    c.reward_model.batch_size = 128
    c.feedback.budget = 2000
    c.feedback.queries_per_session = 50
    c.feedback.session_every = 4
    c.feedback.segments_per_iter = 1024
    c.feedback.pool_capacity = 8192
    c.lock()
    return c
