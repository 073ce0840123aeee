"""The composed config of every learner, with and without each method, against a snapshot taken
from the code before the config blocks were declared once (``tests/data/config_snapshot.json``):
keys, values, types and order of ``default_config``, ``traced_fields``, ``static_fields``, the
components' registration (name, order, learners, traced keys, switch / host) and the hparams
pytree (structure, and every leaf's dtype, shape, weak type and value).

Rewrite the snapshot only on purpose (a deliberate config change)::

    PYTHONPATH=$PWD python tests/test_config_snapshot.py --write
"""

from __future__ import annotations

import json
import os
import sys

import jax
import ml_collections
import numpy as np
import pytest

import pbrl_jax  # noqa: F401  (registers the learners and their components)
from pbrl_jax import config as cfg
from pbrl_jax import methods
from pbrl_jax.config import components as configlib
from pbrl_jax.learners import rlif

SNAPSHOT = os.path.join(os.path.dirname(__file__), "data", "config_snapshot.json")
PBRL = ("ppo", "sac")
INTERVENTION = ("rlif", "hgdagger")
SWITCHES = ("crop", "surf", "rime", "rune", "qpa")  # the method blocks (each an ``enabled`` switch)
SAC_SWITCHES = ("mrn",)  # method blocks of PEBBLE only


def _typed(value):
    """A config leaf as [type name, repr] (repr keeps 1 vs 1.0, tuple vs list, inf)."""
    return [type(value).__name__, repr(value)]


def _leaf(x):
    if isinstance(x, str):
        return {"str": x}
    a = np.asarray(x)
    return {"type": type(x).__name__, "dtype": str(a.dtype), "shape": list(a.shape),
            "weak_type": bool(getattr(x, "weak_type", False)),
            "value": [float(v).hex() for v in a.astype(np.float64).ravel()]}


def _hparams(c):
    hp = cfg.hparams_from_config(c)
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(hp)[0]]
    return {"structure": str(jax.tree.structure(hp)), "paths": paths,
            "leaves": [_leaf(x) for x in jax.tree.leaves(hp)]}


def _components(learner: str):
    return [{"name": comp.name, "order": comp.order, "learners": list(comp.learners or ["*"]),
             "traced_keys": list(comp.traced_keys()), "switch": comp.is_switch(), "host": comp.host,
             "hparams": comp.hparams is not None, "static": comp.static is not None,
             "check": comp.check is not None} for comp in configlib.components(learner)]


def _case(c) -> dict:
    fields = [[k, *_typed(configlib.get(c, k))] for k in configlib.flat_keys(c)]
    return {"config": c.to_dict(), "fields": fields,
            "traced": list(cfg.traced_fields(c)),
            "static": list(cfg.static_fields(c)), "component_statics": cfg.component_statics(c),
            "hparams": _hparams(c)}


def cases() -> dict:
    """name -> config: each learner's default; for the PbRL learners each method switched on
    alone, each method preset, and every switch on at once."""
    out = {}
    for learner in (*PBRL, *INTERVENTION):
        out[learner] = cfg.default_config(learner)
    for learner in PBRL:
        base = cfg.default_config(learner)
        for m in SWITCHES + (SAC_SWITCHES if learner == "sac" else ()):
            c = cfg.apply_overrides(base, [f"{m}.enabled=True"])
            out[f"{learner}+{m}"] = c
        warm = ["rime.enabled=True", "rime.warm_start=True"]
        out[f"{learner}+rime_warm_start"] = cfg.apply_overrides(base, warm)
        out[f"{learner}+all"] = cfg.apply_overrides(base, [f"{m}.enabled=True" for m in SWITCHES])
        for name in methods.PRESETS:
            if methods.preset_applies(name, learner):
                out[f"{learner}:preset:{name}"] = methods.apply(base, name)
    return out


def _broken(c, how: str):
    """``c`` with every leaf broken: ``"range"`` a number → −1 (of its type), a string → "?";
    ``"type"`` every leaf → a string (a string leaf → 1). ``learner`` and ``env`` stay."""
    def brk(node: dict, prefix: str) -> dict:
        out = {}
        for k, v in node.items():
            if isinstance(v, dict):
                out[k] = brk(v, f"{prefix}{k}.")
            elif f"{prefix}{k}" in ("learner", "env"):
                out[k] = v
            elif how == "type":
                out[k] = 1 if isinstance(v, str) else "x"
            elif isinstance(v, (bool, tuple)):
                out[k] = v
            else:
                out[k] = "?" if isinstance(v, str) else type(v)(-1)
        return out

    return ml_collections.ConfigDict(brk(c.to_dict(), ""))


