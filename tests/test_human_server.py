"""The labelling server (Flask test client): the page, state, labels committed to the store, undo,
the learning curve, and every kind of bad input answered 4xx with a message, changing nothing."""

import pytest

from pbrl_jax.human.server import curve_svg, make_app, read_curve
from pbrl_jax.human.store import Store


@pytest.fixture
def setup(tmp_path):
    store = Store(str(tmp_path / "labels.sqlite"))
    store.ensure_run("run1")
    videos = tmp_path / "videos"
    videos.mkdir()
    qs = []
    for i in range(3):
        for side in "ab":
            (videos / f"q{i}{side}.webm").write_bytes(b"\x1aE\xdf\xa3 fake webm " + bytes([i]))
        qs.append({"seg_left": i, "seg_right": i + 10, "video_left": f"q{i}a.webm",
                   "video_right": f"q{i}b.webm", "meta": {"gt_return": [0.0, 1.0]}})
    ids = store.publish_session("run1", 0, qs)
    metrics = tmp_path / "metrics.csv"
    metrics.write_text("seed,chunk,env_steps,eval_gt_return\n0,0,0,-30.5\n0,1,640,-20.0\n0,2,1280,-12.25\n")
    return store, ids, str(videos), str(metrics)


def _client(setup, token=None):
    store, ids, videos, metrics = setup
    return make_app(store, "run1", videos, metrics, token=token, random_return=-28.0).test_client()


def test_page_state_label_undo_and_curve(setup):
    store, ids, _, _ = setup
    c = _client(setup)
    page = c.get("/")
    assert page.status_code == 200 and b"<video id=\"left\"" in page.data and b"run1" in page.data
    s = c.get("/api/state").get_json()
    assert s["session"] == 0 and s["answered"] == 0 and s["total"] == 3
    assert s["query"] == {"id": ids[0], "position": 0, "left": f"/video/{ids[0]}/left",
                          "right": f"/video/{ids[0]}/right"}  # no segment or ground-truth data
    v = c.get(s["query"]["left"])
    assert v.status_code == 200 and v.data.endswith(b"fake webm \x00")
    assert c.get(f"/video/{ids[2]}/right").data.endswith(b"\x02")
    r = c.post("/api/label", json={"query_id": ids[0], "value": "right", "response_s": 2.5, "labeller": "me"})
    assert r.status_code == 200 and r.get_json()["new"] is True
    row = store.query(ids[0])  # committed before the reply
    assert (row["value"], row["labeller"], row["response_s"]) == ("right", "me", 2.5)
    s = c.get("/api/state").get_json()
    assert s["answered"] == 1 and s["query"]["id"] == ids[1]
    assert c.post("/api/label", json={"query_id": ids[1], "value": "skip"}).status_code == 200
    u = c.post("/api/undo", json={})
    assert u.status_code == 200 and u.get_json()["undone"]["query_id"] == ids[1]
    assert store.query(ids[1])["value"] is None
    assert c.get("/api/state").get_json()["query"]["id"] == ids[1]
    svg = c.get("/curve.svg")
    assert svg.status_code == 200 and svg.mimetype == "image/svg+xml"
    assert svg.data.count(b"<circle") == 3 and b"random" in svg.data
    store.close_session("run1", 0)
    assert c.get("/api/state").get_json()["session"] is None


def test_bad_input_is_refused_and_changes_nothing(setup):
    store, ids, _, _ = setup
    c = _client(setup)
    assert c.post("/api/label", json={"query_id": ids[0], "value": "left"}).status_code == 200
    before = store.labels(live_only=False)
    cases = [
        ({"query_id": 99_999, "value": "left"}, 404, "unknown query"),
        ({"query_id": ids[1], "value": "up"}, 400, "value must be one of"),
        ({"query_id": ids[1], "value": 1}, 400, "value must be one of"),
        ({"query_id": "x", "value": "left"}, 400, "query_id must be an integer"),
        ({"query_id": True, "value": "left"}, 400, "query_id must be an integer"),
        ({"value": "left"}, 400, "query_id must be an integer"),
        ({"query_id": ids[1], "value": "left", "response_s": -2}, 400, "response_s"),
        ({"query_id": ids[1], "value": "left", "response_s": "slow"}, 400, "response_s"),
        ({"query_id": ids[1], "value": "left", "labeller": 7}, 400, "labeller"),
        ({"query_id": ids[0], "value": "right"}, 409, "already answered"),  # a different second label
        ([1, 2], 400, "JSON object"),
    ]
    for body, status, message in cases:
        r = c.post("/api/label", json=body)
        assert r.status_code == status, (body, r.get_json())
        assert message in r.get_json()["error"], (body, r.get_json())
    for raw in (b"{not json", b"", b"null"):
        r = c.post("/api/label", data=raw, content_type="application/json")
        assert r.status_code == 400 and "JSON object" in r.get_json()["error"]
    assert c.get("/video/99999/left").status_code == 404
    assert c.get(f"/video/{ids[0]}/middle").status_code == 404
    assert store.labels(live_only=False) == before  # nothing changed
    again = c.post("/api/label", json={"query_id": ids[0], "value": "left"})  # idempotent retry
    assert again.status_code == 200 and again.get_json()["new"] is False
    assert store.labels(live_only=False) == before
    store.close_session("run1", 0)
    r = c.post("/api/label", json={"query_id": ids[1], "value": "left"})
    assert r.status_code == 409 and "closed" in r.get_json()["error"]
    assert c.post("/api/undo", json={}).status_code == 409
    assert store.labels(live_only=False) == before


def test_token_is_required_on_every_request(setup):
    store, ids, _, _ = setup
    c = _client(setup, token="s3cret")
    for path in ("/", "/api/state", f"/video/{ids[0]}/left", "/curve.svg"):
        r = c.get(path)
        assert r.status_code == 401 and "token" in r.get_json()["error"]
        assert c.get(path + "?token=wrong").status_code == 403
        assert c.get(path + "?token=s3cret").status_code == 200
    label = {"query_id": ids[0], "value": "left"}
    assert c.post("/api/label", json=label).status_code == 401
    assert c.post("/api/label", json=label, headers={"Authorization": "Bearer nope"}).status_code == 403
    assert c.post("/api/undo", json={}).status_code == 401
    assert store.labels(live_only=False) == []
    assert c.post("/api/label", json=label, headers={"Authorization": "Bearer s3cret"}).status_code == 200
    assert c.get("/api/state", headers={"X-Token": "s3cret"}).get_json()["answered"] == 1


def test_curve_reads_metrics_and_draws_each_point(setup, tmp_path):
    *_, metrics = setup
    assert read_curve(metrics) == [(0.0, -30.5), (640.0, -20.0), (1280.0, -12.25)]
    assert read_curve(str(tmp_path / "missing.csv")) == []
    assert "no evaluation yet" in curve_svg([])
    svg = curve_svg([(0.0, 0.0), (10.0, 1.0)], width=100, height=100)
    # x: 42 … 92, y: 18 … 78 (padding 42/8/18/22): (0, 0) → (42, 78), (10, 1) → (92, 18)
    assert 'points="42.0,78.0 92.0,18.0"' in svg
