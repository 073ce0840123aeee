"""Training offline learners on a dataset and exporting the result as an expert bundle (host code).

    config = offline_config("arm_push", "iql", ["num_updates=20000", "beta=3.0"])
    result = train_offline(config, "data/push-medium-replay")        # num_seeds runs, one program
    result.table()                                                   # final eval per run
    pbrl expert --offline data/push-expert --out runs/push-iql       # the command line
    run = make_offline_expert(config, DATASET, out_dir=DIR)          # DIR/expert, DIR/experts.json

``train_offline`` runs ``num_seeds`` seeds, times a grid of traced fields if given (``grid`` =
``{"beta": [0.0, 3.0]}``: BC and IQL in one compile), as ``jax.vmap`` over (key, hp) with the
dataset broadcast. ``make_offline_expert`` trains, picks the seed with the highest final success
(ties by return), measures it over ``eval_episodes`` fresh episodes and writes the same bundle
``pbrl expert`` writes (``intervention/bundle.py``), with ``experts.json`` beside it, so RLIF and
HG-DAgger load an expert made from data as they load an online one.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import os
import time

import jax
import jax.numpy as jnp
import ml_collections
import numpy as np

from pbrl_jax.offline import cpl, ipl, iql, pt, ptx  # noqa: F401  (register iql, bc, pt, ptx, ipl, cpl)
from pbrl_jax.offline import dataset as ds
from pbrl_jax.offline import prefs as offline_prefs
from pbrl_jax.offline.base import OfflineProgram, device_data, learner_class


def offline_config(env_name: str, learner: str = "iql",
                   overrides: list[str] | None = None) -> ml_collections.ConfigDict:
    """The offline learner's defaults on ``env_name`` with ``key=value`` overrides (unknown keys
    and wrong types refused, as ``pbrl train --set``)."""
    from pbrl_jax.config import ConfigError, apply_overrides

    try:
        cls = learner_class(learner)
    except KeyError as e:
        raise ConfigError(str(e.args[0])) from None
    c = cls.defaults(env_name)
    c = apply_overrides(c, overrides or [])
    if c.env != env_name or c.learner != learner:
        raise ConfigError("env and learner are chosen by --env / --learner, not --set")
    for name in ("batch_size", "num_updates", "eval_every", "num_seeds", "num_eval_envs", "episode_length",
                 "pair_batch", "reward_batch", "reward_updates", "reward_ensemble", "reward_embed",
                 "reward_layers", "reward_heads", "reward_pref_dim", "eval_batch"):
        if name not in c:
            continue
        if not (isinstance(c[name], int) and c[name] > 0):
            raise ConfigError(f"{name} must be a positive integer, got {c[name]!r}")
    if c.num_updates % c.eval_every:
        raise ConfigError(f"num_updates ({c.num_updates}) must be a multiple of eval_every ({c.eval_every})")
    if "reward_heads" in c and c.reward_embed % c.reward_heads:
        raise ConfigError(f"reward_embed ({c.reward_embed}) must be a multiple of reward_heads "
                          f"({c.reward_heads})")
    if "relabel_len" in c and not (isinstance(c.relabel_len, int) and c.relabel_len >= 0):
        raise ConfigError(f"relabel_len must be an integer ≥ 0 (0: the label horizon), got {c.relabel_len!r}")
    if "expectile" in c and not 0.0 < c.expectile < 1.0:
        raise ConfigError(f"expectile must be in (0, 1), got {c.expectile!r}")
    return c


@dataclasses.dataclass
class OfflineResult:
    config: ml_collections.ConfigDict
    program: OfflineProgram
    runs: list[dict]  # per run: seed and the grid point's values
    state: object  # final states, every leaf [R, ...]
    metrics: dict  # per-chunk metrics, NumPy [R, num_chunks]
    wall_s: float

    def table(self):
        """One row per run: its grid values, seed and final ``eval_*`` metrics (pandas)."""
        import pandas as pd

        rows = [{**r, **{k: float(v[i, -1]) for k, v in self.metrics.items() if k.startswith("eval_")}}
                for i, r in enumerate(self.runs)]
        return pd.DataFrame(rows)

    def curves(self):
        """Every run's per-chunk metrics, long format (run, chunk, updates, metric columns)."""
        import pandas as pd

        rows = []
        for i, r in enumerate(self.runs):
            for j in range(next(iter(self.metrics.values())).shape[1]):
                rows.append({"run": i, **r, "chunk": j, "updates": (j + 1) * self.config.eval_every,
                             **{k: float(v[i, j]) for k, v in self.metrics.items()}})
        return pd.DataFrame(rows)


