"""Faults injected into the writes issue 46 left over (docs/runs.md "Reliability"):

1. the human label store's SQLite writes — a full disk (SQLite's own ``SQLITE_FULL``, through
   ``PRAGMA max_page_count``: the database may not grow) and a read-only store (a read-only
   connection: ``SQLITE_READONLY``) — are one ``RunIOError`` line, lose no acknowledged label and
   leave the store's transaction state clean (the next write succeeds once there is room); the
   labelling server answers such a write 503 JSON; ``pbrl train --teacher human`` prints one line;
2. the query videos and ``pbrl render``'s GIF written to a full device (``/dev/full``: ENOSPC)
   are one line, leaving no half file;
3. ``pbrl render`` reads the newest intact checkpoint (a broken newer one skipped, saying which
   and why; the GIF equal to one rendered with the broken checkpoint deleted by hand), and
   refuses clearly when none is intact;
4. a sweep directory describes itself from the start: a sweep interrupted after its first chunk
   holds ``config.json``, ``grid.json``, ``runs.csv`` and ``info.json`` (``complete``: false),
   reads back with ``Results.load``, and its ``config.json`` / ``grid.json`` are byte for byte
   those an uninterrupted sweep ends with.

One tiny trained run (2 seeds, checkpoints after chunks 1 and 2) serves the render tests; the
sweep (2 grid points × 1 seed: the same static config, the same compiled program)."""

import errno
import json
import os
import shutil
import sqlite3
import types

import numpy as np
import pytest
from conftest import tiny_config
from test_cli import TINY

import pbrl_jax
from pbrl_jax.cli import main
from pbrl_jax.engine.run_io import RunIOError
from pbrl_jax.human import loop as human_loop
from pbrl_jax.human import store as store_module
from pbrl_jax.human import video
from pbrl_jax.human.server import make_app
from pbrl_jax.human.store import Store
from pbrl_jax.report import writers
from pbrl_jax.report.render import render_run
from pbrl_jax.report.results import Results

needs_dev_full = pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full (not Linux)")


def _queries(n):
    return [{"seg_left": 2 * i, "seg_right": 2 * i + 1, "video_left": f"v{i}a.webm",
             "video_right": f"v{i}b.webm", "meta": {}} for i in range(n)]


def _fill(store):
    """The disk is full from now on for ``store``'s connection: the database may not grow."""
    db = store._db()
    pages = db.execute("PRAGMA page_count").fetchone()[0]
    assert db.execute(f"PRAGMA max_page_count = {pages}").fetchone()[0] == pages


def _make_room(store):
    store._db().execute("PRAGMA max_page_count = 1073741823")


def _label_until_full(store, ids):
    """Label ``ids`` in order (long labeller names: each label needs room) until the disk is
    full; (labels acknowledged, the error)."""
    for n, qid in enumerate(ids):
        try:
            store.add_label(qid, "left", labeller=f"{n:03d}" + "x" * 197)
        except RunIOError as e:
            return n, e
    raise AssertionError("the store never filled up")


@pytest.fixture
def store(tmp_path):
    s = Store(str(tmp_path / "labels.sqlite"))
    s.ensure_run("r")
    return s


# --- 1. the label store ---------------------------------------------------------------------------
def test_a_full_disk_is_one_line_and_keeps_every_acknowledged_label(store):
    ids = store.publish_session("r", 0, _queries(100))
    _fill(store)
    acked, e = _label_until_full(store, ids)
    assert 0 < acked < len(ids)
    text = str(e)
    assert "\n" not in text and e.errno == errno.ENOSPC
    assert text.startswith(f"could not write the label store ({store.path}): database or disk is full "
                           "[SQLITE_FULL]; kept: every label acknowledged before it")
    assert not store._db().in_transaction  # rolled back: nothing half-written, no transaction left open
    # Another connection (a fresh process would see the same) reads every acknowledged label, in order.
    other = Store(store.path)
    assert [lab["query_id"] for lab in other.labels("r")] == ids[:acked]
    assert [lab["labeller"][:3] for lab in other.labels("r")] == [f"{n:03d}" for n in range(acked)]
    assert other.query(ids[acked])["value"] is None  # the refused one was not recorded
    # Once there is room, the same store takes the next write (its connection is sound).
    _make_room(store)
    label, new = store.add_label(ids[acked], "right")
    assert new and label["value"] == "right"
    assert len(other.labels("r")) == acked + 1
    # A session published on a full disk is all or nothing.
    _fill(store)
    with pytest.raises(RunIOError, match="database or disk is full"):
        store.publish_session("r", 1, _queries(200))
    assert other.session("r", 1) is None and other.queries("r", 1) == []


