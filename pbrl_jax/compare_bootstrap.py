"""How sure ``pbrl compare``'s verdict is, given its few seeds: a bootstrap over each arm's seeds.

Every resample draws, for each arm on its own, as many of its runs as it has, with replacement
(runs that diverged take no part, as in ``mean_curves``), and answers the question again on those
runs: the arm's mean curve, the effort where it first reaches the target (``first_reach``), each
feedback type's cheapest arm in ``label_cost`` units and the verdict (``_verdict``'s rule). Over
the resamples that gives, per arm, the share in which it reaches the target and the 2.5–97.5
percentiles of its effort there; and the share of resamples behind each verdict. With 4 seeds a
verdict that holds in, say, 60 % of them is what a rerun could overturn (session 39 saw RLIF's
arms do so on another GPU). The resampling uses a fixed seed, so ``answer.json`` is reproducible.
Host code only (numpy)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from pbrl_jax import rows as prows

SEED = 0  # the resampling's; fixed, so the same results give the same answer.json


def run_arrays(metrics: pd.DataFrame, arm_rows: pd.Series, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """An arm's ``eval_<metric>`` and ``effort`` as ``[run, chunk]`` arrays in chunk order; NaN
    where a run has no finite row (it diverged, or ended earlier)."""
    df = metrics[arm_rows]
    if "diverged" in df:
        df = df[~df["diverged"].astype(bool)]
    value = df.pivot(index="run", columns="chunk", values=prows.EVAL_PREFIX + metric).sort_index(axis=1)
    effort = df.pivot(index="run", columns="chunk", values="effort").reindex_like(value)
    return value.to_numpy(float), effort.to_numpy(float)


def resampled_efforts(value: np.ndarray, effort: np.ndarray, target: float, resamples: int,
                      rng: np.random.Generator) -> np.ndarray:
    """Per resample of the runs (``[resamples]``): the mean effort at the first evaluation where
    the resampled runs' mean ``value`` is ≥ ``target``, NaN where it never is."""
    n = value.shape[0]
    if n == 0:
        return np.full(resamples, np.nan)
    idx = rng.integers(0, n, size=(resamples, n))
    v, e = value[idx], effort[idx]  # [resamples, n, chunk]
    finite = ~np.isnan(v)
    count = finite.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_v = np.where(finite, v, 0.0).sum(axis=1) / count  # NaN where no run has the chunk
        mean_e = np.where(finite, e, 0.0).sum(axis=1) / count
    hit = mean_v >= target
    first = hit.argmax(axis=1)
    return np.where(hit.any(axis=1), mean_e[np.arange(resamples), first], np.nan)


def bootstrap_entry(metrics: pd.DataFrame, arm_rows: dict[str, pd.Series], feedback: dict[str, str],
                    unit_cost: dict[str, float], metric: str, target: float, resamples: int) -> dict:
    """One task × metric × quality of the answer, resampled: ``{"resamples", "less_effort_share":
    {verdict: share}, "arms": {arm: {"reach_share", "effort_to_target_ci95"}}}``. ``arm_rows``
    selects each arm's metrics rows, ``feedback`` its type, ``unit_cost`` what one unit of its
    effort costs (``label_cost`` for labels)."""
    rng = np.random.default_rng(SEED)
    cost, arms = {}, {}
    for name, rows in arm_rows.items():
        eff = resampled_efforts(*run_arrays(metrics, rows, metric), target, resamples, rng)
        reached = eff[~np.isnan(eff)]
        ci = [float(np.percentile(reached, q)) for q in (2.5, 97.5)] if len(reached) else None
        arms[name] = {"reach_share": float(len(reached) / resamples), "effort_to_target_ci95": ci}
        cost[name] = eff * unit_cost[name]
    best = {}
    for ftype in ("intervention", "preference"):
        of_type = [cost[n] for n in arm_rows if feedback[n] == ftype]
        best[ftype] = np.fmin.reduce(np.stack(of_type), axis=0) if of_type else np.full(resamples, np.nan)
    i, p = best["intervention"], best["preference"]
    verdict = np.select([np.isnan(i) & np.isnan(p), np.isnan(p), np.isnan(i), i < p, p < i],
                        ["neither", "intervention", "preference", "intervention", "preference"], "tie")
    names, counts = np.unique(verdict, return_counts=True)
    share = {str(k): float(c / resamples) for k, c in zip(names, counts, strict=True)}
    return {"resamples": int(resamples), "less_effort_share": share, "arms": arms}
