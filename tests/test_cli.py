"""`pbrl train` end to end on a tiny config: the run directory honours the output contract."""

import json
import os

import pandas as pd
import pytest

from pbrl_jax.cli import main

TINY = ["env=point_mass", "num_seeds=2", "num_envs=8", "episode_length=20", "rollout_length=20",
        "total_env_steps=1280", "eval_every=4", "num_eval_envs=4", "ppo.hidden=(16,16)",
        "ppo.num_minibatches=2", "ppo.epochs=2", "reward_model.hidden=(16,16)",
        "reward_model.batch_size=8", "reward_model.updates_per_session=5", "feedback.budget=12",
        "feedback.queries_per_session=5", "feedback.session_every=2", "feedback.segment_length=10",
        "feedback.segments_per_iter=8", "feedback.pool_capacity=32", "feedback.candidates_factor=4",
        "prefppo.pretrain_steps=160", "prefppo.knn_samples=32"]  # as conftest.tiny_config


def test_pbrl_train_writes_the_run_directory(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["train", "--no-progress", "--out", str(out), "--teacher", "mistake",
                 "--set", *TINY]) == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("env", "learner", "reward_source", "num_seeds", "env_steps", "labels_used",
                "final_gt_return", "final_success", "random_gt_return", "wall_s"):
        assert key in summary, key
    assert summary["env"] == "point_mass" and summary["reward_source"] == "learned"
    assert summary["num_seeds"] == 2 and summary["labels_used"] == 12
    assert summary["env_steps"] == 8 * 20 * 8
    df = pd.read_csv(out / "metrics.csv")
    assert len(df) == 2 * 3  # an initial evaluation and 2 chunks, per seed
    # std over seeds is the sample std (ddof=1, as Results.summary): 2 seeds a, b → |a − b| / √2
    a, b = df[df["chunk"] == 2].sort_values("seed")["eval_gt_return"]
    assert summary["final_gt_return_std"] == pytest.approx(abs(a - b) / 2**0.5)
    assert "random_success" in summary and "final_success_std" in summary
    assert set(df["seed"]) == {0, 1}
    config = json.loads((out / "config.json").read_text())
    assert config["teacher"]["eps_mistake"] == 0.1
    assert os.path.getsize(out / "curve.png") > 1000
    assert "vs random policy" in capsys.readouterr().out