def load_for(config: ml_collections.ConfigDict, dataset) -> tuple[ds.Dataset, object]:
    """(the dataset at ``dataset`` or the ``Dataset`` itself, checked against config.env, the env)."""
    import envs

    env = envs.make(config.env)
    if not isinstance(dataset, ds.Dataset):
        return ds.load(dataset, env=env, env_name=config.env), env
    if dataset.metadata.get("pbrl_env") not in (None, config.env):
        raise ds.DatasetError(f"the dataset was collected on {dataset.metadata['pbrl_env']!r}, "
                              f"not {config.env!r}")
    for i, e in enumerate(dataset.episodes):
        ds.check_episode(e, f"episode {i}", env.observation_size, env.action_size)
    return dataset, env


def train_offline(config: ml_collections.ConfigDict, dataset,
                  grid: dict[str, list] | None = None, labels: offline_prefs.Labels | None = None,
                  train_fn=None) -> OfflineResult:
    """``config.num_seeds`` seeds × ``product(grid)`` runs of the offline learner on ``dataset``
    (a path or a ``dataset.Dataset``), one compiled program; grid keys are traced fields. A
    preference learner (pt, ipl, cpl) needs ``labels`` (``prefs.labels_for`` / ``load_labels``
    of the same dataset), shared by every run. ``train_fn``: a ``compiled(program)`` to reuse."""
    from pbrl_jax.config import ConfigError

    data, env = load_for(config, dataset)
    program = learner_class(config.learner)(config, env)
    if program.needs_labels and labels is None:
        raise ConfigError(f"{config.learner} learns from preference labels: give labels (--labels N "
                          "--teacher T)")
    pairs = None
    if program.needs_labels:
        if labels.fingerprint != offline_prefs.fingerprint(data):
            raise offline_prefs.LabelsError("the labels were made on another dataset")
        pairs = offline_prefs.pairs_of(data, labels)
    base = program.hparams(config)
    grid = grid or {}
    traced = {f.name for f in dataclasses.fields(program.hparams_type)}
    unknown = sorted(set(grid) - traced)
    if unknown:
        raise ConfigError(f"grid keys {unknown} are not traced fields of {config.learner}: {sorted(traced)}")
    runs, hps = [], []
    for point in itertools.product(*grid.values()):
        values = dict(zip(grid, point, strict=True))
        for s in range(config.num_seeds):
            runs.append({**values, "seed": config.seed + s})
            hps.append(base.replace(**{k: jnp.float32(v) for k, v in values.items()}))
    hp = jax.tree.map(lambda *x: jnp.stack(x), *hps)
    keys = jnp.stack([jax.random.PRNGKey(r["seed"]) for r in runs])
    device = device_data(ds.transitions(data), pairs)
    t0 = time.perf_counter()
    state, metrics = (train_fn or compiled(program))(keys, hp, device)
    metrics = jax.tree.map(np.asarray, jax.device_get(metrics))
    return OfflineResult(config=config, program=program, runs=runs, state=state, metrics=metrics,
                         wall_s=time.perf_counter() - t0)