def test_a_read_only_store_is_one_line_and_changes_nothing(store, monkeypatch):
    ids = store.publish_session("r", 0, _queries(3))
    store.add_label(ids[0], "left")
    path = store.path
    connect = sqlite3.connect
    monkeypatch.setattr(store_module.sqlite3, "connect",
                        lambda p, **kw: connect(f"file:{p}?mode=ro", uri=True, **kw))
    ro = Store(path)  # opening an existing store only reads
    assert ro.query(ids[0])["value"] == "left"
    with pytest.raises(RunIOError) as info:
        ro.add_label(ids[1], "right")
    text = str(info.value)
    assert "\n" not in text and text.startswith(
        f"could not write the label store ({path}): attempt to write a readonly database [SQLITE_READONLY]")
    assert not ro._db().in_transaction
    with pytest.raises(RunIOError, match="SQLITE_READONLY"):
        ro.undo_last("r", 0)
    assert [lab["query_id"] for lab in store.labels("r")] == [ids[0]]  # the label kept, nothing undone
    # A store that cannot be created (a read-only directory: SQLite cannot open the file).
    cannot_open = r"unable to open database file \[SQLITE_CANTOPEN\]; kept: the store as it was"
    with pytest.raises(RunIOError, match=cannot_open):
        Store(os.path.join(os.path.dirname(path), "new.sqlite"))


def test_the_server_answers_a_full_disk_503_json_and_records_nothing(store, tmp_path, capsys):
    ids = store.publish_session("r", 0, _queries(100))
    client = make_app(store, "r", str(tmp_path)).test_client()
    _fill(store)
    answers = []
    for qid in ids:
        r = client.post("/api/label", json={"query_id": qid, "value": "left", "labeller": "y" * 200})
        answers.append(r.status_code)
        if r.status_code != 200:
            break
    acked = len(answers) - 1
    assert 0 < acked < len(ids) and answers == [200] * acked + [503]
    message = r.get_json()["error"]
    assert "database or disk is full" in message and "nothing was recorded" in message
    err = capsys.readouterr().err
    assert "pbrl label server: could not write the label store" in err and "Traceback" not in err
    assert [lab["query_id"] for lab in Store(store.path).labels("r")] == ids[:acked]
    assert client.post("/api/undo").status_code in (200, 503)  # undo only marks a row: may fit
    _make_room(store)
    assert client.post("/api/label", json={"query_id": ids[acked], "value": "left"}).status_code == 200


def test_cli_human_run_on_a_read_only_store_is_one_line(tmp_path, monkeypatch, capsys):
    db = tmp_path / "labels.sqlite"
    Store(str(db)).close()  # a store with its schema, read-only from here on
    connect = sqlite3.connect
    monkeypatch.setattr(store_module.sqlite3, "connect",
                        lambda p, **kw: connect(f"file:{p}?mode=ro", uri=True, **kw))
    out = tmp_path / "run"
    rc = main(["train", "--teacher", "human", "--no-progress", "--out", str(out), "--set",
               *[s for s in TINY if not s.startswith("num_seeds")], f"human.db={db}", "human.serve=False"])
    err = capsys.readouterr().err.strip()
    assert rc == 1 and len(err.splitlines()) == 1, err
    assert err.startswith(f"pbrl: could not write the label store ({db}): attempt to write a readonly "
                          "database [SQLITE_READONLY]; kept: every label acknowledged before it")
    monkeypatch.undo()
    assert Store(str(db)).runs() == []  # nothing half-registered
    assert not os.path.exists(out / "checkpoints")  # refused before anything trained


