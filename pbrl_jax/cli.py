"""``pbrl`` command line.

    pbrl train [--config FILE] [--set key=value ...] [--teacher NAME] [--out DIR] [--resume DIR]
    pbrl sweep [--config FILE] [--seeds N] [--grid key=v1,v2 ...] [--set key=value ...] [--out DIR]
               [--resume DIR]
    pbrl render --run DIR [--seed 0] [--out video.gif]
    pbrl train --teacher human | --teacher replay --replay-db PATH [--replay-run ID]
    pbrl label --run DIR [--host H --port P --token T | --no-token]
    pbrl label --dataset DIR --pairs N [--horizon H] [--seed S] [--db FILE] [--finish]   # offline/label.py
    pbrl agreement --db PATH [--run ID] --out DIR [--teachers oracle,mistake] [--seed N]
    pbrl expert --env NAME [--config FILE] [--set key=value ...] [--checkpoints N] [--out DIR]
    pbrl expert --from-run DIR            # export the experts of an existing GT-SAC run directory
    pbrl expert --offline DATASET --env NAME [--learner iql|bc] [--set key=value ...] [--out DIR]
    pbrl dataset --env NAME --policy random|RUN_DIR|BUNDLE|replay:RUN_DIR [--policy …] [--noise σ]
                 --episodes N --out DIR   # a Minari-format dataset (pbrl_jax/offline/collect.py)
    pbrl offline --dataset DIR --learner iql,bc,pt,ptx,ipl,cpl [--labels N --teacher T --horizon H]
                 [--labels-file F] [--config FILE] [--set key=value | LEARNER.key=value ...]
                 [--out DIR]   # offline/train.py
    pbrl compare CONFIG [--out DIR] [--tasks T ...] [--set key=value ...]   # RLIF vs RLHF (compare.py)
    pbrl plot DIR[=LABEL] ... --out FILE.png [--metrics a,b] [--at STEPS] [--baseline LABEL]  # plot_runs.py

``sweep`` trains ``product(grid) × seeds`` runs in one compiled program and writes the results
(``metrics.csv``, ``runs.csv``, ``summary.csv``/``.md``, ``curves.png``, ``config.json``,
``grid.json``, ``info.json``); the summary table is printed to stdout. A config file's module-level
``GRID`` and ``SEEDS`` are the defaults of ``--grid`` and ``--seeds``.

``--resume DIR`` continues a killed train or sweep from the latest complete checkpoint in
``DIR/checkpoints`` (written every ``checkpoint_every`` chunks and at the end), rebuilding config,
grid and seeds from it; a ``--config`` / ``--set`` / ``--grid`` given as well must match it (host
fields such as ``checkpoint_every`` may change). ``render`` rolls out one seed's deterministic
policy from a run directory's final checkpoint and writes a GIF (MuJoCo envs through
``envs.render``, with ``MUJOCO_GL=egl`` unless set). ``expert`` trains a ground-truth-reward SAC
expert (PEBBLE's config with ``reward_source=ground_truth``) and writes its bundles
(``pbrl_jax.intervention.expert``: ``DIR/expert``, ``--checkpoints N`` intermediate ones under
``DIR/experts``, ``DIR/experts.json``).

``--outputs csv,tensorboard`` (train, sweep; the config field ``outputs``, a host field that may
change on ``--resume``) picks where metrics go: ``csv`` the run directory's files (the default),
``tensorboard`` event files under ``DIR/tb``, ``wandb`` W&B runs (``report.writers``,
docs/outputs.md).
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import os
import sys
import time

from pbrl_jax.config import ConfigError, apply_overrides, config_from_dict, default_config
from pbrl_jax.engine.run_io import RunIOError
from pbrl_jax.feedback.teachers import teacher_config
from pbrl_jax.human.config import HumanConfig
from pbrl_jax.report import plot_runs


def load_module(path: str):
    """A Python config file as a module; it must define ``get_config()``."""
    if not os.path.isfile(path):
        raise ConfigError(f"config file {path!r} does not exist")
    spec = importlib.util.spec_from_file_location("pbrl_user_config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "get_config"):
        raise ConfigError(f"config file {path!r} defines no get_config()")
    return module


def config_of(path: str):
    """``get_config()`` of the Python config file ``path``: an ``ml_collections.ConfigDict``, else
    a ``ConfigError`` naming the file."""
    import ml_collections

    config = load_module(path).get_config()
    if not isinstance(config, ml_collections.ConfigDict):
        raise ConfigError(f"config file {path!r}: get_config() returned a {type(config).__name__}, "
                          "not an ml_collections.ConfigDict")
    return config


def load_config(path: str | None):
    """``get_config()`` of a Python config file, or the default config."""
    return config_of(path) if path else default_config()


HOST_TEACHERS = ("human", "replay")  # --teacher names the host supplies (pbrl_jax/human)


def teacher_names() -> list[str]:
    """Every name ``--teacher`` takes: the B-Pref presets and the host teachers."""
    from pbrl_jax.feedback.teachers import PRESETS

    return sorted(PRESETS) + list(HOST_TEACHERS)


def check_teacher(name: str | None) -> None:
    """Refuse an empty or unknown ``--teacher`` (None: not given), listing every name it takes."""
    if name is not None and name not in teacher_names():
        what = "is empty" if not name.strip() else "is not a teacher"
        raise ConfigError(f"--teacher {name!r} {what}; choose one of {teacher_names()}")


def base_config(args):
    """The config ``--set`` / ``--teacher`` apply to: ``--config``'s, else on ``--resume`` the
    checkpoint's (so only what is given differs from it), else the default."""
    if args.config or not getattr(args, "resume", None):
        return load_config(args.config)
    from pbrl_jax.engine import checkpoint

    return config_from_dict(checkpoint.read_meta(args.resume)["config"])


