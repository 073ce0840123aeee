"""Calibration of the arm task suite: PPO on the ground-truth reward, one GPU, 4 seeds × 2048
envs, 20M env steps per seed. Pick the task with `--set env=arm_push` (any registered arm task);
`benchmarks/calibrate_tasks.sh` runs every task. A task that PPO cannot learn with its true reward
tells us nothing about PbRL, so this is the check that comes before any preference run."""

from pbrl_jax.config import default_config


def get_config():
    c = default_config()
    c.env = "arm_push"
    c.reward_source = "ground_truth"
    c.num_seeds = 4
    c.num_envs = 2048
    c.episode_length = 100
    c.rollout_length = 50
    c.total_env_steps = 20_480_000  # 200 iterations of 2048 × 50
    c.eval_every = 20
    c.num_eval_envs = 256
    c.ppo.hidden = (256, 256)
    c.ppo.num_minibatches = 32
    c.ppo.epochs = 4
    c.ppo.learning_rate = 3e-4
    c.ppo.gamma = 0.99
    c.ppo.entropy_coef = 1e-3
    c.lock()
    return c
