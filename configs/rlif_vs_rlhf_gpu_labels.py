"""``configs/rlif_vs_rlhf_gpu.py`` with two more preference arms: PEBBLE with the oracle and with
the ``mistake`` teacher at 2,000 labels a run instead of 500 (200 queries a session instead of 50,
the same 10 sessions over the same 256k env steps). The 500-label arms stay, so the table holds
two points of preference feedback's effort against success, and the verdict sees both.

Every other arm and the experts are the base config's, so a work directory of the base config
reuses them and trains only the two new arms, as one program a task (run 12, H100: 131 s for
arm_push and 143 s for arm_button_press, from run 11's directory):

    bash benchmarks/gpu_all.sh OUT --full 8 --compare-config configs/rlif_vs_rlhf_gpu_labels.py \\
      --limit 280 --compare-from DIR

``benchmarks/results/gpu/run12_session40/rlif_vs_rlhf_work`` holds every arm of this spec, both
tasks: ``pbrl compare configs/rlif_vs_rlhf_gpu_labels.py --out`` a copy of it trains nothing.

Why: with 500 labels PEBBLE learned neither task in 256k steps (run 11), while with 2,000 labels
it learned arm_button_press to 1.00 in run 6 (``configs/arm_tasks_pebble_gpu.py``: also 1.02M
steps, 16 updates a step, 40 sessions of 50). This asks whether 4× the labels close the gap at the
comparison's budget, against its 500-label arms. What else differs from run 6 stays: 10 sessions,
not 40, segments of 25 steps, not 50, and 200 reward-model updates a session whatever the labels,
so each label is fitted on about a quarter as often as at 500.

Measured (run 12): PEBBLE oracle at 2,000 labels learns arm_button_press in two of four seeds
(0.62 ± 0.47 final success, against 0.05 at 500), but not arm_push (0.15)."""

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