def parse_grid(items: list[str]) -> dict[str, list]:
    """``["key=v1,v2", ...]`` → ``{key: [v1, v2]}``; values are Python literals or bare strings."""
    grid, problems = {}, []
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or not raw.strip():
            problems.append(f"grid axis {item!r} is not of the form key=v1,v2,...")
        elif key in grid:
            problems.append(f"grid axis {key!r} is given twice")
        else:
            grid[key] = [_literal(v.strip()) for v in raw.split(",")]
    if problems:
        raise ConfigError("invalid --grid:\n  - " + "\n  - ".join(problems))
    return grid


def _literal(raw: str):
    try:
        return ast.literal_eval(raw)
    except (ValueError, SyntaxError):
        return raw  # a bare string (a teacher preset name)


def build_config(args) -> object:
    check_teacher(args.teacher)
    outputs = getattr(args, "outputs", None)  # a host field: may change on resume
    if getattr(args, "resume", None) and not (args.config or args.set or args.teacher or outputs):
        return None  # the checkpoint's
    config = base_config(args)
    replay = getattr(args, "replay_db", None) or getattr(args, "replay_run", None)
    if replay and args.teacher != "replay":
        raise ConfigError("--replay-db / --replay-run go with --teacher replay")
    if args.teacher in HOST_TEACHERS:  # the host labels (pbrl_jax/human); one seed
        from pbrl_jax.human.config import human_defaults

        config.feedback.source = args.teacher
        config.num_seeds = 1
        if "human" not in config:  # a config file written before the block existed
            config.human = human_defaults()
        if args.teacher == "replay":
            if not args.replay_db:
                raise ConfigError("--teacher replay needs --replay-db PATH (a recorded run's labels.sqlite)")
            config.human.replay_db = args.replay_db
            config.human.replay_run = args.replay_run or ""
    elif args.teacher is not None:
        config.teacher = teacher_config(args.teacher)
    config = apply_overrides(config, args.set or [])
    if args.out:
        config.out = args.out
    if outputs:
        config.outputs = outputs
    return config


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="Python file with get_config() (default: built-in PrefPPO "
                                    "arm_reach config, configs/arm_reach_prefppo.py)")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="override config fields, "
                                                                 "e.g. --set num_seeds=4 feedback.budget=200")
    p.add_argument("--teacher", help="B-Pref teacher preset: oracle, stochastic, myopic, mistake, "
                                     "skip, equal; or human (train: label in a browser, one seed; "
                                     "--set human.port=… human.host=… human.token=…); or replay "
                                     "(train: a recorded human run's labels, --replay-db PATH)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--outputs", metavar="NAMES", help="where metrics go, comma-separated: csv (the run "
                                                      "directory's files, the default), tensorboard "
                                                      "(RUN_DIR/tb), wandb (pip install wandb); e.g. "
                                                      "--outputs csv,tensorboard (may change on --resume)")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="compile from scratch: do not read or write the persistent compilation cache "
                        "(default dir ~/.cache/pbrl_jax/xla; PBRL_JAX_CACHE_DIR moves it, =off disables it)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pbrl", description="Preference-based RL in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train num_seeds runs of a config at once")
    _add_common(t)
    t.add_argument("--out", help="run directory (default runs/<env>-<learner>-<time>)")
    t.add_argument("--resume", metavar="DIR", help="continue the run in DIR from its latest checkpoint")
    t.add_argument("--replay-db", metavar="PATH", help="with --teacher replay: the recorded human run's "
                                                       "label store (its human/labels.sqlite)")
    t.add_argument("--replay-run", metavar="ID", help="with --teacher replay: the recorded run's id (its "
                                                      "directory's name; default: the store's only run)")
    s = sub.add_parser("sweep", help="train product(grid) × seeds runs in one compiled program "
                                     "and print the B-Pref-style table")
    _add_common(s)
    s.add_argument("--seeds", type=int, help="seeds per grid point (default: the config file's "
                                             "SEEDS, else num_seeds)")
    s.add_argument("--grid", nargs="*", metavar="KEY=V1,V2", help="grid axes over traced fields or "
                   "'teacher' (preset names), e.g. --grid teacher=oracle,mistake "
                   "reward_model.learning_rate=3e-4,1e-3 (default: the config file's GRID)")
    s.add_argument("--out", help="results directory (default runs/sweep-<env>-<learner>-<time>)")
    s.add_argument("--resume", metavar="DIR", help="continue the sweep in DIR from its latest "
                                                   "checkpoint (config, grid and seeds from it)")
    s.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() first (multi-host: run the same "
                        "command on every host)")
    r = sub.add_parser("render", help="GIF of one seed's deterministic policy from a run "
                                      "directory's final checkpoint")
    r.add_argument("--run", required=True, metavar="DIR", help="run (or sweep) directory")
    r.add_argument("--seed", type=int, default=0, help="seed of a run directory / run id of a sweep")
    r.add_argument("--out", help="GIF path (default DIR/seed<N>.gif)")
    r.add_argument("--width", type=int, default=320)
    r.add_argument("--height", type=int, default=240)
    r.add_argument("--camera", default="front", help="MuJoCo camera name (default front)")
    r.add_argument("--fps", type=float, default=25.0)
    lab = sub.add_parser("label", help="serve the labelling page of a human-feedback run (the trainer "
                                       "may be running, stopped or not yet resumed), or of an offline "
                                       "dataset's segment pairs (--dataset)")
    which = lab.add_mutually_exclusive_group(required=True)
    which.add_argument("--run", metavar="DIR", help="run directory of a --teacher human run")
    which.add_argument("--dataset", metavar="DIR", help="label N segment pairs of this offline dataset "
                       "and save them beside it (DIR/labels/human-n<N>-h<H>-s<S>.npz)")
    lab.add_argument("--pairs", type=int, help="with --dataset: how many pairs")
    lab.add_argument("--horizon", type=int, default=25, help="with --dataset: steps per segment (default 25)")
    lab.add_argument("--seed", type=int, default=0, help="with --dataset: seed of the pairs drawn, as "
                                                         "pbrl offline --label-seed (default 0)")
    lab.add_argument("--db", help="with --dataset: the label store (default DIR/labels/human/labels.sqlite)")
    lab.add_argument("--env", help="with --dataset: registered env name (default: the dataset's pbrl_env)")
    lab.add_argument("--finish", action="store_true", help="with --dataset: write the labels answered so "
                                                           "far and exit, serving nothing")
    for name in ("width", "height", "fps", "camera"):  # the human block's defaults
        value = getattr(HumanConfig, name).default
        lab.add_argument(f"--{name}", type=type(value), default=value,
                         help=f"with --dataset: video {name} (default {value})")
    lab.add_argument("--host", default=None,
                     help="address to bind (default: the run's human.host, 127.0.0.1)")
    lab.add_argument("--port", type=int, default=None, help="port (default: the run's human.port; "
                                                            f"--dataset: {HumanConfig.port.default})")
    tok = lab.add_mutually_exclusive_group()
    tok.add_argument("--token", default=None, help="require this token on every request (default: the "
                                                   "run's human.token; needed to bind beyond loopback)")
    tok.add_argument("--no-token", action="store_true", help="serve without the run's configured token "
                                                            "(loopback only)")
    ag = sub.add_parser("agreement", help="agreement of the oracle and each B-Pref teacher with a recorded "
                                          "human run's labels, on its queries (CSV + markdown)")
    ag.add_argument("--db", required=True, metavar="PATH", help="the run's label store (human/labels.sqlite)")
    ag.add_argument("--run", metavar="ID", help="the run's id (default: the store's only run)")
    ag.add_argument("--out", required=True, metavar="DIR",
                    help="writes DIR/agreement.csv and DIR/agreement.md")
    ag.add_argument("--seed", type=int, default=0, help="key of the one-draw column (default 0)")
    ag.add_argument("--teachers", help="comma-separated B-Pref presets (default: all of "
                                       "oracle,stochastic,myopic,mistake,skip,equal)")
    x = sub.add_parser("expert", help="train a ground-truth-reward SAC expert and write its bundle "
                                      "(policy + Q-function) for intervention feedback")
    _add_common(x)
    x.add_argument("--env", help="registered env name (default: the config's, arm_reach)")
    x.add_argument("--checkpoints", type=int, default=0, metavar="N",
                   help="also keep N intermediate experts, evenly spaced over training (graded quality)")
    x.add_argument("--eval-episodes", type=int, default=128, metavar="N",
                   help="fresh episodes each exported expert's success is measured over")
    x.add_argument("--out", help="run directory (default runs/<env>-expert-<time>)")
    x.add_argument("--from-run", metavar="DIR", help="export the experts of an existing ground-truth "
                                                     "SAC run directory instead of training")
    x.add_argument("--offline", metavar="DATASET", help="train the expert offline on a Minari-format dataset "
                                                        "(IQL, or --learner bc) instead of online SAC")
    x.add_argument("--learner", default="iql", help="with --offline: iql (default) or bc")
    d = sub.add_parser("dataset", help="collect a Minari-format offline dataset with the MJX env vmapped")
    d.add_argument("--env", required=True, help="registered env name")
    d.add_argument("--policy", action="append", required=True,
                   help="random, an expert bundle, a run directory, or replay:RUN_DIR (a SAC run's replay "
                        "buffer); repeat for a mix (each gets --episodes)")
    d.add_argument("--episodes", type=int, default=100, help="episodes per policy")
    d.add_argument("--noise", type=float, default=0.0, help="σ of Gaussian noise added to each action")
    d.add_argument("--episode-length", type=int, help="steps per episode (default: the env's recommended)")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", required=True, help="dataset directory (DIR/data/metadata.json, main_data.hdf5)")
    d.add_argument("--dataset-id", help="Minari dataset id (default pbrl/<basename of --out>-v0)")
    off = sub.add_parser("offline", help="train offline learners on a Minari-format dataset, each one's "
                                         "seeds in one program, and print the table of final returns")
    off.add_argument("--dataset", help="dataset directory (or a Minari dataset id)")
    off.add_argument("--config", help="a Python file whose get_config() returns a dict of these options "
                                      "(dataset, learners, labels, teacher, horizon, label_seed, set, env); "
                                      "flags given override it")
    off.add_argument("--learner", action="append",
                     help="iql, bc, pt, ptx, ipl, cpl; comma-separated or repeated")
    off.add_argument("--labels", type=int,
                     help="preference pairs for pt / ptx / ipl / cpl (saved beside the dataset)")
    off.add_argument("--teacher", help="B-Pref teacher labelling them (default oracle; human: the file "
                                       "pbrl label --dataset wrote for these --labels, --horizon, "
                                       "--label-seed)")
    off.add_argument("--labels-file", metavar="PATH", help="train pt / ptx / ipl / cpl on this labels file "
                                                           "(instead of --labels/--teacher)")
    off.add_argument("--horizon", type=int, help="steps per segment (default 25)")
    off.add_argument("--label-seed", type=int, help="seed of the pairs drawn and of the teacher (default 0)")
    off.add_argument("--env", help="registered env name (default: the dataset's pbrl_env)")
    off.add_argument("--set", nargs="*", metavar="KEY=VALUE",
                     help="config overrides for every learner (LEARNER.key=value: that learner's only)")
    off.add_argument("--grid", nargs="*", metavar="KEY=V1,V2",
                     help="traced fields' values, run in one program by each learner that has the field, "
                          "e.g. num_labels=100,500 (label budgets)")
    off.add_argument("--out", help="write the table, runs, curves and summary.json here")
    off.add_argument("--print-config", action="store_true", help="print each learner's config and exit")
    off.add_argument("--no-compile-cache", action="store_true", help="do not use the persistent "
                                                                     "compilation cache")
    cmp = sub.add_parser("compare", help="RLIF vs RLHF: graded experts, intervention and preference "
                                         "feedback and GT-SAC per task, one table, plot and answer")
    cmp.add_argument("config", help="comparison spec file with get_config() (configs/rlif_vs_rlhf.py, "
                                    "configs/rlif_vs_rlhf_gpu.py)")
    cmp.add_argument("--out", help="output directory (default runs/compare-<time>); arms already "
                                   "there with the same config are reused")
    cmp.add_argument("--tasks", nargs="*", help="run only these of the spec's tasks (the others join "
                                                "the table if their results are in --out)")
    cmp.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="override spec fields, e.g. --set "
                                                                   "seeds=4 rlif.total_env_steps=40000")
    cmp.add_argument("--no-progress", action="store_true", help="no progress bar")
    cmp.add_argument("--print-config", action="store_true", help="print the resolved spec and exit")
    cmp.add_argument("--status", action="store_true", help="list what --out has done and has left, and exit")
    cmp.add_argument("--no-compile-cache", action="store_true", help="do not use the persistent "
                                                                     "compilation cache")
    plot_runs.add_parser(sub)
    args = parser.parse_args(argv)
    if args.command == "plot":
        return plot_runs.cli_main(args)
    if args.command == "compare":
        return _compare(args)
    if args.command == "render":
        return _render(args)
    if args.command == "label":
        return _label(args)
    if args.command == "agreement":
        return _agreement(args)
    if args.command == "expert":
        return _offline_expert(args) if args.offline else _expert(args)
    if args.command == "dataset":
        return _dataset(args)
    if args.command == "offline":
        return _offline(args)
    if getattr(args, "distributed", False):
        import jax

        jax.distributed.initialize()  # before any JAX computation (building a config makes some)
    from pbrl_jax.engine import compile_cache

    compile_cache.enable(not args.no_compile_cache)  # before anything compiles

    try:
        config = build_config(args)
        if args.print_config:
            print(config)
            return 0
        if args.command == "sweep":
            return _sweep(args, config)
        from pbrl_jax.api import train  # imports JAX; after the cheap checks

        result = train(config, progress=not args.no_progress, resume=args.resume,
                       out_dir=args.out if args.resume else None)
    except (ConfigError, ValueError) as e:
        if not isinstance(e, ConfigError) and "teacher preset" not in str(e):
            raise
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    except RunIOError as e:
        return io_failure(e)
    s = result.summary
    if s.get("all_diverged"):
        print(json.dumps(s, indent=2))
        print(f"all {s['num_seeds']} seeds turned non-finite (diverged; the NaN guard's report is above): "
              f"no final metrics (NaN in summary.json) → {result.out_dir}")
        return 0
    margin = s["final_gt_return"] - s["random_gt_return"]
    print(json.dumps(s, indent=2))
    print(f"final ground-truth return {s['final_gt_return']:.2f} ± {s['final_gt_return_std']:.2f} "
          f"vs random policy {s['random_gt_return']:.2f} (margin {margin:+.2f}); "
          + (f"success {s['final_success']:.2f}; " if "final_success" in s else "")  # DMC: none
          + f"{s['labels_used']:.0f} labels; "
          f"{s['wall_s']:.0f} s → {result.out_dir}")
    return 0


