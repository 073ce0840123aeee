"""The B-Pref teacher table on one GPU: PrefPPO on arm_reach, the six scripted teachers × 8 seeds
= 48 runs in ONE compiled program (`pbrl sweep --config configs/bpref_teachers.py`, or
`bash benchmarks/sweep_gpu.sh`).

Base: configs/arm_reach_prefppo_gpu.py (reference-sized reward ensemble 3 × 256, 1,000 labels in
20 sessions of 50, disagreement sampling), shrunk per run so the whole table fits well under
10 minutes on one H100:

- 1,024 envs per run (48 × 1,024 = 49,152 envs stepping at once; the GPU config has 4 × 4,096);
- 80 PPO iterations of 1,024 × 50 = 4,096,000 env steps per run, 197M for the table;
  sessions every 4 iterations, the last (20th) at iteration 77;
- 16 minibatches of 3,200 steps (4 epochs), 128 evaluation episodes every 10 iterations;
- B-Pref's unsupervised pre-training: 32,000 env steps (rounded up to one iteration of 51,200)
  of PPO on the k-NN state-entropy bonus, then the first session (iteration 1) and a value-head
  reset.

Measured on an H100 (``benchmarks/results/gpu/run7_h100_session34/``): 136 s for the 48 runs,
55 s of it compiling and 71 s training (2.77M env steps/s in all); oracle 0.999 success, mistake
0.709. Memory: the segment pools (8,192 × 25 steps per run) dominate the state, 1.4 GB for all 48
runs (eval_shape; the H100 run held 1.67 GB of state); the sweep's memory guard checks
the compiled programs against the device limit before anything runs. If the machine is slower
than expected, shrink with
`--set total_env_steps=2048000 feedback.session_every=2` (40 iterations, same 20 sessions).

Teacher fields are traced, so the teacher axis costs no recompile; GRID and SEEDS below are the
defaults of `pbrl sweep` for this file.
"""

import os

from pbrl_jax.cli import load_config

GRID = {"teacher": ["oracle", "stochastic", "myopic", "mistake", "skip", "equal"]}
SEEDS = 8


def get_config():
    # locked: fields can change, none can be added
    c = load_config(os.path.join(os.path.dirname(os.path.abspath(__file__)), "arm_reach_prefppo_gpu.py"))
    c.num_seeds = SEEDS  # what `pbrl train` would use; the sweep takes SEEDS per grid point
    c.num_envs = 1024
    c.rollout_length = 50
    c.total_env_steps = 4_096_000  # 80 iterations of 1,024 × 50
    c.eval_every = 10
    c.num_eval_envs = 128
    c.ppo.num_minibatches = 16
    c.feedback.budget = 1000
    c.feedback.queries_per_session = 50
    c.feedback.session_every = 4  # sessions at iterations 1, 5, …, 77 (after pre-training)
    c.prefppo.pretrain_steps = 32_000  # B-Pref's unsupervised steps (also the default)
    c.reward_model.fit = "epochs"  # B-Pref's reward schedule: ≤ 50 epochs (its PrefPPO scripts' re-update)
    c.reward_model.max_epochs = 50
    return c
