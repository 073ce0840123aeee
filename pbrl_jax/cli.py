"""``pbrl`` command line: ``pbrl train [--config FILE] [--set key=value ...] [--out DIR]``."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys

from pbrl_jax.config import ConfigError, apply_overrides, default_config, teacher_config


def load_config(path: str | None):
    """``get_config()`` of a Python config file, or the default config."""
    if not path:
        return default_config()
    if not os.path.isfile(path):
        raise ConfigError(f"config file {path!r} does not exist")
    spec = importlib.util.spec_from_file_location("pbrl_user_config", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "get_config"):
        raise ConfigError(f"config file {path!r} defines no get_config()")
    return module.get_config()


def build_config(args) -> object:
    config = load_config(args.config)
    if args.teacher:
        config.teacher = teacher_config(args.teacher)
    config = apply_overrides(config, args.set or [])
    if args.out:
        config.out = args.out
    return config


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="pbrl", description="Preference-based RL in JAX")
    sub = parser.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train num_seeds runs of a config at once")
    t.add_argument("--config", help="Python file with get_config() (default: built-in PrefPPO "
                                    "arm_reach config, configs/arm_reach_prefppo.py)")
    t.add_argument("--set", nargs="*", metavar="KEY=VALUE", help="override config fields, "
                                                                 "e.g. --set num_seeds=4 feedback.budget=200")
    t.add_argument("--teacher", help="B-Pref teacher preset: oracle, stochastic, myopic, mistake, "
                                     "skip, equal")
    t.add_argument("--out", help="run directory (default runs/<env>-<learner>-<time>)")
    t.add_argument("--no-progress", action="store_true", help="no progress bar")
    t.add_argument("--print-config", action="store_true", help="print the resolved config and exit")
    args = parser.parse_args(argv)

    try:
        config = build_config(args)
        if args.print_config:
            print(config)
            return 0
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


if __name__ == "__main__":
    sys.exit(main())