# --- 2. videos on a full device ---------------------------------------------------------------------
@needs_dev_full
def test_a_query_video_on_a_full_disk_is_one_line_and_leaves_no_half_file(tmp_path):
    path = str(tmp_path / "s000_q000_left.webm")
    os.symlink("/dev/full", path + ".part")  # the temporary file's writes hit a full device
    pos = np.linspace(-0.5, 0.5, 20)[:, None] * np.ones(2)
    flat = {"pos": pos, "goal": np.zeros((20, 2))}
    run = types.SimpleNamespace(  # what HumanRun.write_video reads of its run
        program=types.SimpleNamespace(layout=types.SimpleNamespace(unflatten=lambda x: x)),
        env=object(), h=types.SimpleNamespace(width=32, height=32, camera="front", fps=10.0),
        out_dir=str(tmp_path))
    with pytest.raises(RunIOError) as info:
        human_loop.HumanRun.write_video(run, flat, path)
    text = str(info.value)
    assert "\n" not in text and info.value.errno == errno.ENOSPC
    assert text.startswith(f"could not write the query video s000_q000_left.webm ({path}): "
                           "No space left on device [ENOSPC]; kept: no checkpoint yet")
    assert os.listdir(tmp_path) == []  # neither the video nor its temporary file
    video.write_webm(video.segment_frames(object(), flat, 32, 32), path, 10.0)  # room again: it writes
    assert video.read_frames(path).shape == (20, 32, 32, 3)


# --- 3. pbrl render from the newest intact checkpoint -----------------------------------------------
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    c = tiny_config()
    c.checkpoint_every = 1  # checkpoints after chunks 1 and 2
    out = tmp_path_factory.mktemp("trained") / "run"
    pbrl_jax.train(c, out_dir=str(out), progress=False)
    assert sorted(os.listdir(out / "checkpoints")) == ["1", "2"]
    return out


def _gif_frames(path):
    from PIL import Image, ImageSequence

    return np.stack([np.asarray(f.convert("RGB")) for f in ImageSequence.Iterator(Image.open(path))])


def test_render_skips_a_broken_newest_checkpoint_and_refuses_when_none_is_intact(trained, tmp_path, capsys):
    # What a render of checkpoint 1 gives: the run with checkpoint 2 deleted by hand.
    by_hand = tmp_path / "by_hand"
    shutil.copytree(trained, by_hand)
    shutil.rmtree(by_hand / "checkpoints" / "2")
    lines = []
    want_path, want_ret, want_n = render_run(str(by_hand), seed=1, width=32, height=32, say=lines.append)
    assert lines == [f"pbrl: render: checkpoint 1 ({by_hand / 'checkpoints' / '1'})"]
    # The newest checkpoint's metadata cut mid-write: render says it skips it and uses checkpoint 1.
    broken = tmp_path / "broken"
    shutil.copytree(trained, broken)
    (broken / "checkpoints" / "2" / "meta" / "metadata").write_text('{"kind": "train", "rows": [1,')
    rc = main(["render", "--run", str(broken), "--seed", "1", "--width", "32", "--height", "32"])
    captured = capsys.readouterr()
    assert rc == 0
    err = captured.err.strip().splitlines()
    assert len(err) == 2, captured.err
    assert err[0].startswith(f"pbrl: render: skipping checkpoint 2 ({broken / 'checkpoints' / '2'}): ")
    assert err[1] == f"pbrl: render: checkpoint 1 ({broken / 'checkpoints' / '1'}), the newest intact one"
    assert f"ground-truth return {want_ret:.2f}" in captured.out
    np.testing.assert_array_equal(_gif_frames(broken / "seed1.gif"), _gif_frames(want_path))
    assert (broken / "checkpoints" / "2").is_dir()  # a render only reads: nothing moved
    # None intact: a clear refusal, rc 2, no traceback.
    (broken / "checkpoints" / "1" / "meta" / "metadata").write_text("garbage")
    os.remove(broken / "seed1.gif")
    assert main(["render", "--run", str(broken), "--width", "32", "--height", "32"]) == 2
    err = capsys.readouterr().err
    assert f"pbrl: no intact checkpoint in {str(broken / 'checkpoints')!r}: every one failed to read" in err
    assert "Traceback" not in err and not (broken / "seed0.gif").exists()


