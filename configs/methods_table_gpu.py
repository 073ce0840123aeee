"""The methods table on one GPU: PEBBLE, SURF, RUNE, QPA and RIME × teachers {oracle, mistake}
× 4 seeds on ``arm_button_press`` (a manipulation task), one compile per method:

    pbrl sweep --config configs/methods_table_gpu.py \\
        --grid method=pebble,surf,rune,qpa,rime teacher=oracle,mistake --seeds 4 --out runs/methods_table

(``benchmarks/gpu_all.sh OUT --full 6`` and ``--full 7`` run it, a method per step.) Sizes as
``configs/arm_reach_pebble_gpu.py`` (32 envs per run, SAC 256 × 256, batch 512, reference-sized
ensemble), 512k env steps and 1,000 labels per seed in sessions of 50 (PEBBLE's Meta-World runs
take 1M steps and 10k labels: scale ``total_env_steps`` and ``feedback.budget`` for those). Each
method's preset (``pbrl_jax.methods.PRESETS``) is applied on top; QPA's window is one episode of
every env per session interval. ``--set env=arm_push`` for the other manipulation task."""

import os

from pbrl_jax.cli import load_module


def get_config():
    here = os.path.dirname(os.path.abspath(__file__))
    c = load_module(os.path.join(here, "arm_reach_pebble_gpu.py")).get_config()  # the sizes
    c.env = "arm_button_press"
    c.num_seeds = 4
    c.qpa.window = 400  # = feedback.query_window
    return c
