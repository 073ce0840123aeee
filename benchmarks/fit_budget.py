"""The largest label budget (≤ the config's, whole sessions) that a shortened run can ask.

    python benchmarks/fit_budget.py CONFIG.py key=value ...   # prints e.g. feedback.budget=700

A DMC config asks its paper's budget over its paper's length (e.g. 1,000 labels in 10 sessions
over 500k steps); a GPU call that runs it for fewer steps must ask fewer labels, or validation
refuses it. This tries the config's budget, then one session fewer at a time, under the same
overrides, and prints the first that validates (validation is the one place the schedule lives).
"""

from __future__ import annotations

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from pbrl_jax.cli import load_config  # noqa: E402
from pbrl_jax.config import ConfigError, apply_overrides, validate  # noqa: E402


def fit_budget(path: str, overrides: list[str]) -> int:
    c = apply_overrides(load_config(path), overrides)
    per = c.feedback.queries_per_session
    budget = c.feedback.budget
    while budget > 0:
        try:
            validate(apply_overrides(c, [f"feedback.budget={budget}"]))
            return budget
        except ConfigError:
            budget -= per if budget % per == 0 else budget % per
    raise SystemExit(f"{path}: no budget fits the run with {overrides}")


if __name__ == "__main__":
    print(f"feedback.budget={fit_budget(sys.argv[1], sys.argv[2:])}")
