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

The page heads the videos with the task's goal (``goal``: ``task_goal(env)``, the env class's
``GOAL``, else ``GENERIC_GOAL``), so the labeller knows what "better" means.

Bad input gets a 4xx JSON ``{"error": message}`` and changes nothing — on every route, unknown
routes and methods included (no client input gets a 500): 400 malformed body (not JSON, nested
too deeply, a string that is not valid Unicode), a value outside ``store.VALUES`` or a number out
of range, 404 unknown query (also any id beyond SQLite's 64-bit integers), 409 a different second
label or a closed session (or nothing to undo), 401 / 403 a missing / wrong token, 413 a body over
``MAX_BODY`` bytes, 400 a ``Host`` header the server is not bound to (``net.allowed_hosts``: DNS
rebinding). With ``token`` set, every request must carry it (``Authorization: Bearer <token>``,
header ``X-Token`` or ``?token=``; the page passes on the one in its own URL). ``Server`` binds
127.0.0.1 unless told otherwise, and refuses a bind beyond loopback for an app without a token
(``net.check_bind``). A label or undo the disk refuses (the store's ``RunIOError``: full,
read-only) gets 503 JSON with that one line, printed on stderr as well; nothing was recorded
(the page shows the error; the answer can be given again once there is room).
"""

from __future__ import annotations

import csv
import hmac
import html
import math
import os
import sys
import threading
import urllib.parse

from flask import Flask, Response, jsonify, request, send_file
from werkzeug.exceptions import HTTPException, RequestEntityTooLarge

from pbrl_jax.engine.run_io import RunIOError
from pbrl_jax.human import net
from pbrl_jax.human.store import VALUES, Store, StoreError

SIDES = ("left", "right")
MAX_BODY = 64 * 1024  # bytes of a request body (a label is under 200)
SQLITE_INT = (-(2**63), 2**63 - 1)  # the ids SQLite can hold
GENERIC_GOAL = "Do this environment's task (it names no goal of its own: judge by what the task asks)."
HOSTS_KEY = "PBRL_ALLOWED_HOSTS"  # app.config: the Host headers answered (Server sets it)


def task_goal(env) -> str:
    """The one-line goal shown on the page: ``GOAL`` of ``env`` (an env, its class, or a
    registered env name), else ``GENERIC_GOAL``."""
    if isinstance(env, str):
        try:
            import envs

            env = envs.env_class(env)
        except (ImportError, ValueError):
            return GENERIC_GOAL
    goal = getattr(env, "GOAL", None)
    return goal.strip() if isinstance(goal, str) and goal.strip() else GENERIC_GOAL


def _json_body():
    """The request's JSON body, or None if it is not JSON (malformed, nested too deeply, …)."""
    try:
        return request.get_json(silent=True)
    except RecursionError:
        return None


def _valid_text(s: str) -> bool:
    try:
        s.encode("utf-8")  # a lone surrogate ("\ud800" in JSON) is no Unicode SQLite can store
    except UnicodeEncodeError:
        return False
    return True


def make_app(store: Store, run_id: str, video_dir: str, metrics_path: str | None = None,
             token: str | None = None, random_return: float | None = None,
             goal: str | None = None) -> Flask:
    """The Flask app serving run ``run_id`` of ``store``; videos are files under ``video_dir``
    (the store holds their paths relative to it); ``metrics_path``: the run's metrics.csv (the
    curve); ``random_return``: the random policy's return, drawn as a line on the curve;
    ``goal``: the task's one-line goal (default ``GENERIC_GOAL``)."""
    app = Flask("pbrl_jax.human")
    app.config["MAX_CONTENT_LENGTH"] = MAX_BODY
    app.config["PBRL_TOKEN_SET"] = bool(token)
    app.config[HOSTS_KEY] = None  # until a Server binds it: loopback names on any port
    video_dir = os.path.abspath(video_dir)
    page_html = PAGE.replace("{{RUN}}", html.escape(run_id)).replace(
        "{{GOAL}}", html.escape(goal.strip() if goal and goal.strip() else GENERIC_GOAL))

    def error(status: int, message: str):
        return jsonify({"error": message}), status

    @app.errorhandler(HTTPException)
    def http_error(e: HTTPException):
        if isinstance(e, RequestEntityTooLarge):
            return error(413, f"the request body is over {MAX_BODY} bytes")
        return error(e.code or 500, f"{e.name}: {e.description}")

    @app.errorhandler(RunIOError)
    def io_error(e: RunIOError):  # the disk refused the store's write: nothing was recorded
        print(f"pbrl label server: {e}", file=sys.stderr, flush=True)
        return error(503, f"{e}: nothing was recorded, answer again once the disk has room")

    @app.errorhandler(Exception)
    def internal_error(e: Exception):  # a bug, never a client's input: still JSON
        app.logger.exception("labelling server error")
        return error(500, f"internal error ({type(e).__name__})")

    @app.before_request
    def check_host():
        if not net.host_allowed(request.headers.get("Host"), app.config[HOSTS_KEY]):
            return error(400, f"Host {request.headers.get('Host', '')!r} is not a name this server is "
                              "bound to (open the URL it printed)")
        return None

    @app.before_request
    def check_size():
        if request.content_length is not None and request.content_length > MAX_BODY:
            return error(413, f"the request body is over {MAX_BODY} bytes")
        return None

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
        return Response(page_html, mimetype="text/html")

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
        body = _json_body()
        if not isinstance(body, dict):
            return error(400, "the body must be a JSON object {query_id, value[, response_s, labeller]}")
        qid, value = body.get("query_id"), body.get("value")
        if not isinstance(qid, int) or isinstance(qid, bool):
            return error(400, f"query_id must be an integer, got {_short(qid)}")
        if value not in VALUES:
            return error(400, f"value must be one of {list(VALUES)}, got {_short(value)}")
        response_s = body.get("response_s")
        if response_s is not None:
            number = isinstance(response_s, (int, float)) and not isinstance(response_s, bool)
            try:
                response_s = float(response_s) if number else math.nan
            except OverflowError:  # an integer beyond float (10**400)
                response_s = math.inf
            if not math.isfinite(response_s) or response_s < 0:
                return error(400, f"response_s must be a finite number ≥ 0, got {_short(body['response_s'])}")
        labeller = body.get("labeller", "")
        if not isinstance(labeller, str) or len(labeller) > 200 or not _valid_text(labeller):
            return error(400, "labeller must be a string of at most 200 characters")
        if not SQLITE_INT[0] <= qid <= SQLITE_INT[1]:
            return error(404, f"unknown query id {_short(qid)}")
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
        body = _json_body() if request.data else {}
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
        q = store.query(qid) if qid <= SQLITE_INT[1] else None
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


def _short(v, limit: int = 60) -> str:
    """``repr(v)``, cut to ``limit`` characters (a 10**400 must not fill the answer)."""
    try:
        r = repr(v)
    except ValueError:  # an int too long for str()
        return f"an integer of about {int(v.bit_length() * 0.30103)} digits"
    return r if len(r) <= limit else r[:limit] + "…"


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


def _num(v: float) -> str:
    """An axis value, short: 3 or 4 significant digits, thousands grouped, k / M beyond 10⁴."""
    if abs(v) >= 1e7:
        return f"{v / 1e6:.4g}M"
    if abs(v) >= 1e4:
        return f"{v / 1e3:.4g}k"
    return f"{v:,.4g}"


def _steps(n: float) -> str:
    return f"{n:,.0f} env step" + ("" if round(n) == 1 else "s")


def curve_svg(points: list[tuple[float, float]], random_return: float | None = None,
              width: int = 320, height: int = 160) -> str:
    """A small SVG line plot of the learning curve (ground-truth return vs env steps): the axes'
    ends labelled with the data's own range (one evaluation: its point in the middle)."""
    pad_l, pad_r, pad_t, pad_b = 42, 8, 18, 22
    head = (f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
            f'font-family="sans-serif" font-size="10">'
            f'<text x="{pad_l}" y="12">ground-truth return (evaluation)</text>')
    if not points:
        return head + f'<text x="{pad_l}" y="{height // 2}">no evaluation yet</text></svg>'
    xs, ys = [p[0] for p in points], [p[1] for p in points]
    ylist = ys + ([random_return] if random_return is not None else [])
    x0, x1 = min(xs), max(xs)
    y0, y1 = min(ylist), max(ylist)
    y0, y1 = (y0 - 1, y1 + 1) if y1 - y0 < 1e-9 else (y0, y1)
    right = width - pad_r
    if x1 > x0:
        px = lambda x: pad_l + (x - x0) / (x1 - x0) * (right - pad_l)
        xlabels = (f'<text x="{pad_l}" y="{height - 6}">{x0:,.0f}</text>'
                   f'<text x="{right}" y="{height - 6}" text-anchor="end">{_steps(x1)}</text>')
    else:  # one evaluation (or all at one step): no x scale
        px = lambda x: (pad_l + right) / 2
        xlabels = f'<text x="{px(x0)}" y="{height - 6}" text-anchor="middle">{_steps(x0)}</text>'
    py = lambda y: pad_t + (y1 - y) / (y1 - y0) * (height - pad_t - pad_b)
    parts = [head,
             f'<rect x="{pad_l}" y="{pad_t}" width="{right - pad_l}" '
             f'height="{height - pad_t - pad_b}" fill="none" stroke="#999"/>',
             f'<text x="{pad_l - 3}" y="{pad_t + 8}" text-anchor="end">{_num(y1)}</text>'
             f'<text x="{pad_l - 3}" y="{height - pad_b}" text-anchor="end">{_num(y0)}</text>',
             xlabels]
    if random_return is not None:
        yr = py(random_return)
        ytext = yr - 3 if yr - pad_t >= 12 else yr + 11  # below the line when it is the frame's top
        parts.append(f'<line x1="{pad_l}" x2="{right}" y1="{yr:.1f}" y2="{yr:.1f}" stroke="#c33" '
                     f'stroke-dasharray="4 3"/><text x="{right - 3}" y="{ytext:.1f}" text-anchor="end" '
                     'fill="#c33">random</text>')
    line = " ".join(f"{px(x):.1f},{py(y):.1f}" for x, y in points)
    parts.append(f'<polyline points="{line}" fill="none" stroke="#2a6" stroke-width="2"/>')
    parts += [f'<circle cx="{px(x):.1f}" cy="{py(y):.1f}" r="2.5" fill="#2a6"/>' for x, y in points]
    return "".join(parts) + "</svg>"


class Server:
    """``app`` served by werkzeug in a daemon thread (``threaded``: one thread per request) on
    ``host:port`` (port 0: any free one; ``url`` says which). A bind beyond loopback needs an app
    made with a token (``net.check_bind``: ``BindRefused`` otherwise; ``warning`` says what to
    tell the user when it is allowed); the app then answers only the ``Host`` names of this bind
    (``net.allowed_hosts``)."""

    def __init__(self, app: Flask, host: str = "127.0.0.1", port: int = 0):
        from werkzeug.serving import make_server

        self.warning = net.check_bind(host, app.config.get("PBRL_TOKEN_SET", False))
        self._server = make_server(host, port, app, threaded=True)
        self.host, self.port = host, self._server.server_port
        app.config[HOSTS_KEY] = net.allowed_hosts(host, self.port)
        self._thread = threading.Thread(target=self._server.serve_forever, daemon=True,
                                        name="pbrl-label-server")
        self._thread.start()

    @property
    def url(self) -> str:
        """The page's URL as served: the bound address (a wildcard bind: this machine's name)."""
        return f"http://{net.url_host(self.host)}:{self.port}/"

    def announce(self, prefix: str, token: str | None = None) -> str:
        """Print (stderr) the page's URL (with ``?token=``) and the bind's warning, if any;
        returns the URL."""
        url = self.url + (f"?token={urllib.parse.quote(token, safe='')}" if token else "")
        if self.warning:
            print(f"{prefix}: {self.warning}", file=sys.stderr, flush=True)
        print(f"{prefix}: label at {url}", file=sys.stderr, flush=True)
        return url

    def close(self) -> None:
        self._server.shutdown()
        self._thread.join(timeout=5)


# The page: plain HTML/JS next to this module (package data), no build step.
PAGE = open(os.path.join(os.path.dirname(__file__), "page.html"), encoding="utf-8").read()