def io_failure(e: RunIOError) -> int:
    """A run's file or checkpoint could not be written: one line (what, where, why, what was
    kept), rc 1."""
    print(f"pbrl: {e}", file=sys.stderr)
    return 1


def _sweep(args, config) -> int:
    module = load_module(args.config) if args.config else None
    if args.resume:
        grid = parse_grid(args.grid) if args.grid is not None else None
        seeds, out_dir = args.seeds, args.out
    else:
        grid = parse_grid(args.grid) if args.grid is not None else dict(getattr(module, "GRID", {}))
        seeds = args.seeds if args.seeds is not None else getattr(module, "SEEDS", config.num_seeds)
        env_name = config.env if isinstance(config.env, str) else "env"
        out_dir = config.out or os.path.join(
            "runs", f"sweep-{env_name}-{config.learner}-{time.strftime('%Y%m%d-%H%M%S')}")
    import jax  # after the cheap checks

    from pbrl_jax.engine.sweep import sweep

    results = sweep(config, seeds=seeds, grid=grid, out_dir=out_dir, progress=not args.no_progress,
                    resume=args.resume)
    if jax.process_index() != 0:
        return 0
    info = results.info
    seeds = int(results.runs["seed"].nunique())
    print(results.to_markdown())
    print(f"{info['num_runs']} runs ({len(results.runs) // seeds} grid points × {seeds} seeds) on "
          f"{info['num_devices']} × {info['device']} in {info['wall_s']:.0f} s "
          f"({info['compile_s']:.0f} s compiling), {info['env_steps_per_s']:,.0f} env steps/s "
          f"in all → {out_dir or args.resume}")
    if info.get("checkpoints_saved"):
        print(f"checkpoints: {info['checkpoints_saved']} saved, {info['checkpoint_bytes'] / 2**20:.1f} MiB "
              f"each, {info['checkpoint_save_s']:.2f} s saving in all → {info['checkpoint_dir']}")
    if info.get("diverged"):
        print(f"{len(info['diverged'])} runs turned non-finite and were stopped: "
              f"{[d['run'] for d in info['diverged']]} (rows flagged 'diverged')")
    return 0