def compiled(program: OfflineProgram):
    """``jit(vmap(program.train))`` over (key, hp), the dataset broadcast."""
    return jax.jit(jax.vmap(program.train, in_axes=(0, 0, None)))


def make_offline_expert(config: ml_collections.ConfigDict, dataset: str, out_dir: str | None = None,
                        eval_episodes: int = 128) -> tuple[str, dict, OfflineResult]:
    """Train ``config`` on ``dataset``, export the best seed's policy and critics as the expert
    bundle ``out_dir/expert`` and write ``out_dir/experts.json`` (one entry, as ``pbrl expert``
    without checkpoints), ``out_dir/offline_metrics.csv`` and ``out_dir/summary.json``.
    Returns (bundle path, its experts.json entry, the training result)."""
    from pbrl_jax.engine import run_lock
    from pbrl_jax.intervention.bundle import NETWORK_META, Expert, ExpertParams, save_expert
    from pbrl_jax.intervention.expert import FINAL_DIR, INDEX, evaluate_expert
    from pbrl_jax.report.outputs import to_jsonable, write_json

    out_dir = os.path.abspath(out_dir or os.path.join(
        "runs", f"{config.env}-offline-{config.learner}-{time.strftime('%Y%m%d-%H%M%S')}"))
    os.makedirs(out_dir, exist_ok=True)
    if not learner_class(config.learner).has_critic or learner_class(config.learner).needs_labels:
        from pbrl_jax.config import ConfigError

        raise ConfigError(f"an expert bundle is made by iql or bc (a policy and its critics), not "
                          f"{config.learner!r}")
    with run_lock.hold(out_dir):
        result = train_offline(config, dataset)
        table = result.table()
        order = table.sort_values(["eval_success", "eval_gt_return"] if "eval_success" in table else
                                  ["eval_gt_return"], ascending=False)
        best = int(order.index[0])
        program = result.program
        agent = jax.tree.map(lambda x: x[best], result.state)
        params = ExpertParams(actor=agent.actor, critic=agent.critic)
        key = jax.random.PRNGKey(config.seed + 1)
        measured = evaluate_expert(Expert(sac=program.sac, params=params, meta={}), program.env, key,
                                   eval_episodes, config.episode_length)
        sizes = {"obs_dim": program.obs_dim, "act_dim": program.act_dim, "hidden": list(config.hidden),
                 "activation": config.activation, "log_std_min": config.log_std_min,
                 "log_std_max": config.log_std_max}
        assert set(sizes) == set(NETWORK_META)
        data_path = os.path.abspath(dataset) if isinstance(dataset, str) else None
        meta = {**sizes, "env": config.env, "seed": result.runs[best]["seed"], "chunk": program.num_chunks,
                "env_steps": 0, "final": True, "success": measured.get("success", float("nan")),
                "success_at_end": measured.get("success_at_end", float("nan")),
                "gt_return": measured["gt_return"], "eval_episodes": eval_episodes,
                "train_eval_success": float(table.loc[best].get("eval_success", float("nan"))),
                "run_dir": out_dir, "offline": {"learner": config.learner, "dataset": data_path,
                                                "updates": config.num_updates},
                "config": to_jsonable(config.to_dict())}
        path = save_expert(os.path.join(out_dir, FINAL_DIR), program.sac, params, meta)
        entry = {k: meta[k] for k in ("chunk", "env_steps", "seed", "success", "success_at_end", "gt_return",
                                       "final")} | {"path": path, "fraction_of_final": 1.0}
        write_json(os.path.join(out_dir, INDEX), [entry])
        result.curves().to_csv(os.path.join(out_dir, "offline_metrics.csv"), index=False)
        write_json(os.path.join(out_dir, "summary.json"),
                   {"learner": config.learner, "env": config.env, "dataset": data_path,
                    "runs": json.loads(table.to_json(orient="records")), "best_run": best,
                    "wall_s": result.wall_s, "expert": entry})
    return path, entry, result


