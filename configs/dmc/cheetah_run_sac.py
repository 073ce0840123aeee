"""GT-SAC on cheetah_run at B-Pref's SAC settings: the SAC upper bound of the cheetah_run figures.

B-Pref ships no cheetah_run script; the papers that report cheetah_run (QPA, MRN, RIME) run B-Pref's
SAC on it (huxiao09/QPA `run_QPA.sh`, CJReinforce/RIME_ICML2024 `run_parallel.sh`: SAC lr 5e-4,
1M steps). As `walker_walk_sac.py`: 5,000 random seed steps, then SAC on the true reward, no
unsupervised phase.
"""

import os

from pbrl_jax.cli import load_module

bpref = load_module(os.path.join(os.path.dirname(os.path.abspath(__file__)), "bpref_pebble.py")).get_config


def get_config():
    c = bpref(env="dmc_cheetah_run", steps=1_000_000)
    c.reward_source = "ground_truth"
    c.pebble.random_steps = 5000
    return c
