"""What ``pbrl_jax.train`` returns, and where a run writes by default (shared by the scripted and
the human host loops)."""

from __future__ import annotations

import dataclasses
import os
import time
from typing import Any

import pandas as pd


@dataclasses.dataclass
class RunResult:
    out_dir: str
    summary: dict[str, Any]
    metrics: pd.DataFrame  # one row per evaluation per seed
    state: Any  # final TrainState, leading axis = seed


def default_out_dir(config) -> str:
    env_name = config.env if isinstance(config.env, str) else type(config.env).__name__
    return os.path.join("runs", f"{env_name}-{config.learner}-{time.strftime('%Y%m%d-%H%M%S')}")