def _problems(c) -> str:
    """The message ``validate`` raises for ``c`` (every problem, in order)."""
    try:
        cfg.validate(c)
    except cfg.ConfigError as e:
        return str(e)
    return ""


class _FakeExpert:
    """Stands in for a loaded expert bundle (``rlif.loaded_expert``): the default config
    names none, and the bundle's contents are not what this snapshot is about."""

    params = "<expert params>"
    meta: dict = {}


def _built_in(registry: dict) -> dict:
    """The entries of a name → class registry that pbrl_jax or envs define (a test file may have
    registered toys of its own in this process: they are not the snapshot's)."""
    ours = ("pbrl_jax", "envs")
    return {k: v for k, v in registry.items()
            if getattr(v if isinstance(v, type) else type(v), "__module__", "").startswith(ours)}


def snapshot() -> dict:
    from pbrl_jax.feedback import session

    real_sources = dict(session.FEEDBACK_SOURCES)
    session.FEEDBACK_SOURCES.clear()
    session.FEEDBACK_SOURCES.update(_built_in(real_sources))
    try:
        return _snapshot()
    finally:
        session.FEEDBACK_SOURCES.clear()
        session.FEEDBACK_SOURCES.update(real_sources)


def _snapshot() -> dict:
    out = {"learners": {}, "cases": {}, "problems": {}}
    for learner in cfg.learners():
        out["learners"][learner] = {"components": _components(learner),
                                    "optional_blocks": sorted(configlib.optional_blocks(learner)),
                                    "host_blocks": sorted(configlib.host_blocks(learner))}
    real = rlif.loaded_expert
    rlif.loaded_expert = lambda path: _FakeExpert()
    try:
        out["cases"] = {name: _case(c) for name, c in cases().items()}
        out["problems"] = {f"{name}/{how}": _problems(_broken(c, how)) for name, c in cases().items()
                           if "preset" not in name for how in ("range", "type")}
    finally:
        rlif.loaded_expert = real
    return out


def _json(x):
    return json.loads(json.dumps(x))


@pytest.fixture(scope="module")
def current():
    return _json(snapshot())


@pytest.fixture(scope="module")
def expected():
    with open(SNAPSHOT) as f:
        return json.load(f)


def test_snapshot_covers_every_learner_and_method(expected):
    assert set(expected["learners"]) >= {*PBRL, *INTERVENTION}
    for learner in PBRL:
        for m in SWITCHES:
            case = expected["cases"][f"{learner}+{m}"]
            assert any(k.startswith(f"{m}.") for k in case["traced"]) == (m not in ("crop", "qpa"))


def test_registration_unchanged(current, expected):
    assert current["learners"] == expected["learners"]


@pytest.mark.parametrize("part", ["config", "fields", "traced", "static", "component_statics", "hparams"])
def test_every_case_unchanged(current, expected, part):
    assert sorted(current["cases"]) == sorted(expected["cases"])
    for name in expected["cases"]:
        assert current["cases"][name][part] == expected["cases"][name][part], name


def test_validate_messages_unchanged(current, expected):
    """Every problem ``validate`` reports, each block's ranges and types broken at once."""
    assert all(expected["problems"].values())
    assert current["problems"] == expected["problems"]


def test_to_dict_order_unchanged(current, expected):
    """JSON objects keep their order: the blocks and their fields come in the same order."""
    for name, case in expected["cases"].items():
        assert [f[0] for f in current["cases"][name]["fields"]] == [f[0] for f in case["fields"]], name


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit("usage: PYTHONPATH=$PWD python tests/test_config_snapshot.py --write")
    jax.config.update("jax_platforms", "cpu")
    snap = _json(snapshot())
    line = lambda x: json.dumps(x, ensure_ascii=False)
    with open(SNAPSHOT, "w") as f:  # one line per learner and per part of a case: readable diffs
        learners = snap["learners"].items()
        f.write('{"learners": {\n' + ",\n".join(f" {line(k)}: {line(v)}" for k, v in learners))
        f.write('\n},\n"cases": {\n' + ",\n".join(
            f" {line(name)}: {{\n" + ",\n".join(f"  {line(k)}: {line(v)}" for k, v in case.items()) + "\n }"
            for name, case in snap["cases"].items()) + "\n},\n")
        f.write('"problems": {\n' + ",\n".join(f" {line(k)}: {line(v)}" for k, v in snap["problems"].items()))
        f.write("\n}}\n")
    print("written", SNAPSHOT)
