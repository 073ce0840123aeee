"""Host-side outputs of a run: resolved config, per-eval metrics CSV, summary JSON, learning-curve
PNG. Nothing here is traced."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Sequence

import numpy as np
import pandas as pd


def to_jsonable(obj):
    if isinstance(obj, dict):
        return {k: to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, (np.floating, np.integer)):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)  # "inf"/"nan": strict JSON has no infinities
    return obj


def write_json(path: str, obj) -> None:
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(to_jsonable(obj), f, indent=2)
    os.replace(tmp, path)


def chunk_rows(metrics: dict[str, np.ndarray], chunk: int, iteration: int, wall_s: float) -> list[dict]:
    """One row per seed from a chunk's metrics (each ``[num_seeds]``)."""
    num_seeds = len(next(iter(metrics.values())))
    rows = []
    for s in range(num_seeds):
        row = {"chunk": chunk, "iteration": iteration, "seed": s, "wall_s": round(wall_s, 3)}
        row.update({k: float(v[s]) for k, v in metrics.items()})
        rows.append(row)
    return rows


def plot_curves(df: pd.DataFrame, path: str, random_return: float | None = None,
                title: str = "", columns: Sequence[str] = ("eval_gt_return", "eval_success")) -> None:
    """Mean ± std across seeds of each column against env steps; one panel per column."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(columns), figsize=(5 * len(columns), 3.6))
    axes = np.atleast_1d(axes)
    g = df.groupby("env_steps")
    for ax, col in zip(axes, columns, strict=True):
        mean, std = g[col].mean(), g[col].std().fillna(0.0)
        x = mean.index.to_numpy()
        ax.plot(x, mean.to_numpy(), label=f"policy (mean of {df['seed'].nunique()} seeds)")
        ax.fill_between(x, (mean - std).to_numpy(), (mean + std).to_numpy(), alpha=0.25, label="± std")
        if col == "eval_gt_return" and random_return is not None:
            ax.axhline(random_return, color="gray", ls="--", label="random policy")
        ax.set_xlabel("env steps per run")
        ax.set_ylabel(col.removeprefix("eval_").replace("_", " "))
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
