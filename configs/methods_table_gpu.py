"""The methods table on one GPU: PEBBLE, SURF, RUNE, QPA and RIME × teachers {oracle, mistake}
× 4 seeds on ``arm_button_press`` (a manipulation task), one compile per method:

    pbrl sweep --config configs/methods_table_gpu.py \\
        --grid method=pebble,surf,rune,qpa,rime teacher=oracle,mistake --seeds 4 --out runs/methods_table

(``benchmarks/gpu_all.sh OUT --full 6``, ``--full 7`` and ``--full 12`` run it, a method per step:
on an H100 189–202 s for PEBBLE, RUNE, QPA or RIME and 254 s for SURF, 65–74 s of it compiling;
``benchmarks/results/gpu/run7_h100_session34/`` and ``run8_session35/``, whose README has the
whole table.) Sizes as
``configs/arm_reach_pebble_gpu.py`` (32 envs per run, SAC 256 × 256, batch 512, reference-sized
ensemble), 512k env steps and 500 labels per seed in 20 sessions of 25 (PEBBLE's Meta-World runs
take 1M steps and 10k labels: scale ``total_env_steps`` and ``feedback.budget`` for those). Each
method's preset (``pbrl_jax.methods.PRESETS``) is applied on top; QPA's window is one episode of
every env per session interval. ``--set env=arm_push`` for the other manipulation task.

One reward-fit schedule for all but RIME: PEBBLE, SURF, RUNE and QPA fit by the config's steps
(200 Adam steps a session), since their papers' schedules are tuned per task (PEBBLE's and SURF's
Meta-World scripts ≤ 10 and ≤ 20 epochs, QPA's 200 to 2,000 updates) and none is theirs on these
tasks. RIME's preset brings RIME's own schedule (≤ 10 epochs with its learning-rate warm-up and
least-epochs rule, part of the method), so its row is RIME as published; on CPU that schedule alone
took PEBBLE from 0.77 to 0.31 success here (``benchmarks/results/cpu_pebble_manip/``). RIME's
switches on the shared fit instead: ``--grid method=pebble --set rime.enabled=true
rime.warm_start=true``.

Why 500 labels, not the 1,000 of the arm_reach sizes: with 1,000 oracle labels PEBBLE already
matches GT-SAC on button (CPU, 4 seeds × 16 envs, 300k steps: 0.98 ± 0.04 success against 1.00),
so the oracle column could not tell the methods apart. With 500 (same CPU sizes, 2 seeds, the same
keys for every method) they differ: PEBBLE 0.77 ± 0.32, SURF 0.88 ± 0.17, RUNE 0.59 ± 0.57, QPA
0.05 ± 0.07, RIME 0.00 (QPA and RIME rise to 0.41 and 0.34, then fall); with 200, PEBBLE 0.10
(``benchmarks/results/cpu_pebble_manip/``)."""

import os

from pbrl_jax.cli import load_module


def get_config():
    here = os.path.dirname(os.path.abspath(__file__))
    c = load_module(os.path.join(here, "arm_reach_pebble_gpu.py")).get_config()  # the sizes
    c.env = "arm_button_press"
    c.num_seeds = 4
    c.qpa.window = 400  # = feedback.query_window
    c.feedback.budget = 500
    c.feedback.queries_per_session = 25  # the same 20 sessions, one every 40 iterations
    return c
