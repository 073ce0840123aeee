"""The labelling web page of a human-feedback run (Flask; plain HTML/JS, no build step).

``make_app(store, run_id, video_dir, ...)`` serves one run's open session:

- ``GET /`` — the page: the query's two videos side by side, played in sync; buttons and keys
  ←/1 left, →/2 right, ↑/3/= equal, ↓/0/S can't tell, U/Backspace undo the last answer of the
  session; the session's progress; the run's learning curve so far (``/curve.svg``).
- ``GET /api/state`` — JSON: the open session, its progress and the next unanswered query (its
  id and video URLs only: nothing the learner or the ground truth knows about it).
- ``POST /api/label`` — JSON ``{"query_id": int, "value": "left"|"right"|"equal"|"skip",
  "response_s": number ≥ 0 (optional), "labeller": str (optional)}``; committed to the store
  before the reply. The same label again: 200 with ``"new": false`` (idempotent retry).
- ``POST /api/undo`` — undo the newest label of the open session.
- ``GET /video/<query id>/<left|right>``, ``GET /curve.svg``.

Bad input gets a 4xx JSON ``{"error": message}`` and changes nothing: 400 malformed body or a
value outside ``store.VALUES``, 404 unknown query, 409 a different second label or a closed
session (or nothing to undo), 401 / 403 a missing / wrong token. With ``token`` set, every
request must carry it (``Authorization: Bearer <token>``, header ``X-Token`` or ``?token=``; the
page passes on the one in its own URL). ``serve`` binds 127.0.0.1 unless told otherwise.
"""

from __future__ import annotations

import csv
import hmac
import html
import math
import os
import threading

from flask import Flask, Response, jsonify, request, send_file

from pbrl_jax.human.store import VALUES, Store, StoreError

SIDES = ("left", "right")


def make_app(store: Store, run_id: str, video_dir: str, metrics_path: str | None = None,
             token: str | None = None, random_return: float | None = None) -> Flask:
    """The Flask app serving run ``run_id`` of ``store``; videos are files under ``video_dir``
    (the store holds their paths relative to it); ``metrics_path``: the run's metrics.csv (the
    curve); ``random_return``: the random policy's return, drawn as a line on the curve."""
    app = Flask("pbrl_jax.human")
    video_dir = os.path.abspath(video_dir)

    def error(status: int, message: str):
        return jsonify({"error": message}), status

    @app.before_request
    def check_token():
        if not token:
            return None
        auth = request.headers.get("Authorization", "")
        given = (auth.removeprefix("Bearer ").strip() if auth.startswith("Bearer ") else None) \
            or request.headers.get("X-Token") or request.args.get("token")
        if not given:
            return error(401, "this server needs its token (Authorization: Bearer <token> or ?token=)")
        if not hmac.compare_digest(given.encode(), token.encode()):
            return error(403, "wrong token")
        return None

    @app.get("/")
    def page():
        return Response(PAGE.replace("{{RUN}}", html.escape(run_id)), mimetype="text/html")

    @app.get("/api/state")
    def state():
        session = store.open_session(run_id)
        if session is None:
            return jsonify({"run": run_id, "session": None, "answered": 0, "total": 0, "query": None})
        qs = store.queries(run_id, session)
        answered = sum(q["value"] is not None for q in qs)
        nxt = next((q for q in qs if q["value"] is None), None)
        query = None if nxt is None else {
            "id": nxt["id"], "position": nxt["position"],
            **{side: f"/video/{nxt['id']}/{side}" for side in SIDES}}
        return jsonify({"run": run_id, "session": session, "answered": answered, "total": len(qs),
                        "query": query, "values": list(VALUES)})

    @app.post("/api/label")
    def label():
        body = request.get_json(silent=True)
        if not isinstance(body, dict):
            return error(400, "the body must be a JSON object {query_id, value[, response_s, labeller]}")
        qid, value = body.get("query_id"), body.get("value")
        if not isinstance(qid, int) or isinstance(qid, bool):
            return error(400, f"query_id must be an integer, got {qid!r}")
        if value not in VALUES:
            return error(400, f"value must be one of {list(VALUES)}, got {value!r}")
        response_s = body.get("response_s")
        number = isinstance(response_s, (int, float)) and not isinstance(response_s, bool)
        if response_s is not None and (not number or not math.isfinite(response_s) or response_s < 0):
            return error(400, f"response_s must be a number ≥ 0, got {response_s!r}")
        labeller = body.get("labeller", "")
        if not isinstance(labeller, str) or len(labeller) > 200:
            return error(400, "labeller must be a string of at most 200 characters")
        q = store.query(qid)
        if q is None or q["run_id"] != run_id:
            return error(404, f"unknown query id {qid}")
        try:
            row, new = store.add_label(qid, value, labeller=labeller, response_s=response_s)
        except StoreError as e:  # LabelConflict (a different second label) or a closed session
            return error(409, str(e))
        return jsonify({"ok": True, "new": new, "label": {k: row[k] for k in ("id", "query_id", "value")}})

    @app.post("/api/undo")
    def undo():
        body = request.get_json(silent=True) if request.data else {}
        if not isinstance(body, dict):
            return error(400, "the body must be empty or a JSON object")
        session = store.open_session(run_id)
        if session is None:
            return error(409, "no open session: nothing to undo")
        try:
            row = store.undo_last(run_id, session)
        except StoreError as e:
            return error(409, str(e))
        if row is None:
            return error(409, f"session {session} has no label to undo")
        return jsonify({"ok": True, "undone": {k: row[k] for k in ("id", "query_id", "value")}})

    @app.get("/video/<int:qid>/<side>")
    def video(qid: int, side: str):
        q = store.query(qid)
        if q is None or q["run_id"] != run_id or side not in SIDES:
            return error(404, f"no video {side!r} of query {qid}")
        path = os.path.abspath(os.path.join(video_dir, q[f"video_{side}"] or ""))
        if not path.startswith(video_dir + os.sep) or not os.path.isfile(path):
            return error(404, f"the video of query {qid} ({side}) is missing")
        return send_file(path, mimetype="video/webm" if path.endswith(".webm") else None)

    @app.get("/curve.svg")
    def curve():
        return Response(curve_svg(read_curve(metrics_path), random_return), mimetype="image/svg+xml")

    return app


