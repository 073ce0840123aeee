"""The host loop of a human-feedback run (``pbrl train --teacher human``, one seed, PrefPPO).

The learner (``human.program.HumanPrefPPO``) runs its iterations on device in stretches that end
at each due feedback session and at each evaluation (one compiled ``lax.fori_loop`` with traced
bounds, so any stretch length reuses one program). At a session (before iteration
``first_session + k·session_every`` runs, on the segment pool as the previous iteration left it;
the scripted on-device session sees that iteration's segments as well) the host:

1. checkpoints the state (so a killed trainer re-selects exactly these queries);
2. selects the queries on device (``select``: the config's query method, the budget's prefix);
3. renders each asked pair to two WebM videos and publishes them in the store (one transaction),
   with what a replay and the agreement table need (``query_records``: the segments' identity
   keys, step features and per-step ground-truth rewards; the session's margin);
4. waits until every asked query is answered — or, with ``human.timeout_s`` > 0, until that many
   seconds since the session was published have passed and at least ``human.min_answers`` are
   answered; unanswered and "can't tell" queries are skips, which count against the budget
   (B-Pref's skip);
5. closes the session in the store and feeds its labels to ``record_and_fit`` on device;
6. checkpoints again and trains on.

Labels live only in the store (SQLite, ``store.py``), written by the server — in this process
(``human.serve``, default) or another one (``pbrl label --run DIR``) — so labels given while the
trainer is down are there when ``pbrl train --resume DIR`` reloads the latest checkpoint and
re-selects the session's queries (the same pairs: ``publish_session`` checks). Host code.
"""

from __future__ import annotations

import math
import os
import sys
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from pbrl_jax.config import ConfigError, config_from_dict, hparams_from_config, num_sessions
from pbrl_jax.engine import checkpoint, run_io, run_lock
from pbrl_jax.feedback.session import Labels
from pbrl_jax.human.config import check, core_config, human_block
from pbrl_jax.human.program import Pieces
from pbrl_jax.human.store import SOFT_LABEL, Store, segment_record
from pbrl_jax.learners.prefppo import first_session
from pbrl_jax.report import outputs as plog
from pbrl_jax.report import rows, writers

KIND = "human"  # checkpoint kind
SUBDIR = "human"  # under the run directory: labels.sqlite, videos/