def _expert(args) -> int:
    from pbrl_jax.engine import compile_cache
    from pbrl_jax.intervention import expert as pexpert

    compile_cache.enable(not args.no_compile_cache)
    try:
        if args.from_run:
            experts = pexpert.export_experts(args.from_run, eval_episodes=args.eval_episodes)
        else:
            config = config_of(args.config) if args.config else pexpert.expert_config()
            config = ml_collections_copy(config)
            if args.env:
                config.env = args.env
            if args.teacher is not None:
                raise ConfigError("--teacher has no meaning for an expert (it trains on the true reward)")
            config = apply_overrides(config, args.set or [])
            config.reward_source = "ground_truth"
            if args.print_config:
                print(config)
                return 0
            run = pexpert.train_expert(config, out_dir=args.out, checkpoints=args.checkpoints,
                                       eval_episodes=args.eval_episodes, progress=not args.no_progress,
                                       compile_cache=not args.no_compile_cache)
            experts = run.experts
    except ConfigError as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    except RunIOError as e:
        return io_failure(e)
    print(json.dumps(experts, indent=2))
    final = experts[-1]
    print(f"expert: success {final['success']:.2f} (any step; {final['success_at_end']:.2f} at the last "
          f"step), return {final['gt_return']:.1f} over {args.eval_episodes} episodes after "
          f"{final['env_steps']} env steps; {len(experts) - 1} intermediate experts → {final['path']}")
    return 0


