"""RLIF vs RLHF side by side (``pbrl compare``): per task, experts of graded quality trained with
the tool itself, then intervention feedback (RLIF with a value-based and a random teacher,
HG-DAgger), preference feedback (PEBBLE with an oracle and a noisy teacher) and the GT-SAC
reference, all joined into one ``Results`` table, with the question the comparison asks answered
from the measured curves: *which feedback type reaches ``target_fraction`` × the expert's success
with less effort, per expert quality?*

    pbrl compare configs/rlif_vs_rlhf.py --out runs/rlif_vs_rlhf        # CPU-sized, arm_reach
    pbrl compare configs/rlif_vs_rlhf_gpu.py --out runs/cmp --tasks arm_push   # one task of the GPU form
    cmp = pbrl_jax.compare.compare(spec, out_dir="runs/cmp")             # Python: spec = get_config()

**Spec** (a config file's ``get_config()``, overridable with ``--set``; ``default_spec``):
``tasks``; ``seeds`` per arm; ``qualities`` — graded experts, each the earliest exported bundle
whose measured success is at least that fraction of the final expert's (``expert.select_expert``);
``experts.<task>`` — an expert run directory to reuse (its ``experts.json``), or ``""`` to train
one with ``expert.train_expert(expert, checkpoints=expert_checkpoints)`` into
``OUT/experts/<task>``; ``rlif`` / ``pebble`` — the base configs of the two program families (env
set per task, ``intervention.expert`` per quality); ``arms`` — what runs on them (``DEFAULT_ARMS``:
``base``, table labels ``learner`` / ``teacher``, ``feedback`` type, B-Pref ``preset`` for a
PEBBLE teacher, config ``overrides``); ``target_fraction`` (0.8); ``metrics`` the answer is
computed for (the first is the plot's); ``label_cost`` — how many intervention steps one label
counts as when the two feedback types' efforts are compared (1: the units as counted, issue 17's
"one effort unit").

**Output** (``OUT``): every arm's own sweep directory ``OUT/runs/<task>/<arm>[-q<quality>]``
(``Results.save`` + ``arm.json``; an arm whose directory already holds results of the same config
and seeds is loaded, not re-run — so a cut run continues where it stopped), the joined table
(``metrics.csv``, ``runs.csv``, ``summary.csv``/``.md`` — grid columns ``task``,
``expert_quality``, ``learner``, ``teacher`` — and ``curves.png``), ``comparison.csv`` and
``comparison.md`` (final numbers per arm; effort to the target per arm and quality),
``success_vs_effort.png`` and ``answer.json`` (per task and quality: the expert, the target, each
arm's effort to it, the best arm of each feedback type and which type needs less effort; device,
JAX version, command).

**Reaching the target.** An arm *reaches* ``target = target_fraction × expert success`` at the
first evaluation where its mean over seeds (runs that stayed finite) is ≥ ``target``; its effort
there is the mean effort over seeds at that evaluation (labels for preference feedback, env steps
under expert control for intervention feedback; ``seeds_reaching`` counts seeds whose own curve
gets there). Arms that do not use the expert (PEBBLE, GT-SAC) are measured against every
quality's target. The answer compares the feedback types' cheapest arms in ``label_cost`` units;
GT-SAC (no feedback) is reported as the reference and takes no part. Host code only.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import sys
import time
from typing import Any

import ml_collections
import pandas as pd

from pbrl_jax import logging as plog
from pbrl_jax import rows as prows
from pbrl_jax.config import ConfigError, apply_overrides, teacher_config
from pbrl_jax.results import Results

GRID = ("task", "expert_quality", "learner", "teacher")  # the joined table's grid columns
LABELS = (*GRID, "arm", "feedback", "effort_unit")  # columns every run of the joined table carries
NO_EXPERT = "-"  # expert_quality of arms that do not use an expert
FEEDBACK_TYPES = ("intervention", "preference")  # compared in the answer; "none" (GT-SAC) is reference
BASES = ("rlif", "pebble")
_FEEDBACK_ORDER = ("intervention", "preference", "none")  # the table's order of arms
EFFORT_UNITS = {"intervention": "intervention_steps", "preference": "labels", "none": "none"}
ARM_FILE = "arm.json"  # an arm directory's resolved config and seeds (reuse check)


def _arm(base: str, learner: str, teacher: str, feedback: str, preset: str = "",
         overrides: tuple[str, ...] = ()) -> ml_collections.ConfigDict:
    return ml_collections.ConfigDict({"base": base, "learner": learner, "teacher": teacher,
                                      "feedback": feedback, "preset": preset, "overrides": overrides})


def default_arms() -> ml_collections.ConfigDict:
    """The comparison's arms: RLIF with a value-based and a random teacher (``rlif``'s
    ``intervention.threshold`` / a random probability of 0.2, the value trigger off), HG-DAgger on
    the value-based teacher, PEBBLE with the oracle and the ``mistake`` (ε = 0.1 wrong labels)
    teacher, GT-SAC (PEBBLE's config on the true reward)."""
    arms = ml_collections.ConfigDict()
    arms.rlif_value = _arm("rlif", "rlif", "value", "intervention")
    arms.rlif_random = _arm("rlif", "rlif", "random", "intervention",
                            overrides=("intervention.threshold=1e9", "intervention.random_prob=0.2"))
    arms.hgdagger = _arm("rlif", "hgdagger", "value", "intervention", overrides=("learner=hgdagger",))
    arms.pebble_oracle = _arm("pebble", "pebble", "oracle", "preference", preset="oracle")
    arms.pebble_mistake = _arm("pebble", "pebble", "mistake", "preference", preset="mistake")
    arms.gt_sac = _arm("pebble", "sac", "ground_truth", "none", overrides=("reward_source=ground_truth",))
    return arms


def default_spec(tasks: tuple[str, ...] = ("arm_reach",)) -> ml_collections.ConfigDict:
    """The CPU defaults of a comparison (``configs/rlif_vs_rlhf.py`` sizes them)."""
    from pbrl_jax.config import default_config
    from pbrl_jax.expert import DEFAULT_EVAL_EPISODES, expert_config

    s = ml_collections.ConfigDict()
    s.tasks = tuple(tasks)
    s.seeds = 2
    s.qualities = (0.3, 1.0)
    s.target_fraction = 0.8
    s.metrics = ("success", "success_at_end")
    s.label_cost = 1.0
    s.experts = ml_collections.ConfigDict({t: "" for t in tasks})
    s.expert = expert_config()
    s.expert_checkpoints = 4
    s.expert_eval_episodes = DEFAULT_EVAL_EPISODES
    s.rlif = default_config("rlif")
    s.pebble = default_config("sac")
    s.arms = default_arms()
    return s


def check_spec(s: ml_collections.ConfigDict) -> None:
    """Every problem of a comparison spec at once (``ConfigError``), before anything trains."""
    p = []
    if not s.tasks:
        p.append("tasks is empty")
    for t in s.tasks:
        if t not in s.experts:
            p.append(f"experts.{t} is missing (an expert run directory to reuse, or '' to train one)")
        elif s.experts[t] and not os.path.isfile(os.path.join(s.experts[t], "experts.json")):
            p.append(f"experts.{t} = {s.experts[t]!r} holds no experts.json (pbrl expert --checkpoints N "
                     "writes one; '' trains an expert)")
    if not (isinstance(s.seeds, int) and s.seeds >= 1):
        p.append(f"seeds must be an integer ≥ 1, got {s.seeds!r}")
    qs = tuple(s.qualities)
    if not qs or any(not (0 < q <= 1) for q in qs) or len(set(qs)) != len(qs):
        p.append(f"qualities must be distinct fractions in (0, 1], got {s.qualities!r}")
    if not 0 < s.target_fraction <= 1:
        p.append(f"target_fraction must be in (0, 1], got {s.target_fraction!r}")
    if not s.label_cost > 0:
        p.append(f"label_cost must be > 0, got {s.label_cost!r}")
    if not s.metrics or any(m not in ("success", "success_at_end") for m in s.metrics):
        p.append("metrics are success metrics the experts are measured on ('success', 'success_at_end'), "
                 f"got {s.metrics!r}")
    seen = {}
    for name, a in s.arms.items():
        if a.base not in BASES:
            p.append(f"arms.{name}.base must be one of {BASES}, got {a.base!r}")
        if a.feedback not in EFFORT_UNITS:
            p.append(f"arms.{name}.feedback must be one of {tuple(EFFORT_UNITS)}, got {a.feedback!r}")
        if (a.learner, a.teacher) in seen:
            p.append(f"arms.{name} and arms.{seen[a.learner, a.teacher]} share learner/teacher labels "
                     f"{(a.learner, a.teacher)} (the table's rows would merge)")
        seen[a.learner, a.teacher] = name
    if p:
        raise ConfigError("invalid comparison spec:\n  - " + "\n  - ".join(p))


def quality_label(q: float) -> str:
    return f"{q:g}"


def arm_config(spec: ml_collections.ConfigDict, arm: ml_collections.ConfigDict, task: str,
               expert_path: str | None) -> ml_collections.ConfigDict:
    """The run config of one arm on ``task`` (with the graded expert at ``expert_path``)."""
    c = ml_collections.ConfigDict(spec[arm.base].to_dict())
    c.env = task
    if arm.preset:
        c.teacher = teacher_config(arm.preset)
    c = apply_overrides(c, list(arm.overrides))
    if arm.base == "rlif":
        c.intervention.expert = expert_path
    c.out = ""
    return c


# --- experts -----------------------------------------------------------------------------------
def graded_experts(run_dir: str, qualities) -> list[dict]:
    """The bundle of ``run_dir`` for each quality (``expert.select_expert``'s rule), with what
    ``experts.json`` measured for it: ``quality``, ``label``, ``path`` (absolute), ``chunk``,
    ``env_steps``, ``success``, ``success_at_end``, ``gt_return``, ``fraction_of_final``."""
    from pbrl_jax.expert import FINAL_DIR, INDEX, INTERMEDIATE_DIR

    with open(os.path.join(run_dir, INDEX)) as f:
        entries = json.load(f)
    top = entries[-1]["success"]
    out = []
    for q in qualities:
        e = next((e for e in entries if e["success"] >= q * top), None)
        if e is None:
            raise ConfigError(f"no expert in {run_dir!r} reaches {q} × the final success ({top})")
        # where the bundle lies follows from its entry (experts.json's paths may be relative)
        path = (os.path.join(run_dir, FINAL_DIR) if e["final"]
                else os.path.join(run_dir, INTERMEDIATE_DIR, f"chunk_{e['chunk']:04d}"))
        out.append({"quality": float(q), "label": quality_label(q), "path": os.path.abspath(path),
                    **{k: e[k] for k in ("chunk", "env_steps", "success", "success_at_end", "gt_return")},
                    "fraction_of_final": e["success"] / top if top > 0 else math.nan})
    return out


def task_experts(spec, task: str, out_dir: str, progress: bool, compile_cache: bool) -> str:
    """The expert run directory of ``task``: ``experts.<task>`` if given, else ``OUT/experts/<task>``
    (trained there with ``expert.train_expert`` unless it already holds ``experts.json``)."""
    from pbrl_jax import expert

    if spec.experts[task]:
        return spec.experts[task]
    run_dir = os.path.join(out_dir, "experts", task)
    if not os.path.isfile(os.path.join(run_dir, expert.INDEX)):
        c = ml_collections.ConfigDict(spec.expert.to_dict())
        c.env = task
        expert.train_expert(c, out_dir=run_dir, checkpoints=spec.expert_checkpoints,
                            eval_episodes=spec.expert_eval_episodes, progress=progress,
                            compile_cache=compile_cache)
    return run_dir


# --- running the arms --------------------------------------------------------------------------
def load_arm(config: ml_collections.ConfigDict, seeds: int, out_dir: str) -> Results | None:
    """The results in ``out_dir`` if its ``arm.json`` records this config and these seeds, else None."""
    path = os.path.join(out_dir, ARM_FILE)
    if not (os.path.isfile(path) and os.path.isfile(os.path.join(out_dir, "info.json"))):
        return None
    with open(path) as f:
        same = json.load(f) == _arm_record(config, seeds)
    return Results.load(out_dir) if same else None


def run_arm(config: ml_collections.ConfigDict, seeds: int, out_dir: str, progress: bool,
            compile_cache: bool) -> Results:
    """One arm: ``seeds`` runs of ``config`` as a sweep into ``out_dir``, or the results already
    there (``load_arm``). Otherwise the arm trains from scratch: what a cut or differently
    configured run left in ``out_dir/checkpoints`` is removed first."""
    import shutil

    from pbrl_jax.sweep import sweep

    done = load_arm(config, seeds, out_dir)
    if done is not None:
        return done
    shutil.rmtree(os.path.join(out_dir, "checkpoints"), ignore_errors=True)
    results = sweep(config, seeds=seeds, grid={}, out_dir=out_dir, progress=progress,
                    compile_cache=compile_cache)
    plog.write_json(os.path.join(out_dir, ARM_FILE), _arm_record(config, seeds))
    return results


def _arm_record(config: ml_collections.ConfigDict, seeds: int) -> dict:
    return plog.to_jsonable({"config": config.to_dict(), "seeds": seeds})


@dataclasses.dataclass
class Comparison:
    """What ``compare`` returns: the joined table, the graded experts per task, the answer."""

    results: Results
    experts: dict[str, list[dict]]
    answer: dict[str, Any]
    out_dir: str


def compare(spec: ml_collections.ConfigDict, out_dir: str, tasks: list[str] | None = None,
            progress: bool = True, compile_cache: bool = True, command: str | None = None) -> Comparison:
    """Run (or reuse) every arm of ``spec`` on ``tasks`` (default ``spec.tasks``), join them and
    write the comparison (see the module docstring). The joined table covers every task of
    ``spec.tasks`` whose arms all have results in ``out_dir`` (so runs of one task at a time
    join into the whole table at the last)."""
    import jax

    from pbrl_jax import compile_cache as _compile_cache
    from pbrl_jax.sweep import _joined_info

    check_spec(spec)
    tasks = list(tasks or spec.tasks)
    unknown = [t for t in tasks if t not in spec.tasks]
    if unknown:
        raise ConfigError(f"tasks {unknown} are not in the spec's tasks {list(spec.tasks)}")
    _compile_cache.enable(compile_cache)
    t_start = time.time()
    experts, parts = {}, []
    for task in spec.tasks:  # the requested tasks run; the others join if their results exist
        run = task in tasks
        try:
            expert_dir = task_experts(spec, task, out_dir, progress, compile_cache) if run else (
                spec.experts[task] or os.path.join(out_dir, "experts", task))
            graded = graded_experts(expert_dir, spec.qualities)
        except (FileNotFoundError, ConfigError):
            if run:
                raise
            continue
        task_parts = _task_parts(spec, task, graded, out_dir, run, progress, compile_cache)
        if task_parts is not None:
            experts[task] = graded
            parts.extend(task_parts)
    infos, seen = {}, set()
    for labels, sub in parts:  # each run once (qualities that select one bundle share its runs)
        if id(sub) not in seen:
            seen.add(id(sub))
            infos[f"{labels['task']}/{labels['arm']}/q{labels['expert_quality']}"] = sub.info
    info = {**_joined_info(infos, key="arms"), "jax_version": jax.__version__,
            "compare_wall_s": round(time.time() - t_start, 2), "command": command}
    grid = {c: list(dict.fromkeys(labels[c] for labels, _ in parts)) for c in GRID}
    results = _with_units(_join(parts, grid, spec, info))
    answer = answer_question(results, experts, spec)
    answer.update(device=info["device"], num_devices=info["num_devices"], jax_version=jax.__version__,
                  command=command, wall_s=info["compare_wall_s"], train_wall_s=info["wall_s"])
    if jax.process_index() == 0:
        write_outputs(results, experts, answer, spec, out_dir)
    return Comparison(results=results, experts=experts, answer=answer, out_dir=out_dir)


def _task_parts(spec, task, graded, out_dir, run, progress, compile_cache):
    """The labelled ``Results`` of every arm of ``task`` (run, or loaded when ``run`` is False:
    None if some arm has no results yet). Qualities outer, arms inner: arms of one program
    family and one expert share its compiled programs; qualities that select the same bundle
    share its runs."""
    parts, done = [], {}
    order = sorted(spec.arms, key=lambda n: (_FEEDBACK_ORDER.index(spec.arms[n].feedback), n))
    uses_expert = [n for n in order if spec.arms[n].base == "rlif"]
    plain = [n for n in order if spec.arms[n].base != "rlif"]
    jobs = [(n, g) for g in graded for n in uses_expert] + [(n, None) for n in plain]
    for name, g in jobs:
        arm = spec.arms[name]
        config = arm_config(spec, arm, task, g["path"] if g else None)
        sub_dir = os.path.join(out_dir, "runs", task, name + (f"-q{g['label']}" if g else ""))
        key = (name, g["path"] if g else None)
        if key not in done:
            if run:
                done[key] = run_arm(config, spec.seeds, sub_dir, progress, compile_cache)
            else:
                done[key] = load_arm(config, spec.seeds, sub_dir)
                if done[key] is None:
                    return None
        labels = {"task": task, "expert_quality": g["label"] if g else NO_EXPERT, "learner": arm.learner,
                  "teacher": arm.teacher, "arm": name, "feedback": arm.feedback,
                  "effort_unit": EFFORT_UNITS[arm.feedback]}
        parts.append((labels, done[key]))
    return parts


def _join(parts, grid, spec, info) -> Results:
    from pbrl_jax.sweep import join_results

    return join_results(parts, grid, plog.to_jsonable(spec.to_dict()), info)


def _with_units(results: Results) -> Results:
    results.info["effort_unit"] = "per run: labels (preference) / intervention_steps (intervention)"
    return results


# --- the analysis (pure pandas; tested on constructed tables) ---------------------------------
def mean_curves(metrics: pd.DataFrame, metric: str) -> pd.DataFrame:
    """Per arm and evaluation (``task``, ``expert_quality``, ``arm``, ``chunk``): the mean over
    seeds (runs that stayed finite) of ``env_steps``, ``effort`` and ``eval_<metric>`` (as
    ``value``), in chunk order."""
    df = metrics
    if "diverged" in df:
        df = df[~df["diverged"].astype(bool)]
    keys = ["task", "expert_quality", "arm", "chunk"]
    g = df.groupby(keys, sort=False)
    out = g.agg(env_steps=("env_steps", "mean"), effort=("effort", "mean"),
                value=(prows.EVAL_PREFIX + metric, "mean")).reset_index()
    return out.sort_values(keys[:-1] + ["chunk"], kind="stable").reset_index(drop=True)


def first_reach(curve: pd.DataFrame, target: float) -> dict | None:
    """The first evaluation (in chunk order) of one curve whose ``value`` is ≥ ``target``:
    ``{"chunk", "env_steps", "effort", "value"}``, or None if none is."""
    hit = curve[curve["value"] >= target].sort_values("chunk")
    if hit.empty:
        return None
    r = hit.iloc[0]
    return {"chunk": int(r["chunk"]), "env_steps": float(r["env_steps"]), "effort": float(r["effort"]),
            "value": float(r["value"])}


def seeds_reaching(metrics: pd.DataFrame, arm_rows: pd.Series, metric: str, target: float) -> int:
    """How many of an arm's runs (``arm_rows`` selects its metrics rows) reach ``target`` at some
    evaluation of their own."""
    df = metrics[arm_rows]
    if "diverged" in df:
        df = df[~df["diverged"].astype(bool)]
    best = df.groupby("run")[prows.EVAL_PREFIX + metric].max()
    return int((best >= target).sum())


def finite_runs(metrics: pd.DataFrame, arm_rows: pd.Series) -> int:
    """How many of an arm's runs have some finite evaluation (``seeds_reaching``'s denominator;
    a run's rows from the chunk it turned non-finite on are flagged ``diverged``)."""
    df = metrics[arm_rows]
    if "diverged" in df:
        df = df[~df["diverged"].astype(bool)]
    return int(df["run"].nunique())


def answer_question(results: Results, experts: dict[str, list[dict]], spec) -> dict:
    """``answer.json``: for every task, metric and expert quality, the target
    (``target_fraction`` × the expert's measured ``metric``), each arm's effort to it
    (``first_reach`` of its mean curve; arms without an expert are measured against every
    quality's target), its final mean, the cheapest arm of each feedback type in ``label_cost``
    units and the type that needs less effort: ``"intervention"``, ``"preference"``, ``"tie"``,
    ``"neither"`` (no arm of either type reached the target), or ``"undefined"`` (the expert's
    ``metric`` is 0, so is the target)."""
    m = results.metrics
    arms = _arm_table(m)
    costs = {"labels": float(spec.label_cost), "intervention_steps": 1.0, "none": 0.0}
    out = {"question": f"which feedback type reaches {spec.target_fraction:g} × the expert's success with "
                       "less effort, per expert quality",
           "target_fraction": float(spec.target_fraction), "label_cost": float(spec.label_cost),
           "effort_units": {"preference": "labels", "intervention": "intervention_steps (env steps under "
                            "expert control)"}, "seeds": int(spec.seeds), "tasks": {}}
    for metric in spec.metrics:
        curves = mean_curves(m, metric)
        for task, graded in experts.items():
            t = out["tasks"].setdefault(task, {})
            for g in graded:
                target = float(spec.target_fraction) * g[metric]
                entry = {"expert": {k: g[k] for k in ("path", "env_steps", "success", "success_at_end",
                                                      "gt_return", "fraction_of_final")},
                         "target": target, "arms": {}}
                for _, a in arms[(arms["task"] == task)
                                 & arms["expert_quality"].isin([g["label"], NO_EXPERT])].iterrows():
                    sel = (curves["task"] == task) & (curves["expert_quality"] == a["expert_quality"]) & (
                        curves["arm"] == a["arm"])
                    curve = curves[sel]
                    hit = first_reach(curve, target)
                    rows = (m["task"] == task) & (m["expert_quality"] == a["expert_quality"]) & (
                        m["arm"] == a["arm"])
                    last = curve.iloc[-1]
                    entry["arms"][a["arm"]] = {
                        "learner": a["learner"], "teacher": a["teacher"], "feedback": a["feedback"],
                        "effort_unit": a["effort_unit"], "reached": hit is not None,
                        "effort_to_target": hit["effort"] if hit else None,
                        "env_steps_to_target": hit["env_steps"] if hit else None,
                        "cost_to_target": hit["effort"] * costs[a["effort_unit"]] if hit else None,
                        "seeds_reaching": seeds_reaching(m, rows, metric, target),
                        "seeds": finite_runs(m, rows),
                        "final_value": float(last["value"]), "final_effort": float(last["effort"]),
                        "final_env_steps": float(last["env_steps"]),
                        "best_value": float(curve["value"].max())}
                entry.update(_verdict(entry["arms"]))
                if g[metric] <= 0:  # every curve "reaches" a target of 0: there is no question to answer
                    entry.update(less_effort="undefined", note=f"the expert's {metric} is 0: no target")
                t.setdefault(metric, {})[g["label"]] = entry
    return out


def _arm_table(metrics: pd.DataFrame) -> pd.DataFrame:
    """One row per (task, expert_quality, arm) with its labels, in table order."""
    return metrics[list(LABELS)].drop_duplicates().reset_index(drop=True)


def _verdict(arms: dict[str, dict]) -> dict:
    """The cheapest reaching arm of each feedback type and which type needs less effort."""
    best = {}
    for ftype in FEEDBACK_TYPES:
        reach = {n: a for n, a in arms.items() if a["feedback"] == ftype and a["reached"]}
        best[ftype] = min(reach, key=lambda n: (reach[n]["cost_to_target"], n)) if reach else None
    b_i, b_p = best["intervention"], best["preference"]
    if b_i is None and b_p is None:
        winner = "neither"
    elif b_p is None:
        winner = "intervention"
    elif b_i is None:
        winner = "preference"
    else:
        ci, cp = arms[b_i]["cost_to_target"], arms[b_p]["cost_to_target"]
        winner = "tie" if ci == cp else ("intervention" if ci < cp else "preference")
    return {"best": best, "less_effort": winner}


# --- tables and the plot -----------------------------------------------------------------------
def comparison_frame(results: Results) -> pd.DataFrame:
    """The joined summary with each arm's labels: one row per task × expert quality × arm."""
    s = results.summary()
    labels = _arm_table(results.metrics)
    return labels.merge(s, on=list(GRID), how="right")


def comparison_markdown(results: Results, experts: dict[str, list[dict]], answer: dict, spec) -> str:
    """``comparison.md``: the experts, the final numbers per arm, and per metric the effort each
    arm needs to reach the target (or its best mean), with the answer per quality."""
    lines = [f"# RLIF vs RLHF: {', '.join(experts)} ({spec.seeds} seeds per arm)", "",
             f"Device: {answer.get('device')} (jax {answer.get('jax_version')}); command: "
             f"`{answer.get('command')}`; {answer.get('wall_s', 0):.0f} s in all.", "", "## Experts", ""]
    ex = pd.DataFrame([{"task": t, "quality": g["label"], "env steps": g["env_steps"],
                        "success": f"{g['success']:.2f}", "success at end": f"{g['success_at_end']:.2f}",
                        "return": f"{g['gt_return']:.1f}", "bundle": os.path.basename(g["path"])}
                       for t, gs in experts.items() for g in gs])
    lines += [plog.markdown_table(ex), "", "## Final evaluation (mean ± sample std over seeds)", ""]
    f = comparison_frame(results)
    table = f[["task", "expert_quality", "arm", "feedback"]].astype(str)
    for name in ("success", "success_at_end", "gt_return"):
        pairs = zip(f[f"{name}_mean"], f[f"{name}_std"], strict=True)
        table[name.replace("_", " ")] = [f"{a:.2f} ± {b:.2f}" for a, b in pairs]
    table["effort"] = [f"{e:.0f} {u}" for e, u in zip(f["effort"], f["effort_unit"], strict=True)]
    table["env steps"] = f["env_steps"].astype(str)
    lines += [plog.markdown_table(table), ""]
    for metric in spec.metrics:
        name = metric.replace("_", " ")
        lines += [f"## Effort to reach {spec.target_fraction:g} × the expert's {name}", "",
                  "Effort at the first evaluation where the mean over seeds reaches the target (seeds "
                  "reaching it on their own curve); `–`: not reached (best mean in brackets). "
                  f"Labels count as {spec.label_cost:g} intervention step(s) in the verdict.", ""]
        rows = []
        for task, per_q in answer["tasks"].items():
            for q, e in per_q[metric].items():
                row = {"task": task, "quality": q, "expert": f"{e['expert'][metric]:.2f}",
                       "target": f"{e['target']:.2f}"}
                for name, a in e["arms"].items():
                    n = f"{a['seeds_reaching']}/{a['seeds']}"
                    row[name] = (f"{a['effort_to_target']:.0f} ({n})" if a["reached"]
                                 else f"– ({a['best_value']:.2f}; {n})")
                row["less effort"] = e["less_effort"]
                rows.append(row)
        lines += [plog.markdown_table(pd.DataFrame(rows).fillna("")), ""]
    return "\n".join(lines)


def plot_success_vs_effort(results: Results, experts: dict[str, list[dict]], spec, path: str) -> None:
    """Mean success (``spec.metrics[0]``) against mean effort, one panel per task × expert
    quality, one line per arm; the target dashed, GT-SAC's final value dotted (it spends no
    effort). Effort on a symlog axis: labels and intervention steps differ by orders of magnitude."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    metric = spec.metrics[0]
    curves = mean_curves(results.metrics, metric)
    arms = _arm_table(results.metrics)
    names = list(dict.fromkeys(arms["arm"]))
    colors = {n: plt.get_cmap("tab10")(i % 10) for i, n in enumerate(names)}
    tasks = list(experts)
    ncol = max(len(g) for g in experts.values())
    fig, axes = plt.subplots(len(tasks), ncol, figsize=(5.2 * ncol, 3.9 * len(tasks)), squeeze=False)
    for i, task in enumerate(tasks):
        for j, g in enumerate(experts[task]):
            ax = axes[i, j]
            target = float(spec.target_fraction) * g[metric]
            shown = arms[(arms["task"] == task) & arms["expert_quality"].isin([g["label"], NO_EXPERT])]
            for _, a in shown.iterrows():
                c = curves[(curves["task"] == task) & (curves["expert_quality"] == a["expert_quality"])
                           & (curves["arm"] == a["arm"])]
                label = f"{a['arm']} ({a['effort_unit'].replace('intervention_steps', 'expert steps')})"
                if a["feedback"] == "none":
                    ax.axhline(c["value"].iloc[-1], color=colors[a["arm"]], ls=":",
                               label=f"{a['arm']} (final)")
                else:
                    ax.plot(c["effort"], c["value"], marker=".", color=colors[a["arm"]], label=label)
            ax.axhline(target, color="gray", ls="--",
                       label=f"{spec.target_fraction:g} × expert ({g[metric]:.2f})")
            ax.set_xscale("symlog", linthresh=10)
            ax.set_xlim(left=0)  # efforts are counts
            ax.set_xlabel("effort (labels / expert steps), mean over seeds")
            ax.set_ylabel(metric.replace("_", " "))
            ax.set_title(f"{task}, expert quality {g['label']} (env steps {g['env_steps']})", fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=6)
        for j in range(len(experts[task]), ncol):
            axes[i, j].axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_outputs(results: Results, experts, answer: dict, spec, out_dir: str) -> None:
    """The joined table and the comparison files (see the module docstring)."""
    os.makedirs(out_dir, exist_ok=True)
    results.save(out_dir)
    results.plot(os.path.join(out_dir, "curves.png"), title=f"RLIF vs RLHF: {', '.join(experts)}")
    comparison_frame(results).to_csv(os.path.join(out_dir, "comparison.csv"), index=False)
    with open(os.path.join(out_dir, "comparison.md"), "w") as f:
        f.write(comparison_markdown(results, experts, answer, spec) + "\n")
    plot_success_vs_effort(results, experts, spec, os.path.join(out_dir, "success_vs_effort.png"))
    plog.write_json(os.path.join(out_dir, "experts_used.json"), experts)
    plog.write_json(os.path.join(out_dir, "answer.json"), answer)


def load_spec(path: str | None, overrides: list[str] | None = None) -> ml_collections.ConfigDict:
    """A comparison spec from a config file's ``get_config()`` (default ``default_spec()``), with
    ``key=value`` overrides."""
    from pbrl_jax.cli import load_module

    spec = load_module(path).get_config() if path else default_spec()
    return apply_overrides(spec, overrides or [])


def command_line() -> str:
    return " ".join(["pbrl", *sys.argv[1:]]) if sys.argv and sys.argv[0].endswith(("pbrl", "cli.py")) \
        else " ".join(sys.argv)


def summary_line(cmp: Comparison) -> str:
    """One line per task, metric and quality: the verdict with each type's cheapest arm."""
    out = []
    for task, per_metric in cmp.answer["tasks"].items():
        for metric, per_q in per_metric.items():
            for q, e in per_q.items():
                parts = []
                for ftype in FEEDBACK_TYPES:
                    b = e["best"][ftype]
                    parts.append(f"{ftype}: " + (f"{b} at {e['arms'][b]['effort_to_target']:.0f} "
                                                 f"{e['arms'][b]['effort_unit']}" if b else "not reached"))
                out.append(f"{task} {metric} q={q} (target {e['target']:.2f}): less effort → "
                           f"{e['less_effort']} ({'; '.join(parts)})")
    return "\n".join(out)

