"""``pbrl`` command line.

    pbrl train [--config FILE] [--set key=value ...] [--teacher NAME] [--out DIR]
    pbrl sweep [--config FILE] [--seeds N] [--grid key=v1,v2 ...] [--set key=value ...] [--out DIR]

``sweep`` trains ``product(grid) × seeds`` runs in one compiled program and writes the results
(``metrics.csv``, ``runs.csv``, ``summary.csv``/``.md``, ``curves.png``, ``config.json``,
``grid.json``, ``info.json``); the summary table is printed to stdout. A config file's module-level
``GRID`` and ``SEEDS`` are the defaults of ``--grid`` and ``--seeds``.
"""

from __future__ import annotations

import argparse
import ast
import importlib.util
import json
import os
import sys
import time

from pbrl_jax.config import ConfigError, apply_overrides, default_config, teacher_config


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


def load_config(path: str | None):
    """``get_config()`` of a Python config file, or the default config."""
    return load_module(path).get_config() if path else default_config()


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
    config = load_config(args.config)
    if args.teacher:
        config.teacher = teacher_config(args.teacher)
    config = apply_overrides(config, args.set or [])
    if args.out:
        config.out = args.out
    return config


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", help="Python file with get_config() (default: built-in PrefPPO "
                                    "arm_reach config, configs/arm_reach_prefppo.py)")
    p.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="override config fields, "
                                                                 "e.g. --set num_seeds=4 feedback.budget=200")
    p.add_argument("--teacher", help="B-Pref teacher preset: oracle, stochastic, myopic, mistake, "
                                     "skip, equal")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--print-config", action="store_true", help="print the resolved config and exit")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pbrl", description="Preference-based RL in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train num_seeds runs of a config at once")
    _add_common(t)
    t.add_argument("--out", help="run directory (default runs/<env>-<learner>-<time>)")
    s = sub.add_parser("sweep", help="train product(grid) × seeds runs in one compiled program "
                                     "and print the B-Pref-style table")
    _add_common(s)
    s.add_argument("--seeds", type=int, help="seeds per grid point (default: the config file's "
                                             "SEEDS, else num_seeds)")
    s.add_argument("--grid", nargs="*", metavar="KEY=V1,V2", help="grid axes over traced fields or "
                   "'teacher' (preset names), e.g. --grid teacher=oracle,mistake "
                   "reward_model.learning_rate=3e-4,1e-3 (default: the config file's GRID)")
    s.add_argument("--out", help="results directory (default runs/sweep-<env>-<learner>-<time>)")
    s.add_argument("--distributed", action="store_true",
                   help="call jax.distributed.initialize() first (multi-host: run the same "
                        "command on every host)")
    args = parser.parse_args(argv)
    if getattr(args, "distributed", False):
        import jax

        jax.distributed.initialize()  # before any JAX computation (building a config makes some)

    try:
        config = build_config(args)
        if args.print_config:
            print(config)
            return 0
        if args.command == "sweep":
            return _sweep(args, config)
        from pbrl_jax.api import train  # imports JAX; after the cheap checks

        result = train(config, progress=not args.no_progress)
    except (ConfigError, ValueError) as e:
        if not isinstance(e, ConfigError) and "teacher preset" not in str(e):
            raise
        print(f"pbrl: {e}", file=sys.stderr)
        return 2
    s = result.summary
    margin = s["final_gt_return"] - s["random_gt_return"]
    print(json.dumps(s, indent=2))
    print(f"final ground-truth return {s['final_gt_return']:.2f} ± {s['final_gt_return_std']:.2f} "
          f"vs random policy {s['random_gt_return']:.2f} (margin {margin:+.2f}); "
          f"success {s['final_success']:.2f}; {s['labels_used']:.0f} labels; "
          f"{s['wall_s']:.0f} s → {result.out_dir}")
    return 0


def _sweep(args, config) -> int:
    module = load_module(args.config) if args.config else None
    grid = parse_grid(args.grid) if args.grid is not None else dict(getattr(module, "GRID", {}))
    seeds = args.seeds if args.seeds is not None else getattr(module, "SEEDS", config.num_seeds)
    env_name = config.env if isinstance(config.env, str) else "env"
    out_dir = config.out or os.path.join(
        "runs", f"sweep-{env_name}-{config.learner}-{time.strftime('%Y%m%d-%H%M%S')}")
    import jax  # after the cheap checks

    from pbrl_jax.sweep import sweep

    results = sweep(config, seeds=seeds, grid=grid, out_dir=out_dir, progress=not args.no_progress)
    if jax.process_index() != 0:
        return 0
    info = results.info
    print(results.to_markdown())
    print(f"{info['num_runs']} runs ({len(results.runs) // seeds} grid points × {seeds} seeds) on "
          f"{info['num_devices']} × {info['device']} in {info['wall_s']:.0f} s "
          f"({info['compile_s']:.0f} s compiling), {info['env_steps_per_s']:,.0f} env steps/s "
          f"in all → {out_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