def _dataset(args) -> int:
    from pbrl_jax.offline import collect
    from pbrl_jax.offline import dataset as ds

    try:
        if args.episodes < 1:
            raise ConfigError(f"--episodes must be ≥ 1, got {args.episodes}")
        data = collect.collect(args.env, args.policy, args.episodes, noise=args.noise, seed=args.seed,
                               episode_length=args.episode_length)
        folder = ds.write(args.out, data.episodes, data.metadata, dataset_id=args.dataset_id)
    except (ConfigError, ds.DatasetError) as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    r = data.returns()
    print(f"{len(data.episodes)} episodes, {data.total_steps} steps, return {r.mean():.2f} ± {r.std():.2f} "
          f"(min {r.min():.2f}, max {r.max():.2f}) → {folder}")
    return 0


OFFLINE_OPTIONS = {"dataset": None, "learners": None, "labels": 0, "teacher": "oracle", "horizon": 25,
                   "label_seed": 0, "set": [], "env": None, "out": None, "grid": {},
                   "labels_file": None}


def _offline(args) -> int:
    from pbrl_jax.engine import compile_cache
    from pbrl_jax.offline import dataset as ds
    from pbrl_jax.offline import train as offline

    compile_cache.enable(not args.no_compile_cache)
    try:
        opts = dict(OFFLINE_OPTIONS)
        if args.config:
            given = load_module(args.config).get_config()
            unknown = sorted(set(given) - set(opts))
            if not isinstance(given, dict) or unknown:
                raise ConfigError(f"{args.config}: get_config() must return a dict of {sorted(opts)}; "
                                  f"unknown {unknown}")
            opts.update(given)
        learners = [n for item in args.learner for n in item.split(",") if n] if args.learner else None
        flags = {"dataset": args.dataset, "labels": args.labels, "teacher": args.teacher,
                 "horizon": args.horizon, "label_seed": args.label_seed, "env": args.env, "out": args.out,
                 "learners": learners, "labels_file": args.labels_file}
        opts.update({k: v for k, v in flags.items() if v is not None})
        opts["set"] = list(opts["set"]) + list(args.set or [])
        for item in args.grid or []:
            key, eq, values = item.partition("=")
            if not eq or not values:
                raise ConfigError(f"--grid takes KEY=V1,V2, got {item!r}")
            opts["grid"] = {**opts["grid"], key: [float(v) for v in values.split(",")]}
        if not opts["dataset"]:
            raise ConfigError("give --dataset DIR (or dataset in the --config file)")
        if not opts["learners"]:
            raise ConfigError("give --learner (iql, bc, pt, ptx, ipl, cpl)")
        if isinstance(opts["learners"], str):
            opts["learners"] = opts["learners"].split(",")
        if args.print_config:
            data = ds.load(opts["dataset"])
            env = opts["env"] or data.metadata.get("pbrl_env")
            for name, over in offline.split_overrides(opts["set"], opts["learners"]).items():
                print(f"--- {name}\n{offline.offline_config(env, name, over)}")
            return 0
        table, results, info = offline.run_offline(
            opts["dataset"], opts["learners"], opts["set"], env_name=opts["env"], num_labels=opts["labels"],
            teacher=opts["teacher"], horizon=opts["horizon"], label_seed=opts["label_seed"],
            out_dir=opts["out"], grid=opts["grid"], labels_file=opts["labels_file"],
            echo=lambda line: print(line, flush=True))
    except (ConfigError, ds.DatasetError, ValueError) as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    lab = info["labels"]
    line = (f"{info['env']}: {info['episodes']} episodes, {info['transitions']} transitions, return "
            f"{info['dataset_return_mean']:.1f} ± {info['dataset_return_std']:.1f}")
    if lab:
        line += (f"; {lab['pairs']} pairs of {lab['horizon']} steps by {lab['teacher']} ({lab['answered']} "
                 f"answered, {'made' if lab['made_now'] else 'reloaded'}: {lab['path']})")
    print(line)
    print(offline.markdown(table))
    return 0


