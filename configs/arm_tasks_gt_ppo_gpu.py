"""Calibration of the arm task suite: PPO on the ground-truth reward, one GPU, 4 seeds × 2048
envs, 20M env steps per seed. Pick the task with `--set env=arm_push` (any registered arm task);
`benchmarks/calibrate_tasks.sh` runs every task. A task that PPO cannot learn with its true reward
tells us nothing about PbRL, so this is the check that comes before any preference run.

PPO trains on the true reward × 0.1 (`ppo.reward_scale`, Brax PPO's `reward_scaling`): the arm
tasks pay 1-10 a step, and unscaled the critic's loss grows to ~1,000 while the actor's and the
critic's gradients share one global-norm clip. On CPU at reduced scale (1 seed × 128 envs, 2M
steps; benchmarks/results/cpu_calibration/) arm_push reached 0.97 success with the scale against
0.59 without it (0.55 against 0.14 at 1M). Runs before session 24 had 1.0: add
`ppo.reward_scale=1.0` to repeat them."""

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
    c.ppo.reward_scale = 0.1  # see above
    c.lock()
    return c