# --- several learners on one dataset: `pbrl offline` ------------------------------------------------
def split_overrides(overrides: list[str], learners: list[str]) -> dict[str, list[str]]:
    """``key=value`` for every learner, ``LEARNER.key=value`` for that learner only."""
    from pbrl_jax.config import ConfigError

    out = {name: [] for name in learners}
    for item in overrides:
        head = item.split("=", 1)[0]
        prefix, _, rest = head.partition(".")
        if rest and prefix in out:
            out[prefix].append(item[len(prefix) + 1:])
        elif rest and prefix in ("bc", "iql", "pt", "ptx", "ipl", "cpl"):
            continue  # a learner not run this time
        else:
            for name in learners:
                out[name].append(item)
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"--set takes key=value, got {item!r}")
    return out


def offline_table(results: dict[str, OfflineResult]):
    """One row per learner and grid point: final eval return (and success) mean ± std over its
    seeds (the sample std, as every other table: ``report.rows.sample_std``), every seed's return,
    and the program's wall time (compile included)."""
    import pandas as pd

    from pbrl_jax.report.rows import sample_std

    rows, grid_keys = [], []
    for name, r in results.items():
        t = r.table()
        keys = [k for k in t.columns if k != "seed" and not k.startswith("eval_")]
        grid_keys += [k for k in keys if k not in grid_keys]
        for point, g in (t.groupby(keys, sort=False) if keys else [((), t)]):
            point = point if isinstance(point, tuple) else (point,)
            idx = g.index.to_numpy()
            row = {"learner": name, **dict(zip(keys, point, strict=True)), "seeds": len(g),
                   "return_mean": g.eval_gt_return.mean(), "return_std": sample_std(g.eval_gt_return)}
            if "eval_success" in g:
                row.update(success_mean=g.eval_success.mean(), success_std=sample_std(g.eval_success))
            for k in ("reward_corr", "reward_acc"):
                if k in r.metrics:
                    row[k] = float(np.mean(r.metrics[k][idx, -1]))
            row["returns"] = " ".join(f"{v:.1f}" for v in g.eval_gt_return)
            row["wall_s"] = r.wall_s
            rows.append(row)
    table = pd.DataFrame(rows)
    front = ["learner"] + [k for k in grid_keys if k != "learner"]  # the grid's keys after the learner
    return table[front + [k for k in table.columns if k not in front]]


def markdown(table) -> str:
    """A DataFrame as a markdown table (floats to 3 significant digits)."""
    fmt = lambda v: f"{v:.3g}" if isinstance(v, float) else str(v)
    lines = ["| " + " | ".join(table.columns) + " |", "|" + "---|" * len(table.columns)]
    lines += ["| " + " | ".join(fmt(v) for v in row) + " |" for row in table.itertuples(index=False)]
    return "\n".join(lines)