def _offline_expert(args) -> int:
    from pbrl_jax.engine import compile_cache
    from pbrl_jax.offline import dataset as ds
    from pbrl_jax.offline import train as offline

    compile_cache.enable(not args.no_compile_cache)
    try:
        if args.config or args.teacher or args.from_run or args.checkpoints:
            raise ConfigError("--offline takes --env, --learner, --set, --out and --eval-episodes only")
        env = args.env or ds.load(args.offline).metadata.get("pbrl_env")
        if not env:
            raise ConfigError(f"{args.offline!r} names no env (a dataset from elsewhere): give --env NAME")
        config = offline.offline_config(env, args.learner, args.set or [])
        if args.print_config:
            print(config)
            return 0
        path, entry, result = offline.make_offline_expert(config, args.offline, out_dir=args.out,
                                                          eval_episodes=args.eval_episodes)
    except (ConfigError, ds.DatasetError) as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    except RunIOError as e:
        return io_failure(e)
    print(result.table().to_string(index=False))
    print(f"offline {config.learner} expert: success {entry['success']:.2f} (any step; "
          f"{entry['success_at_end']:.2f} at the last step), return {entry['gt_return']:.1f} over "
          f"{args.eval_episodes} episodes after {config.num_updates} updates, {result.wall_s:.0f} s → {path}")
    return 0


