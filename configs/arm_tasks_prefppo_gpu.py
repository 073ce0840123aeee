"""PrefPPO on a manipulation task for one GPU (issue: PbRL on manipulation, ≤ 2,000 oracle labels,
≥ 4 seeds in one program): the GT-PPO calibration config (configs/arm_tasks_gt_ppo_gpu.py) on the
learned reward, 2,000 labels in 40 sessions of 50, a 3 × 256 ensemble. Pick the task with
`--set env=arm_button_press`; compare with the same config's `reward_source=ground_truth`."""

import os

from pbrl_jax.cli import load_config


def get_config():
    c = load_config(os.path.join(os.path.dirname(os.path.abspath(__file__)), "arm_tasks_gt_ppo_gpu.py"))
    c.unlock()
    c.reward_source = "learned"
    c.reward_model.hidden = (256, 256, 256)
    c.reward_model.batch_size = 128
    c.feedback.budget = 2000
    c.feedback.queries_per_session = 50
    c.feedback.session_every = 4
    c.feedback.segments_per_iter = 1024
    c.feedback.pool_capacity = 8192
    c.lock()
    return c
