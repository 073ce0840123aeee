"""``configs/rlif_vs_rlhf_gpu.py`` with two more preference arms: PEBBLE with the oracle and with
the ``mistake`` teacher at 2,000 labels a run instead of 500 (200 queries a session instead of 50,
the same 10 sessions over the same 256k env steps). The 500-label arms stay, so the table holds
two points of preference feedback's effort against success, and the verdict sees both.

Every other arm and the experts are the base config's, so a work directory of it (run 11's
``benchmarks/results/gpu/run11_session39/rlif_vs_rlhf_work``) reuses them and trains only the two
new arms, as one program, a task at a time:

    bash benchmarks/gpu_all.sh OUT --full 8 --compare-config configs/rlif_vs_rlhf_gpu_labels.py \\
      --only rlif_vs_rlhf_arm_button_press \\
      --compare-from benchmarks/results/gpu/run11_session39/rlif_vs_rlhf_work

Why: with 500 labels PEBBLE learned neither task in 256k steps (run 11), while with 2,000 labels
(and 1.02M steps, 16 updates a step) it learned arm_button_press to 1.00 (run 6). This asks
whether the labels alone close the gap at the comparison's budget."""

import os

import ml_collections

from pbrl_jax.cli import load_module

LABELS = 2000
QUERIES_PER_SESSION = 200  # 10 sessions, as the base's 500 labels in sessions of 50


def get_config():
    here = os.path.dirname(os.path.abspath(__file__))
    s = load_module(os.path.join(here, "rlif_vs_rlhf_gpu.py")).get_config()
    for teacher in ("oracle", "mistake"):
        s.arms[f"pebble_{teacher}_{LABELS}"] = ml_collections.ConfigDict({
            "base": "pebble", "learner": "pebble", "teacher": f"{teacher}_{LABELS}_labels",
            "feedback": "preference", "preset": teacher,
            "overrides": (f"feedback.budget={LABELS}",
                          f"feedback.queries_per_session={QUERIES_PER_SESSION}")})
    return s