def _compare(args) -> int:
    from pbrl_jax.compare import report as compare_report
    from pbrl_jax.compare import run as compare

    try:
        spec = apply_overrides(config_of(args.config), args.set or [])
        if args.print_config:
            print(spec)
            return 0
        if args.status:
            print(compare.status_markdown(spec, args.out, args.tasks))
            return 0
        out = args.out or os.path.join("runs", f"compare-{time.strftime('%Y%m%d-%H%M%S')}")
        result = compare.compare(spec, out, tasks=args.tasks, progress=not args.no_progress,
                                 compile_cache=not args.no_compile_cache, command=compare.command_line())
    except ConfigError as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    except RunIOError as e:
        return io_failure(e)
    print(compare_report.comparison_markdown(result.results, result.experts, result.answer, spec))
    print(compare_report.summary_line(result))
    print(f"→ {out}")
    return 0


def ml_collections_copy(config):
    import ml_collections

    return ml_collections.ConfigDict(config.to_dict())


def _offscreen_gl() -> None:
    """MuJoCo's offscreen GL backend, EGL unless ``MUJOCO_GL`` says otherwise: before mujoco is
    first imported (``pbrl render``, and ``pbrl label --dataset``'s videos of an MJX env)."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] == "egl":
        os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


def _render(args) -> int:
    _offscreen_gl()
    try:
        from pbrl_jax.report.render import render_run

        path, ret, frames = render_run(args.run, seed=args.seed, out=args.out, width=args.width,
                               height=args.height, camera=args.camera, fps=args.fps)
    except ConfigError as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    except RunIOError as e:  # the GIF could not be written
        return io_failure(e)
    print(f"seed {args.seed}: ground-truth return {ret:.2f} over one episode, {frames} frames → {path}")
    return 0


def _label(args) -> int:
    """``pbrl label``: the run's labelling page, served until interrupted."""
    from pbrl_jax.human.loop import serve_run

    if args.dataset:
        return _label_dataset(args)
    try:
        serve_run(args.run, host=args.host, port=args.port, token=args.token, no_token=args.no_token)
    except ConfigError as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    except RunIOError as e:  # the label store could not be opened for writing
        return io_failure(e)
    return 0


