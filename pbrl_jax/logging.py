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


def grid_label(key: tuple, columns: Sequence[str]) -> str:
    """Legend label of a grid point: the teacher's name, other fields as ``leaf=value``."""
    parts = [str(v) if c == "teacher" else f"{c.rsplit('.', 1)[-1]}={v:g}"
             for c, v in zip(columns, key, strict=True)]
    return ", ".join(parts) or "all runs"


def plot_grid_curves(df: pd.DataFrame, path: str, group_columns: Sequence[str],
                     random_return: float | None = None, title: str = "",
                     columns: Sequence[str] = ("eval_gt_return", "eval_success")) -> None:
    """One line per grid point (mean across seeds, ± std band) of each column against env steps;
    one panel per column."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    group_columns = list(group_columns)
    groups = df.groupby(group_columns, sort=False) if group_columns else [((), df)]
    fig, axes = plt.subplots(1, len(columns), figsize=(5.5 * len(columns), 3.8))
    axes = np.atleast_1d(axes)
    colors = plt.get_cmap("tab10" if len(groups) <= 10 else "tab20")
    for i, (key, g) in enumerate(groups):
        key = key if isinstance(key, tuple) else (key,)
        by_step = g.groupby("env_steps")
        for ax, col in zip(axes, columns, strict=True):
            mean, std = by_step[col].mean(), by_step[col].std().fillna(0.0)
            x = mean.index.to_numpy()
            ax.plot(x, mean.to_numpy(), color=colors(i % colors.N), label=grid_label(key, group_columns))
            ax.fill_between(x, (mean - std).to_numpy(), (mean + std).to_numpy(),
                            color=colors(i % colors.N), alpha=0.15)
    for ax, col in zip(axes, columns, strict=True):
        if col == "eval_gt_return" and random_return is not None:
            ax.axhline(random_return, color="gray", ls="--", label="random policy")
        ax.set_xlabel("env steps per run")
        ax.set_ylabel(col.removeprefix("eval_").replace("_", " ") + " (mean ± std over seeds)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def markdown_table(df: pd.DataFrame) -> str:
    """A DataFrame as a GitHub markdown table (cells as ``str``; no extra dependency)."""
    header = [str(c) for c in df.columns]
    cells = [[str(v) for v in row] for row in df.itertuples(index=False)]
    widths = [max([len(h)] + [len(r[i]) for r in cells]) for i, h in enumerate(header)]
    line = lambda vals: "| " + " | ".join(v.ljust(w) for v, w in zip(vals, widths, strict=True)) + " |"
    rule = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), rule] + [line(r) for r in cells])
