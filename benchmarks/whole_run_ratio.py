"""Figure 1 read from whole training runs instead of a timed window: how long each run's training loop
took (its evaluation chunks, from the first evaluation to the last, compiling and setup excluded),
its env steps/s, and that against a reference run (GT-PPO), overall and per chunk by the number of
feedback sessions the chunk held. The per-chunk figures leave out each run's first chunk, which
also pays for the programs' first execution (0.89 s against a steady 0.53 s for GT-PPO on an H100);
the loop's time keeps it, for both runs alike. ``steps_per_sec.py`` times a window of iterations
with sessions in it; a whole run also has chunks without any (the label budget is spent before the
end) and evaluates after every chunk, which this counts as the run does.

    python benchmarks/whole_run_ratio.py REF_RUN RUN [RUN ...] --out whole_runs.json

Each RUN is a ``pbrl train`` output directory (``summary.json``, ``metrics.csv``,
``config.json``); seeds of one run share its chunks' wall clock, so seed 0's rows are read."""

from __future__ import annotations

import argparse
import json
import os
import sys

import pandas as pd


def read_run(path: str) -> dict:
    """One run's loop time and its chunks: seconds, env steps and the sessions each held."""
    with open(os.path.join(path, "summary.json")) as f:
        summary = json.load(f)
    with open(os.path.join(path, "config.json")) as f:
        config = json.load(f)
    m = pd.read_csv(os.path.join(path, "metrics.csv"))
    m = m[m["seed"] == m["seed"].min()].sort_values("chunk")
    seconds = m["wall_s"].diff().iloc[1:].to_numpy()
    steps = m["env_steps"].diff().iloc[1:].to_numpy()
    labels = m["labels_used"].diff().iloc[1:].to_numpy()
    per_session = config["feedback"]["queries_per_session"]
    sessions = (labels / per_session).round().astype(int) if summary["reward_source"] == "learned" \
        else [0] * len(labels)
    loop_s = float(m["wall_s"].iloc[-1] - m["wall_s"].iloc[0])
    by_sessions = pd.DataFrame({"s": seconds[1:], "n": sessions[1:]}).groupby("n")["s"]  # steady chunks
    return {"run": path, "reward_source": summary["reward_source"], "num_seeds": summary["num_seeds"],
            "num_envs": summary["num_envs"], "env_steps": summary["env_steps"],
            "device": summary["device"], "jax_version": summary["jax_version"],
            "final_success": summary["final_success"], "wall_s": summary["wall_s"],
            "compile_s": summary["compile_s"], "loop_s": round(loop_s, 3),
            "loop_env_steps_per_s": float(steps.sum() * summary["num_seeds"] / loop_s),
            "chunk_s": [round(float(s), 3) for s in seconds],
            "chunk_sessions": [int(n) for n in sessions],
            "steady_loop_s": round(float(seconds[1:].sum()), 3),
            "mean_chunk_s_by_sessions": {str(n): round(float(s), 4) for n, s in by_sessions.mean().items()}}


def ratios(ref: dict, run: dict) -> dict:
    """``run`` against ``ref`` (the reference's time over the run's: 1 is as fast, below is slower):
    the whole loop, the loop less its first chunk, and per number of sessions a steady chunk held
    against the reference's mean steady chunk."""
    ref_chunk = ref["steady_loop_s"] / (len(ref["chunk_s"]) - 1)
    return {"loop": ref["loop_s"] / run["loop_s"], "steady_loop": ref["steady_loop_s"] / run["steady_loop_s"],
            "wall": ref["wall_s"] / run["wall_s"],
            "chunk_by_sessions": {n: ref_chunk / s for n, s in run["mean_chunk_s_by_sessions"].items()}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("ref", help="the reference run (GT-PPO)")
    p.add_argument("runs", nargs="+", help="runs to compare with it (PrefPPO)")
    p.add_argument("--out", help="write the JSON here as well as to stdout")
    a = p.parse_args(argv)
    try:
        ref = read_run(a.ref)
        runs = [read_run(r) for r in a.runs]
    except (OSError, KeyError, ValueError) as e:
        print(f"whole_run_ratio.py: {e}", file=sys.stderr)
        return 2
    args = sys.argv[1:] if argv is None else argv
    result = {"reference": ref, "runs": [{**r, "vs_reference": ratios(ref, r)} for r in runs],
              "command": "python benchmarks/whole_run_ratio.py " + " ".join(args)}
    text = json.dumps(result, indent=1)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