@needs_dev_full
def test_render_to_a_full_disk_is_one_line(trained, tmp_path, capsys):
    before = sorted(os.listdir(trained))
    gif = tmp_path / "policy.gif"
    os.symlink("/dev/full", gif)  # the GIF's writes hit a full device
    assert main(["render", "--run", str(trained), "--width", "32", "--height", "32", "--out", str(gif)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1] == (f"pbrl: could not write the video policy.gif ({gif}): No space left on device "
                       "[ENOSPC]; kept: the run directory as it was (a render writes only its video)")
    assert err[0] == f"pbrl: render: checkpoint 2 ({trained / 'checkpoints' / '2'})"
    assert len(err) == 2  # no traceback
    assert sorted(os.listdir(trained)) == before
    # An --out that is no GIF (the only format written) is refused before anything is read.
    assert main(["render", "--run", str(trained), "--out", str(tmp_path / "policy.mp4")]) == 2
    assert "--out must name a .gif file" in capsys.readouterr().err


# --- 4. a sweep that describes itself while it runs -------------------------------------------------
GRID = {"reward_model.learning_rate": [3e-4, 1e-3]}


def test_a_sweep_cut_after_its_first_chunk_is_self_describing(tmp_path, monkeypatch):
    c = tiny_config()
    cut, whole = tmp_path / "cut", tmp_path / "whole"
    seen = []
    write_rows = writers.Outputs.write_rows

    def interrupted(self, rows):  # a timeout's SIGINT after the first chunk's rows are written
        seen.append(sorted(os.listdir(cut)))
        write_rows(self, rows)
        raise KeyboardInterrupt

    monkeypatch.setattr(writers.Outputs, "write_rows", interrupted)
    with pytest.raises(KeyboardInterrupt):
        pbrl_jax.sweep(c, seeds=1, grid=GRID, out_dir=str(cut), progress=False)
    monkeypatch.undo()
    # Before the first chunk's rows: what the sweep is, already on disk.
    assert {"config.json", "grid.json", "runs.csv", "info.json"} <= set(seen[0])
    assert "metrics.csv" not in seen[0] and "summary.csv" not in os.listdir(cut)
    info = json.loads((cut / "info.json").read_text())
    assert info["complete"] is False and info["num_runs"] == 2 and info["seeds"] == 1
    loaded = Results.load(str(cut))  # a cut sweep reads back
    assert loaded.grid == GRID and loaded.config["feedback"]["budget"] == c.feedback.budget
    assert loaded.runs.to_dict("records") == [
        {"run": 0, "reward_model.learning_rate": 3e-4, "seed": 0},
        {"run": 1, "reward_model.learning_rate": 1e-3, "seed": 0}]
    assert sorted(loaded.metrics["run"].unique()) == [0, 1] and loaded.metrics["chunk"].max() <= 1
    # An uninterrupted sweep ends with the same config.json and grid.json, and its full info.
    done = pbrl_jax.sweep(c, seeds=1, grid=GRID, out_dir=str(whole), progress=False)
    for name in ("config.json", "grid.json"):
        assert (cut / name).read_bytes() == (whole / name).read_bytes(), name
    end_info = json.loads((whole / "info.json").read_text())
    assert "complete" not in end_info and end_info["num_runs"] == 2 == done.info["num_runs"]
    assert end_info["wall_s"] == done.info["wall_s"]
    assert "random_gt_return" in Results.load(str(whole)).runs.columns  # the end's runs.csv, as before