def _label_dataset(args) -> int:
    """``pbrl label --dataset``: a person labels a dataset's segment pairs (offline.label)."""
    _offscreen_gl()
    from pbrl_jax.offline import dataset as ds
    from pbrl_jax.offline import label

    try:
        if args.pairs is None:
            raise ConfigError("--dataset needs --pairs N (how many segment pairs to label)")
        if args.token is not None and not args.token.strip():
            raise ConfigError("an empty --token: leave it out to serve without one (loopback only)")
        host = args.host or "127.0.0.1"
        token = None if args.no_token else args.token
        if not args.finish:
            from pbrl_jax.human import net

            net.check_bind(host, token)  # before rendering anything
        session = label.prepare(args.dataset, args.pairs, args.horizon, args.seed, db=args.db,
                                env_name=args.env,
                                video={k: getattr(args, k) for k in ("width", "height", "fps", "camera")})
        c = session.counts()
        print(f"pbrl label: {args.pairs} pairs of {args.horizon} steps of {args.dataset} (seed {args.seed}), "
              f"{args.pairs - c['unanswered']} answered before; store {session.store.path}, "
              f"run {session.run_id}",
              file=sys.stderr, flush=True)
        complete = not c["unanswered"]
        if not args.finish and not complete:
            complete = label.serve(session, host, label.PORT if args.port is None else args.port, token)
        path, labels = label.write_labels(session)
    except (ConfigError, ds.DatasetError) as e:
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    except RunIOError as e:  # the store or a video could not be written
        return io_failure(e)
    c = session.counts()
    said = ", ".join(f"{v} {c[v]}" for v in ("left", "right", "equal", "skip", "unanswered"))
    if path is None:
        print(f"pbrl label: no pair answered yet ({said}): nothing written; the same command resumes "
              "the session")
        return 0
    print(f"{'all' if complete else 'part of the'} {args.pairs} pairs labelled ({said}; "
          f"{int(labels.labelled.sum())} usable) → {path}")
    print(f"train on them: pbrl offline --dataset {args.dataset} --learner pt,ipl,cpl --teacher human "
          f"--labels {args.pairs} --horizon {args.horizon} --label-seed {args.seed}   "
          f"(or --labels-file {path})")
    return 0


def _agreement(args) -> int:
    """``pbrl agreement``: the scripted teachers' agreement with a human run (human.agreement)."""
    from pbrl_jax.human.agreement import agreement_table, write_table

    if not os.path.isfile(args.db):
        print(f"pbrl: {args.db!r} does not exist", file=sys.stderr)
        return 2
    try:
        presets = tuple(t.strip() for t in args.teachers.split(",")) if args.teachers else None
        df, info = agreement_table(args.db, run_id=args.run, presets=presets, seed=args.seed)
    except ValueError as e:  # a StoreError, or an unknown preset name
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    csv_path, md_path = write_table(df, info, args.out)
    print(open(md_path).read())
    print(f"→ {csv_path}, {md_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