def read_curve(metrics_path: str | None) -> list[tuple[float, float]]:
    """(env steps, ground-truth return) of every evaluation in metrics.csv so far."""
    if not metrics_path or not os.path.isfile(metrics_path):
        return []
    with open(metrics_path, newline="") as f:
        out = []
        for row in csv.DictReader(f):
            try:
                out.append((float(row["env_steps"]), float(row["eval_gt_return"])))
            except (KeyError, ValueError):
                continue
        return [p for p in out if all(map(math.isfinite, p))]


def curve_svg(points: list[tuple[float, float]], random_return: float | None = None,
              width: int = 320, height: int = 160) -> str:
    """A small SVG line plot of the learning curve (ground-truth return vs env steps)."""
    pad_l, pad_r, pad_t, pad_b = 42, 8, 18, 22
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'font-family="sans-serif" font-size="10">'
            f'<text x="{pad_l}" y="12">ground-truth return (evaluation)</text>')
    if not points:
        return head + f'<text x="{pad_l}" y="{height // 2}">no evaluation yet</text></svg>'
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    ylist = ys + ([random_return] if random_return is not None else [])
    x0, x1 = min(xs), max(max(xs), min(xs) + 1)
    y0, y1 = min(ylist), max(ylist)
    y0, y1 = (y0 - 1, y1 + 1) if y1 - y0 < 1e-9 else (y0, y1)
    px = lambda x: pad_l + (x - x0) / (x1 - x0) * (width - pad_l - pad_r)
    py = lambda y: pad_t + (y1 - y) / (y1 - y0) * (height - pad_t - pad_b)
    parts = [head,
             f'<rect x="{pad_l}" y="{pad_t}" width="{width - pad_l - pad_r}" '
             f'height="{height - pad_t - pad_b}" fill="none" stroke="#999"/>',
             f'<text x="2" y="{pad_t + 8}">{y1:.3g}</text><text x="2" y="{height - pad_b}">{y0:.3g}</text>',
             f'<text x="{pad_l}" y="{height - 6}">0</text>'
             f'<text x="{width - pad_r - 60}" y="{height - 6}">{x1:,.0f} steps</text>']
    if random_return is not None:
        parts.append(f'<line x1="{pad_l}" x2="{width - pad_r}" y1="{py(random_return):.1f}" '
                     f'y2="{py(random_return):.1f}" stroke="#c33" stroke-dasharray="4 3"/>'
                     f'<text x="{width - pad_r - 40}" y="{py(random_return) - 3:.1f}" '
                     'fill="#c33">random</text>')
    line = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in points)
    parts.append(f'<polyline points="{line}" fill="none" stroke="#2a6" stroke-width="2"/>')
    parts += [f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="2.5" fill="#2a6"/>' for x, y in points]
    return "".join(parts) + "</svg>"


class Server:
    """``app`` served by werkzeug in a daemon thread (``threaded``: one thread per request) on
    ``host:port`` (port 0: any free one; ``url`` says which)."""

    def __init__(self, app: Flask, host: str = "127.0.0.1", port: int = 0):
        from werkzeug.serving import make_server

        self._server = make_server(host, port, app, threaded=True)
        self.host, self.port = host, self._server.server_port
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True,
                                        name="pbrl-label-server")
        self._thread.start()

    @property
    def url(self) -> str:
        host = "127.0.0.1" if self.host in ("0.0.0.0", "") else self.host
        return f"http://{host}:{self.port}/"

    def close(self) -> None:
        self._server.shutdown()
        self._thread.join(timeout=5)


# The page: plain HTML/JS next to this module (package data), no build step.
PAGE = open(os.path.join(os.path.dirname(__file__), "page.html"), encoding="utf-8").read()