class HumanRun:
    """One human-feedback run: its program and compiled pieces, store, server and loop state;
    with ``feedback.source = "replay"`` its answers come from a recording (``replay.Replayer``)."""

    def __init__(self, config, out_dir: str, env: Any = None, resume: bool = False, progress: bool = True):
        import envs

        check(config)
        self.config, self.h, self.out_dir, self.progress = config, human_block(config), out_dir, progress
        self.outputs = writers.outputs_for(config, "human")  # csv: config.json, metrics.csv, summary.json
        self.outputs.open(out_dir, config, pd.DataFrame({"run": [0], "seed": [0]}))
        self.core = core_config(config)
        self.env = env if env is not None else envs.make(self.core.env)
        pieces = Pieces.of(self.core, self.env, env is None)
        self.program = p = pieces.program
        self.hp = hparams_from_config(self.core)
        self.teacher = config.feedback.source  # "human" or "replay"
        if self.teacher == "replay":
            from pbrl_jax.human.replay import Replayer

            self.replayer = Replayer(self.h, p)
        self.run_id = os.path.basename(os.path.abspath(out_dir))
        self.video_dir = os.path.join(out_dir, SUBDIR, "videos")
        os.makedirs(self.video_dir, exist_ok=True)
        self.db_path = self.h.db or os.path.join(out_dir, SUBDIR, "labels.sqlite")
        self.store = Store(self.db_path)
        self.store.ensure_run(self.run_id, out_dir=os.path.abspath(out_dir),
                              config=plog.to_jsonable(config.to_dict()))
        c = self.core
        self.first, self.every = first_session(c), c.feedback.session_every
        self.num_sessions = num_sessions(c)
        self.num_iterations = p.num_iterations

        self._init, self._evaluate, self._select = pieces.init, pieces.evaluate, pieces.select
        self._fit, self._run = pieces.fit, pieces.run
        self.server = None
        self.t_start = time.time()
        self.rows: list[dict] = []
        self.pending: list[dict] = []  # session metrics since the last evaluation
        self.step = 0  # checkpoint counter
        self._acc: dict[str, tuple[float, float]] = {}  # training metrics' (sum, count) since the last eval
        if resume:
            self._restore()
        else:
            self._fresh()
        # after the restore: orbax lists the steps once, and a resume sets broken ones aside
        self.ckpt = checkpoint.Checkpointer(out_dir, 0, config.get("keep_checkpoints", 2), 1)

    # --- start / restore ---------------------------------------------------------------------
    def _keys(self, seed_key):
        return jax.random.split(jnp.asarray(seed_key), 3)  # init, first evaluation, random baseline

    def _fresh(self) -> None:
        self.seed_key = np.asarray(jax.random.split(jax.random.PRNGKey(self.core.seed), 1)[0])
        key_init, key_eval0, key_random = self._keys(self.seed_key)
        self.ts = self._init(key_init, self.hp)
        rand = jax.device_get(self._evaluate(self.ts, key_random, jnp.bool_(True)))
        self.random = {f"{rows.RANDOM_PREFIX}{k}": float(v) for k, v in rand.items()}
        first = jax.device_get(self._evaluate(self.ts, key_eval0, jnp.bool_(False)))
        self.it, self.session = 0, 0
        self._row(0, {f"{rows.EVAL_PREFIX}{k}": float(v) for k, v in first.items()}, {})

    def _restore(self) -> None:
        for name in checkpoint.clean_tmp(self.out_dir):  # ours: the run directory's lock is held
            print(f"pbrl: resume: removed {name}, a checkpoint that was never finished", file=sys.stderr,
                  flush=True)
        found = checkpoint.newest_intact(self.out_dir)  # a broken newer checkpoint is skipped, said why
        if found is None:
            raise ConfigError(f"no complete checkpoint in {checkpoint.directory(self.out_dir)!r} "
                              "(nothing to resume)")
        step, meta = found["step"], found["meta"]
        for path in checkpoint.set_aside(self.out_dir, [s for s, _ in found["skipped"]]):
            print(f"pbrl: resume: moved the skipped checkpoint to {path}", file=sys.stderr, flush=True)
        if meta.get("kind") != KIND:
            raise ConfigError(f"{self.out_dir!r} holds a {meta.get('kind')!r} checkpoint, not a human run's")
        target = jax.eval_shape(self.program.init, jax.random.PRNGKey(0), self.hp)
        arrays = checkpoint.from_flat({"state": target, "hp": self.hp, "keys": np.zeros(2, np.uint32)},
                                      found["arrays"], f"{step} in {self.out_dir!r}")
        self.ts = jax.tree.map(jnp.asarray, arrays["state"])
        self.hp = jax.tree.map(jnp.asarray, arrays["hp"])
        self.seed_key = arrays["keys"]
        self.it, self.session, self.step = meta["it"], meta["session"], meta["step"]
        self.rows, self.pending, self.random = meta["rows"], meta["pending"], meta["random"]
        self._acc = {k: tuple(v) for k, v in meta["acc"].items()}
        self.t_start = time.time() - meta["wall_s"]

    def save(self) -> None:
        self.step += 1
        self.ckpt.save(self.step, {"state": jax.device_get(self.ts), "hp": jax.device_get(self.hp),
                                   "keys": self.seed_key},
                       {"kind": KIND, "config": plog.to_jsonable(self.config.to_dict()), "it": self.it,
                        "session": self.session, "step": self.step, "rows": self.rows,
                        "pending": self.pending, "acc": self._acc, "random": self.random,
                        "wall_s": time.time() - self.t_start,
                        "grid": {}, "seeds": 1, "num_runs": 1, "jax_version": jax.__version__})
        self.ckpt.wait()  # a session's labels are never ahead of its state

    # --- the loop ----------------------------------------------------------------------------
    def session_iteration(self, k: int) -> int | None:
        return self.first + k * self.every if k < self.num_sessions else None

    def train(self) -> dict:
        c = self.core
        if self.h.serve and self.teacher == "human":  # nobody labels a replay
            self.start_server()
        try:
            while self.it < self.num_iterations:
                due = self.session_iteration(self.session)
                if due == self.it:
                    self.save()  # before select: a resumed run re-selects these queries
                    self.run_session(self.session)
                    self.session += 1
                    self.save()
                    continue
                next_eval = (self.it // c.eval_every + 1) * c.eval_every
                stop = min(next_eval, due) if due is not None else next_eval
                self.ts, acc = self._run(self.ts, self.hp, jnp.int32(self.it), jnp.int32(stop))
                self._accumulate(jax.device_get(acc))
                self.it = stop
                if self.it % c.eval_every == 0:
                    self.evaluate()
                    if (c.get("checkpoint_every", 0) and (self.it // c.eval_every) % c.checkpoint_every == 0):
                        self.save()
            self.save()
        finally:
            self.ckpt.close()
            if self.server is not None:
                self.server.close()
        return self.summary()

    def _accumulate(self, acc) -> None:
        for k, (s, n) in acc.items():
            s0, n0 = self._acc.get(k, (0.0, 0.0))
            self._acc[k] = (s0 + float(s), n0 + float(n))

    def evaluate(self) -> None:
        self.ts, key_eval = self._split_key(self.ts)
        m = jax.device_get(self._evaluate(self.ts, key_eval, jnp.bool_(False)))
        train = {k: (s / n if n else math.nan) for k, (s, n) in self._acc.items()}
        for name in ("reward_loss", "reward_acc", "reward_epochs"):  # the host sessions' fits
            vals = [p[name] for p in self.pending if name in p]
            train[name] = float(np.mean(vals)) if vals else math.nan
        self._acc, self.pending = {}, []
        self._row(self.it // self.core.eval_every, {f"{rows.EVAL_PREFIX}{k}": float(v) for k, v in m.items()},
                  train)
        if self.progress:
            r = self.rows[-1]
            print(f"pbrl human: iteration {self.it}/{self.num_iterations}, labels {r['labels_used']:.0f}, "
                  f"GT return {r['eval_gt_return']:.2f}", file=sys.stderr, flush=True)

    def _split_key(self, ts):
        key, key_eval = jax.random.split(ts.key)
        return ts.replace(key=key), key_eval

    def _row(self, chunk: int, evals: dict, train: dict) -> None:
        self.rows.append({"chunk": chunk, "iteration": self.it, "seed": 0,
                          "wall_s": round(time.time() - self.t_start, 3), **train,
                          "labels_used": float(self.ts.labels_used), "env_steps": float(self.ts.env_steps),
                          **evals})
        self.outputs.write_rows(self.metrics().assign(run=0))

    def metrics(self) -> pd.DataFrame:
        return pd.DataFrame(self.rows)

    # --- a session -----------------------------------------------------------------------------
    def run_session(self, k: int) -> None:
        self.ts, q = self._select(self.ts, jnp.int32(k))
        qh = jax.device_get(q)
        if self.teacher == "replay":
            answers = self.replayer.session(self.store, self.run_id, k, self.query_records(qh, k),
                                            float(qh.margin))
            return self.fit_answers(k, q, answers)
        asked = np.flatnonzero(qh.asked)
        render = np.asarray(jax.device_get(self.ts.render_pool.x))
        published = []
        for pos, query in zip(asked, self.query_records(qh, k), strict=True):
            seg = [int(i) for i in qh.index[pos]]
            names = [f"s{k:03d}_q{pos:03d}_{side}.webm" for side in ("left", "right")]
            for s, name in zip(seg, names, strict=True):
                path = os.path.join(self.video_dir, name)
                if not os.path.isfile(path):
                    self.write_video(render[s], path)
            published.append({**query, "video_left": names[0], "video_right": names[1]})
        ids = (self.store.publish_session(self.run_id, k, published, margin=float(qh.margin))
               if len(asked) else [])
        if self.progress and len(asked):
            where = self.server.url if self.server is not None else f"pbrl label --run {self.out_dir}"
            print(f"pbrl human: session {k}: {len(asked)} queries waiting at {where}", file=sys.stderr,
                  flush=True)
        self.fit_answers(k, q, self.wait(k, ids))

    def query_records(self, qh, k: int) -> list[dict]:
        """The store's rows (without videos) of session ``k``'s asked queries ``qh`` (host
        ``Queries``): pool indices, metadata, and ``store.segment_record`` of the teacher's H core
        steps — identity keys, step features, ground-truth per-step rewards (never shown)."""
        fb = self.program.fb
        core = np.asarray(qh.pairs)[:, :, fb.context:fb.context + fb.horizon]  # [Q, 2, H, d]
        gt = np.asarray(qh.gt)  # [Q, 2, H]
        out = []
        for pos in np.flatnonzero(qh.asked):
            seg = [int(i) for i in qh.index[pos]]
            out.append({"seg_left": seg[0], "seg_right": seg[1], **segment_record(core[pos], gt[pos]),
                        "meta": {"iteration": self.it, "session": k, "gt_return": gt[pos].sum(-1).tolist()}})
        return out

    def fit_answers(self, k: int, q, answers: list[str | None]) -> None:
        """Feed session ``k``'s answers (one per asked query, in order; None or "skip": a skip)
        to the compiled ``record_and_fit``."""
        asked_mask = np.asarray(jax.device_get(q.asked))
        asked = np.flatnonzero(asked_mask)
        y = np.zeros(asked_mask.shape, np.float32)
        labelled = np.zeros(asked_mask.shape, bool)
        for pos, value in zip(asked, answers, strict=True):
            if value in SOFT_LABEL:
                y[pos], labelled[pos] = SOFT_LABEL[value], True
        self.ts, m = self._fit(self.ts, self.hp, q, Labels(y=jnp.asarray(y), labelled=jnp.asarray(labelled)),
                               jnp.int32(k))
        self.pending.append({name: float(v) for name, v in jax.device_get(m).items()})

    def wait(self, k: int, ids: list[int]) -> list[str | None]:
        """Block until session ``k`` may end; close it; its answers in query order (None: none)."""
        if not ids:
            return []
        h = self.h
        while True:
            qs = self.store.queries(self.run_id, k)
            answers = [q["value"] for q in qs]
            answered = sum(a is not None for a in answers)
            sess = self.store.session(self.run_id, k)
            if answered == len(ids) or sess["status"] == "closed":
                break
            if h.timeout_s > 0 and time.time() - sess["created"] >= h.timeout_s \
                    and answered >= min(h.min_answers, len(ids)):
                break
            time.sleep(h.poll_s)
        self.store.close_session(self.run_id, k)
        return [q["value"] for q in self.store.queries(self.run_id, k)]  # final: closed, frozen

    def write_video(self, flat_states: np.ndarray, path: str) -> None:
        from pbrl_jax.human.video import segment_frames, write_webm

        states = self.program.layout.unflatten(flat_states)
        frames = segment_frames(self.env, states, self.h.width, self.h.height, self.h.camera)
        with run_io.writing(f"the query video {os.path.basename(path)}", path, self.out_dir):
            write_webm(frames, path, self.h.fps)  # a failure: RunIOError, the session not published

    # --- server and summary ------------------------------------------------------------------------
    def start_server(self) -> None:
        from pbrl_jax.human.server import Server, make_app, task_goal

        app = make_app(self.store, self.run_id, self.video_dir, os.path.join(self.out_dir, "metrics.csv"),
                       token=self.h.token or None, random_return=self.random.get("random_gt_return"),
                       goal=task_goal(self.env))
        self.server = Server(app, self.h.host, self.h.port)
        url = self.server.announce("pbrl human", self.h.token)
        path = os.path.join(self.out_dir, SUBDIR, "url.txt")
        with run_io.writing("url.txt", path, self.out_dir), open(path, "w") as f:
            f.write(url + "\n")

    def summary(self) -> dict:
        df = self.metrics()
        labels = self.store.labels(self.run_id)
        counts = {v: sum(lab["value"] == v for lab in labels) for v in ("left", "right", "equal", "skip")}
        final = df.iloc[[-1]]
        out = {"env": self.core.env if isinstance(self.core.env, str) else type(self.env).__name__,
               "learner": self.core.learner, "reward_source": "learned", "teacher": self.teacher,
               "num_seeds": 1, "env_steps": int(final["env_steps"].iloc[0]),
               "labels_used": float(final["labels_used"].iloc[0]), "label_budget": self.core.feedback.budget,
               **rows.final_summary(df.assign(run=0), self.random),
               "human_labels": counts, "human_db": os.path.abspath(self.db_path), "human_run_id": self.run_id,
               "wall_s": round(time.time() - self.t_start, 2), "jax_version": jax.__version__,
               **self.summary_extra()}
        self.outputs.close(out)
        return out

    def summary_extra(self) -> dict:
        """More summary.json fields (a replay's)."""
        if self.teacher != "replay":
            return {}
        return self.replayer.summary(self.store, self.run_id, self.session)


def train_human(config, out_dir: str | None = None, env: Any = None, progress: bool = True,
                resume: str | None = None):
    """``pbrl train --teacher human``: train one PrefPPO run on a person's labels (see the module
    docstring); with ``feedback.source = "replay"``, on a recorded run's (``human.replay``). With
    ``resume`` (a run directory), continue from its latest checkpoint; a given config may change
    only the ``human`` block and host fields. Returns ``api.RunResult``. Holds the run directory's
    lock (``run_lock``; ``pbrl label`` beside it takes none)."""
    if resume is not None:  # locked before its checkpoints are read
        with run_lock.hold(checkpoint.run_directory(resume)):
            return _train_human(config, out_dir, env, progress, resume)
    return _train_human(config, out_dir, env, progress, resume)


def _train_human(config, out_dir, env, progress, resume):
    from pbrl_jax.engine.run_result import RunResult, default_out_dir

    if resume is not None:
        meta = checkpoint.read_meta(resume)
        if meta.get("kind") != KIND:
            raise ConfigError(f"{resume!r} holds a {meta.get('kind')!r} checkpoint, not a human run's")
        saved = config_from_dict(meta["config"])
        if config is not None:
            from pbrl_jax.engine.restore import config_differences

            diffs = config_differences(core_config(config), core_config(saved))
            if diffs:
                raise ConfigError(f"cannot resume {resume!r}: the config differs:\n  - "
                                  + "\n  - ".join(diffs))
            if config.get("human") is not None:
                saved.human = config.human
            if "outputs" in config:  # a host field: may change on resume
                saved.outputs = config.outputs
        config, out_dir = saved, checkpoint.run_directory(resume)
    check(config)  # before anything is written
    out_dir = out_dir or config.get("out") or default_out_dir(config)
    with run_lock.hold(out_dir):
        with run_io.writing("the run directory", out_dir, out_dir):
            os.makedirs(os.path.join(out_dir, SUBDIR), exist_ok=True)
        run = HumanRun(config, out_dir, env=env, resume=resume is not None, progress=progress)
        summary = run.train()
    return RunResult(out_dir=out_dir, summary=summary, metrics=run.metrics(), state=run.ts)


def serve_run(run_dir: str, host: str | None = None, port: int | None = None, token: str | None = None,
              block: bool = True, no_token: bool = False):
    """Serve the labelling page of the human run in ``run_dir`` (``pbrl label``), from its
    ``config.json`` and store; the trainer need not be running. ``host`` / ``port`` / ``token``:
    None takes the run's ``human.*``; an empty ``token`` is refused — serving without the run's
    token takes ``no_token=True`` (and loopback: ``net.check_bind``). ``block``: until interrupted
    (else the ``Server`` is returned)."""
    import json

    from pbrl_jax.human import net
    from pbrl_jax.human.server import Server, make_app, task_goal

    if token is not None and not token.strip():
        raise ConfigError("an empty token: to serve without the run's token, say so (pbrl label --no-token; "
                          "serve_run(no_token=True))")
    if no_token and token is not None:
        raise ConfigError("a token and no_token (--token and --no-token) exclude each other")
    path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(path):
        raise ConfigError(f"{run_dir!r} has no config.json: not a run directory")
    with open(path) as f:
        config = config_from_dict(json.load(f))
    h = human_block(config)
    db = h.db or os.path.join(run_dir, SUBDIR, "labels.sqlite")
    if not os.path.isfile(db):
        raise ConfigError(f"{db!r} does not exist: start the run with pbrl train --teacher human first")
    token = None if no_token else (h.token if token is None else token) or None
    host = h.host if host is None else host
    net.check_bind(host, token)  # before opening anything
    run_id = os.path.basename(os.path.abspath(run_dir))
    app = make_app(Store(db), run_id, os.path.join(run_dir, SUBDIR, "videos"),
                   os.path.join(run_dir, "metrics.csv"), token=token, goal=task_goal(config.env))
    server = Server(app, host, h.port if port is None else port)
    server.announce("pbrl label", token)
    if not block:
        return server
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        server.close()
    return server