def run_offline(dataset: str, learners: list[str], overrides: list[str] | None = None,
                env_name: str | None = None, num_labels: int = 0, teacher: str = "oracle", horizon: int = 25,
                label_seed: int = 0, out_dir: str | None = None, grid: dict | None = None,
                train_fns: dict | None = None, labels_file: str | None = None, echo=None) -> tuple:
    """Each learner's ``num_seeds`` runs on ``dataset`` as one program (its seeds vmapped), the
    preference learners on ``num_labels`` pairs of ``horizon`` steps labelled by ``teacher``
    (``prefs.labels_for``: made once, saved beside the dataset, reloaded after; ``labels_file``:
    that labels file instead, e.g. a person's from ``pbrl label --dataset``). ``grid``: traced
    fields' values, each run by the learners that have the field (``num_labels``: label budgets
    of the one labels file, in one program). ``train_fns``: a dict this fills with each learner's
    compiled program, keyed by its name and config, and reuses on a later call (another dataset of
    the same shapes: traced once, not once a dataset). ``echo``: called with a line as each
    learner starts and ends (``pbrl offline`` passes ``print``: one program can run minutes). Returns (the
    table, the results by learner, info); with ``out_dir`` writes ``offline_table.md``/``.csv``,
    ``offline_runs.csv``, ``offline_curves.csv`` and ``summary.json`` there."""
    from pbrl_jax.config import ConfigError
    from pbrl_jax.report.outputs import to_jsonable, write_json

    data = ds.load(dataset)
    env_name = env_name or data.metadata.get("pbrl_env")
    if not env_name:
        raise ConfigError(f"{dataset!r} names no env (a dataset from elsewhere): give --env NAME")
    by_learner = split_overrides(overrides or [], learners)
    configs = {name: offline_config(env_name, name, by_learner[name]) for name in learners}
    needs = [n for n in learners if learner_class(n).needs_labels]
    labels, labels_path, made = None, None, False
    if needs and labels_file:
        labels, labels_path = offline_prefs.load_labels(labels_file, data), labels_file
    elif needs:
        if num_labels < 1:
            raise ConfigError(f"{', '.join(needs)} learn from preference labels: give --labels N "
                              "(and --teacher)")
        labels, labels_path, made = offline_prefs.labels_for(dataset, data, num_labels, horizon, teacher,
                                                             label_seed)
    results = {}
    for name in learners:
        traced = {f.name for f in dataclasses.fields(learner_class(name).hparams_type)}
        g = {k: v for k, v in (grid or {}).items() if k in traced}
        fn = None
        if train_fns is not None:
            import envs

            key = (name, configs[name].to_json())
            if key not in train_fns:
                train_fns[key] = compiled(learner_class(name)(configs[name], envs.make(env_name)))
            fn = train_fns[key]
        if echo:
            n = configs[name].num_seeds * math.prod(len(v) for v in g.values())
            echo(f"{name}: {n} run{'s' if n > 1 else ''} × {configs[name].num_updates:,} updates in one "
                 f"program (compiling, then training; a line when it ends)")
        results[name] = train_offline(configs[name], data, grid=g, labels=labels if name in needs else None,
                                      train_fn=fn)
        if echo:
            r = results[name].table()
            echo(f"{name}: done in {results[name].wall_s:.0f} s, final return {r.eval_gt_return.mean():.1f} "
                 f"(mean of {len(r)})")
    table = offline_table(results)
    info = {"dataset": os.path.abspath(dataset) if os.path.exists(dataset) else dataset, "env": env_name,
            "episodes": len(data.episodes), "transitions": data.total_steps,
            "dataset_return_mean": float(data.returns().mean()),
            "dataset_return_std": float(data.returns().std()), "policies": data.metadata.get("pbrl_policy"),
            "labels": None if labels is None else {
                "path": labels_path, "made_now": made, "pairs": len(labels), "horizon": labels.horizon,
                "teacher": labels.teacher, "answered": int(labels.labelled.sum()), "seed": labels.seed}}
    if out_dir:
        import pandas as pd

        os.makedirs(out_dir, exist_ok=True)
        table.to_csv(os.path.join(out_dir, "offline_table.csv"), index=False)
        with open(os.path.join(out_dir, "offline_table.md"), "w") as fh:
            fh.write(markdown(table) + "\n")
        pd.concat([r.table().assign(learner=n) for n, r in results.items()]).to_csv(
            os.path.join(out_dir, "offline_runs.csv"), index=False)
        pd.concat([r.curves().assign(learner=n) for n, r in results.items()]).to_csv(
            os.path.join(out_dir, "offline_curves.csv"), index=False)
        write_json(os.path.join(out_dir, "summary.json"), {
            **info, "table": json.loads(table.to_json(orient="records")),
            "configs": {n: to_jsonable(c.to_dict()) for n, c in configs.items()},
            "jax_version": jax.__version__, "device": str(jax.devices()[0].platform)})
    return table, results, info
