"""benchmarks/hlo_breakdown.py's attribution: MLIR locations parsed to frames, private bodies
inlined once per call path, ops attributed to the innermost project frame."""

from __future__ import annotations

import importlib.util
import os
import sys

import jax
import jax.numpy as jnp
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "benchmarks"))

import hlo_breakdown as hb  # noqa: E402

INNER = '''import jax.numpy as jnp


def inner(x):
    return jnp.sin(x) * x
'''

OUTER = '''import jax


def make(inner):
    jinner = jax.jit(inner)

    def body(c, _):
        return jinner(c), None

    def outer(x):
        y = jinner(x)
        y, _ = jax.lax.scan(body, y, None, length=3)
        return jinner(y)

    return outer
'''


def _load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """``outer`` (envs/tiny_b.py) calls the jitted ``inner`` (pbrl_jax/tiny_a.py: sin, multiply)
    at two lines and once more inside a scan body: one private body, three inlined copies."""
    root = tmp_path_factory.mktemp("proj")
    for sub, name, text in (("pbrl_jax", "tiny_a", INNER), ("envs", "tiny_b", OUTER)):
        os.makedirs(root / sub)
        (root / sub / f"{name}.py").write_text(text)
    a = _load(str(root / "pbrl_jax" / "tiny_a.py"), "hb_tiny_a")
    b = _load(str(root / "envs" / "tiny_b.py"), "hb_tiny_b")
    lowered = jax.jit(b.make(a.inner)).lower(jnp.ones(3))
    return str(root), lowered.as_text(debug_info=True), lowered.compile().as_text()


def test_private_body_counted_once_per_call_path(tiny):
    root, text, _ = tiny
    funcs, locs, _ = hb.parse_module(text)
    assert len(funcs["inner"].ops) == 2  # sine, multiply: the body is in the text once
    assert sorted(c for f in funcs.values() for c, _, _ in f.calls).count("inner") == 3
    ops = hb.inlined_ops(funcs, locs)
    from_inner = [op for op in ops if op.func == "inner"]
    assert sorted(op.kind for op in from_inner) == ["stablehlo.multiply"] * 3 + ["stablehlo.sine"] * 3
    assert hb.path_counts(ops)["inner"] == 3


def test_attribution_by_module_and_call_site(tiny):
    root, text, _ = tiny
    b = hb.breakdown(text, root)
    by_module = {r["name"]: r["ops"] for r in b["by_module"]}
    assert by_module["pbrl_jax/tiny_a.py"] == 6  # 3 copies × 2 ops, each with its own frames
    assert sum(by_module.values()) == b["inlined_ops"]
    funcs, locs, _ = hb.parse_module(text)
    callers = {next(f for f in op.frames if f[1].endswith("tiny_b.py"))[:3]
               for op in hb.inlined_ops(funcs, locs) if op.func == "inner"}
    lines = {(fn, line) for fn, _, line in callers}
    # the three call sites: outer's two lines and the scan body (which outer's scan line calls)
    assert lines == {("make.<locals>.outer", 11), ("make.<locals>.outer", 13), ("make.<locals>.body", 8)}
    assert all(hb.attribute(op, root)["library"] == "jax" for op in hb.inlined_ops(funcs, locs)
               if op.func == "inner")


def test_optimised_hlo_frames_keep_each_call_site(tiny):
    """XLA inlines the three calls; each copy's sine keeps its own call site's frames."""
    root, _, hlo = tiny
    sines = [fr for ln, fr in hb.hlo_frames(hlo) if " sine(" in ln]
    assert len(sines) == 3
    assert all(fr[0][0] == "inner" and fr[0][1].endswith("pbrl_jax/tiny_a.py") for fr in sines)
    callers = sorted((f[0], f[2]) for fr in sines for f in fr[1:2])
    assert callers == [("make.<locals>.body", 8), ("make.<locals>.outer", 11), ("make.<locals>.outer", 13)]
    in_a = [ln for ln, fr in hb.hlo_frames(hlo) if hb.attribute(hb.InlinedOp("", fr, "", ()), root)["module"]
            == "pbrl_jax/tiny_a.py"]
    assert sum(" sine(" in ln for ln in in_a) == 3 and sum(" multiply(" in ln for ln in in_a) == 3


def test_parse_loc_forms():
    locs = hb.Locations({"#loc1": '"/p/envs/x.py":12:3 to :9', "#loc2": '"f"(#loc1)',
                         "#loc3": '"/p/pbrl_jax/y.py":40:1', "#loc4": '"g"(#loc3)',
                         "#loc5": "callsite(#loc2 at #loc4)", "#loc6": '"jit(f)/add"(#loc5)'})
    assert locs.frames(("ref", "#loc6")) == (("f", "/p/envs/x.py", 12, 3), ("g", "/p/pbrl_jax/y.py", 40, 1))
    node, end = hb.parse_loc('fused["a", callsite("b"("/q.py":1:2) at unknown)]')
    assert node[0] == "fused" and end == len('fused["a", callsite("b"("/q.py":1:2) at unknown)]')
    assert locs.frames(node) == (("b", "/q.py", 1, 2),)


def test_collapse_repeats():
    a, b, c, d = "abcd"
    assert hb.collapse_repeats((a, b, c, b, c, d)) == (a, b, c, d)
    assert hb.collapse_repeats((a, a, a, b)) == (a, b)
    assert hb.collapse_repeats((a, b, a, c)) == (a, b, a, c)  # not adjacent: kept
