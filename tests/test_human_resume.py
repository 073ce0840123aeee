"""Crash safety of a human run: the trainer (``pbrl train --teacher human``) is killed with
SIGKILL mid-session with labels pending; one more label arrives while it is down; ``pbrl train
--resume`` re-selects the same queries, picks up every label given so far, waits for the rest
and finishes — no label lost, none duplicated, the budget exact."""

import json
import os
import signal
import subprocess
import sys
import time

from test_cli import TINY

from pbrl_jax.human.store import Store

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
OVERRIDES = [s for s in TINY if not s.startswith("num_seeds")] + ["human.port=0", "human.poll_s=0.05"]


def _pbrl(*args):
    env = {**os.environ, "PYTHONPATH": ROOT, "JAX_PLATFORMS": "cpu"}
    return subprocess.Popen([sys.executable, "-m", "pbrl_jax.cli", *args], env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _until(cond, timeout, proc=None):
    end = time.time() + timeout
    while not cond():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the trainer exited ({proc.returncode}):\n{proc.stdout.read()[-3000:]}")
        assert time.time() < end, "timed out"
        time.sleep(0.05)


def _oracle(q):
    left, right = q["meta"]["gt_return"]
    return "left" if left > right else "right"


def test_sigkilled_trainer_resumes_with_every_label(tmp_path):
    out = tmp_path / "run"
    db = out / "human" / "labels.sqlite"
    run_id = "run"
    trainer = _pbrl("train", "--teacher", "human", "--no-progress", "--out", str(out), "--set", *OVERRIDES)
    _until(lambda: db.exists() and Store(str(db)).open_session(run_id) == 0, 300, trainer)
    store = Store(str(db))
    first = store.queries(run_id, 0)
    assert len(first) == 5
    for q in first[:2]:  # two answers while the trainer waits
        store.add_label(q["id"], _oracle(q), labeller="before")
    trainer.send_signal(signal.SIGKILL)
    trainer.wait()
    store.add_label(first[2]["id"], _oracle(first[2]), labeller="while-down")  # e.g. by `pbrl label`
    resumed = _pbrl("train", "--resume", str(out), "--no-progress")
    answered = {q["id"] for q in first[:3]}
    while resumed.poll() is None:  # the person answers whatever is open
        s = store.open_session(run_id)
        for q in store.queries(run_id, s) if s is not None else []:
            if q["value"] is None:
                store.add_label(q["id"], _oracle(q), labeller="after")
        time.sleep(0.05)
    log = resumed.stdout.read()
    assert resumed.returncode == 0, log[-3000:]
    again = store.queries(run_id, 0)
    assert [q["id"] for q in again] == [q["id"] for q in first]  # the same queries, re-selected
    assert [q["labeller"] for q in again[:3]] == ["before", "before", "while-down"]
    labels = store.labels(run_id, live_only=False)
    assert len(labels) == len({lab["query_id"] for lab in labels}) == 12  # one label per query
    summary = json.loads((out / "summary.json").read_text())
    assert summary["labels_used"] == 12
    assert summary["human_labels"]["left"] + summary["human_labels"]["right"] == 12
    assert all(store.session(run_id, k)["status"] == "closed" for k in range(3))
    assert answered <= {lab["query_id"] for lab in labels}
