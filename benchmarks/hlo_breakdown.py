"""Where the ops of each program ``pbrl train`` compiles come from (issue 45), on CPU.

    python benchmarks/hlo_breakdown.py                                  # PEBBLE GPU config
    python benchmarks/hlo_breakdown.py --config configs/arm_reach_prefppo_gpu.py
    python benchmarks/hlo_breakdown.py --config default --compile        # + optimised HLO (CPU)

Lowers the programs as ``pbrl train`` builds them (``compiled.lowered_programs``: the sharded
``chunk``, ``evaluate`` and ``init``) and attributes every StableHLO op (before XLA, platform
independent) through its MLIR location: the Python traceback JAX records for it, with the
libraries' frames kept (``source_info_util`` drops site-packages frames by default; here
mujoco, brax, flax, optax, distrax are registered as user code while lowering). JAX emits nested
``jax.jit`` functions (``rollout._jitted``'s env reset/step, ``jnp.take``...) as ``func.func
private`` bodies called from several places; XLA inlines every call before optimising, so the
ops are counted *inlined*: a body's ops once per call path from ``main``, each with the
traceback of its own call site (the body's frames minus its tracing context, plus the call
op's frames). Per program:

* ``by_module``: the innermost frame in a project file (``pbrl_jax/...``, ``envs/...``);
* ``by_library``: the innermost frame's library (``jax`` where it is project code calling
  ``jnp``/``lax`` directly);
* ``by_function``: the innermost project frame's function;
* ``physics``: every inlined copy of MJX code — keyed by the outermost ``mujoco`` frame's
  function (``step``, ``forward``, ``kinematics``, ``make_data``) and the frames outside it —
  with its ops, the ``envs`` frame that calls it, the ``pbrl_jax`` call chain and the private
  function body that holds it (and how many call paths reach that body).

With ``--compile`` each program is also compiled and its optimised HLO instructions attributed
the same way, through the module's ``StackFrames`` table (XLA keeps whole tracebacks, call
sites composed as it inlines), to check the picture carries past XLA's passes.
Writes a JSON list of records (device, jax version, command in each) and prints markdown tables.
"""

from __future__ import annotations

import argparse
import collections
import contextlib
import json
import os
import re
import sys
import time
from dataclasses import dataclass, field

import jax

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

PROJECT_DIRS = ("pbrl_jax/", "envs/")
LIBRARIES = ("mujoco", "brax", "flax", "optax", "distrax", "chex", "ml_collections")
PHYSICS_LIB = "mujoco"

Frame = tuple  # (function, file, line, col)


# --- MLIR locations ---------------------------------------------------------------------------
_HEX = re.compile(r"\\([0-9A-Fa-f]{2})")
_FILE_TAIL = re.compile(r":(\d+):(\d+)(?: to (?:\d+)?:\d+)?")
_LOC_DEF = re.compile(r"^(#loc\d*) = loc\((.*)\)\s*$")


def _string(s: str, i: int) -> tuple[str, int]:
    """The MLIR string literal starting at ``s[i] == '"'`` (escapes decoded), and the index after."""
    j = s.index('"', i + 1)
    return _HEX.sub(lambda m: chr(int(m[1], 16)), s[i + 1:j]), j + 1


def parse_loc(s: str, i: int = 0):
    """One location expression (the text inside ``loc(...)``) from ``s[i:]``: a tree of tuples
    ``("unknown",)``, ``("ref", "#loc12")``, ``("file", path, line, col)``, ``("name", str,
    child | None)``, ``("callsite", callee, caller)``, ``("fused", [locs])``; and the index after."""
    if s.startswith("unknown", i):
        return ("unknown",), i + 7
    if s.startswith("#loc", i):
        m = re.compile(r"#loc\d*").match(s, i)
        return ("ref", m[0]), m.end()
    if s.startswith("callsite(", i):
        callee, i = parse_loc(s, i + 9)
        if not s.startswith(" at ", i):
            raise ValueError(f"bad callsite location at {i}: {s[i:i + 40]!r}")
        caller, i = parse_loc(s, i + 4)
        return ("callsite", callee, caller), i + 1  # the closing ')'
    if s.startswith("fused", i):
        i += 5
        if s.startswith("<", i):  # fused<metadata>[...]
            i = s.index(">", i) + 1
        items, i = [], i + 1  # past '['
        while s[i] != "]":
            loc, i = parse_loc(s, i)
            items.append(loc)
            if s.startswith(", ", i):
                i += 2
        return ("fused", items), i + 1
    if s.startswith('"', i):
        text, i = _string(s, i)
        m = _FILE_TAIL.match(s, i)
        if m:
            return ("file", text, int(m[1]), int(m[2])), m.end()
        if s.startswith("(", i):
            child, i = parse_loc(s, i + 1)
            return ("name", text, child), i + 1
        return ("name", text, None), i
    raise ValueError(f"unknown location syntax at {i}: {s[i:i + 40]!r}")


class Locations:
    """The module's location aliases (``#locN = loc(...)``), resolved on demand to frames."""

    def __init__(self, defs: dict[str, str]):
        self._defs = defs
        self._frames: dict[str, tuple[Frame, ...]] = {}

    def node(self, ref: str):
        return parse_loc(self._defs[ref])[0] if ref in self._defs else ("unknown",)

    def frames(self, loc) -> tuple[Frame, ...]:
        """Python frames of a location, innermost first: JAX writes a traceback as
        ``callsite(frame at callsite(frame at ...))``, each frame ``name(function, file:line:col)``;
        the op's name stack and primitive are ``name`` locations around it."""
        kind = loc[0]
        if kind == "ref":
            ref = loc[1]
            if ref not in self._frames:
                self._frames[ref] = self.frames(self.node(ref))
            return self._frames[ref]
        if kind == "callsite":
            return self.frames(loc[1]) + self.frames(loc[2])
        if kind == "name":
            child = loc[2]
            if child is None:
                return ()
            child = self.node(child[1]) if child[0] == "ref" else child
            if child[0] == "file":  # a frame: name(function, file location)
                return ((loc[1], child[1], child[2], child[3]),)
            return self.frames(child)
        if kind == "file":
            return (("?", loc[1], loc[2], loc[3]),)
        if kind == "fused":
            return next((f for f in map(self.frames, loc[1]) if f), ())
        return ()


# --- the module's functions and ops ---------------------------------------------------------------
_FUNC = re.compile(r'^  func\.func (?:public |private )?@("[^"]*"|[\w.$-]+)\(')
_OP = re.compile(r'^(\s*)(?:%[^=]+= )?"?([a-z_]+\.[a-z_][\w.]*)')
_CALL = re.compile(r'^(\s*)(?:%[^=]+= )?(?:func\.)?call @("[^"]*"|[\w.$-]+)\(')
_COUNTED = re.compile(r'\s*(?:%[^=]+= )?"?[a-z_]+\.[a-z_]')  # benchmarks/compile_s.py's op line


@dataclass
class Func:
    name: str
    ops: list = field(default_factory=list)  # [(op kind, loc)]
    calls: list = field(default_factory=list)  # [(callee, loc, call index)]


def _trailing_loc(line: str):
    i = line.rfind(" loc(")
    if i < 0 or not line.rstrip().endswith(")"):
        return None
    return parse_loc(line, i + 5)[0]


def parse_module(text: str) -> tuple[dict[str, Func], Locations, int]:
    """The module's functions (ops and calls, each with its location), its location aliases,
    and its op count as ``benchmarks/compile_s.py`` counts it (every ``dialect.op`` line)."""
    defs, funcs, cur, pending = {}, {}, None, []
    counted = ncalls = 0
    for line in text.splitlines():
        if line.startswith("#loc"):
            m = _LOC_DEF.match(line)
            if m:
                defs[m[1]] = m[2]
            continue
        counted += bool(_COUNTED.match(line))
        m = _FUNC.match(line)
        if m:
            cur = funcs.setdefault(m[1].strip('"'), Func(m[1].strip('"')))
            pending = []
            continue
        if cur is None:
            continue
        if line.startswith("  }"):
            cur = None
            continue
        stripped = line.lstrip()
        indent = len(line) - len(stripped)
        if stripped.startswith("}"):  # a region op's closing line carries its location
            loc = _trailing_loc(line)
            if loc is not None and pending and pending[-1][0] == indent:
                _, where, k = pending.pop()
                where[k] = (where[k][0], loc)
            continue
        m = _CALL.match(line)
        if m:
            cur.calls.append((m[2].strip('"'), _trailing_loc(line) or ("unknown",), ncalls))
            ncalls += 1
            continue
        m = _OP.match(line)
        if not m or m[2].startswith("func."):
            continue
        loc = _trailing_loc(line)
        cur.ops.append((m[2], loc or ("unknown",)))
        if loc is None:  # ops with regions: `... {` now, `} loc(...)` at this indent later
            pending.append((indent, cur.ops, len(cur.ops) - 1))
    return funcs, Locations(defs), counted


def collapse_repeats(frames: tuple) -> tuple:
    """``frames`` with every tandem repeat cut to one copy (``A B B C`` → ``A B C``, ``B`` any run
    of frames). JAX records an op's traceback relative to the trace it was made in and lowers a
    loop's or cond's body inline with the loop op's whole traceback appended: where the body's
    trace started above the loop (a scan inside a vmapped function), the frames between that
    start and the loop appear twice."""
    frames = tuple(frames)
    changed = True
    while changed:
        changed = False
        n = len(frames)
        for size in range(1, n // 2 + 1):
            for i in range(n - 2 * size + 1):
                if frames[i:i + size] == frames[i + size:i + 2 * size]:
                    frames = frames[:i + size] + frames[i + 2 * size:]
                    changed = True
                    break
            if changed:
                break
    return frames


@dataclass
class InlinedOp:
    kind: str
    frames: tuple  # innermost first, as if every call were inlined
    func: str  # the function body that holds the op
    path: tuple  # call indices from main down to ``func``


def inlined_ops(funcs: dict[str, Func], locs: Locations, root: str = "main") -> list[InlinedOp]:
    """Every op of ``root`` with every call inlined (a body's ops once per call path), each
    with its frames as if the calls were inlined: the op's frames in its body followed by the
    call op's, tandem repeats cut (``collapse_repeats``).

    JAX records the traceback of an op in a private body relative to that body's trace (a
    user's jitted function: frames from it inward; a scan body: from the body function), so
    the call op's frames complete it. A body JAX jits or lowers once for several calls
    (``jax.random``'s ``_threefry_split``, lowered once per module) keeps the frames of its
    first call: where the trace started above that call, the repeat is cut; the later calls'
    ops keep the first call's innermost frames (measured: ~1 % of ``evaluate``, its key splits,
    none in ``chunk``)."""
    body = {name: ([(k, locs.frames(loc)) for k, loc in f.ops],
                   [(c, locs.frames(loc), i) for c, loc, i in f.calls]) for name, f in funcs.items()}
    memo: dict[tuple, tuple] = {}

    def full(fr: tuple, ctx: tuple) -> tuple:
        key = (fr, ctx)
        if key not in memo:
            memo[key] = collapse_repeats(fr + ctx)
        return memo[key]

    out: list[InlinedOp] = []

    def expand(name: str, ctx: tuple, path: tuple):
        ops, calls = body[name]
        out.extend(InlinedOp(k, full(fr, ctx), name, path) for k, fr in ops)
        for callee, fr, i in calls:
            if callee in body:
                expand(callee, full(fr, ctx), path + (i,))

    expand(root, (), ())
    return out


# --- attribution ----------------------------------------------------------------------------------
def source_kind(file: str, root: str = ROOT) -> tuple[str, str]:
    """(``"project"``, path under the root) for project code (``pbrl_jax/``, ``envs/``),
    (``"library"``, package path) for site-packages, else (``"other"``, file)."""
    rel = os.path.relpath(file, root) if os.path.isabs(file) else file
    if rel.startswith(PROJECT_DIRS):
        return "project", rel
    i = file.find("site-packages/")
    if i >= 0:
        return "library", file[i + len("site-packages/"):]
    return "other", rel


def library_name(pkg_path: str) -> str:
    parts = pkg_path.split("/")
    if parts[0] == "mujoco" and len(parts) > 1 and parts[1] == "mjx":
        return "mujoco.mjx"
    return parts[0]


def attribute(op: InlinedOp, root: str = ROOT) -> dict:
    """The op's innermost project frame (module, function, line) and innermost library."""
    module = function = "(no project frame)"
    line = 0
    library = "(no location)" if not op.frames else "jax"
    for i, (fn, file, ln, _) in enumerate(op.frames):
        kind, path = source_kind(file, root)
        if i == 0 and kind == "library":
            library = library_name(path)
        if kind == "project":
            module, function, line = path, fn, ln
            break
    return {"module": module, "function": function, "line": line, "library": library}


TOP_FUNCTIONS = (".iteration", "Program.train_chunk", "Program.evaluate_either", ".init", "guarded_chunk")


def phase(op: InlinedOp, root: str = ROOT) -> str:
    """The line of the program's top-level learner function the op comes from: the innermost
    frame in ``iteration`` (the learner's), ``train_chunk``, ``guarded_chunk``,
    ``evaluate_either`` or ``init``, as ``file:line function``."""
    for f in op.frames:
        if f[0].endswith(TOP_FUNCTIONS) and source_kind(f[1], root)[0] == "project":
            return _short(f, root)
    return "(outside)"


def _short(frame: Frame, root: str = ROOT) -> str:
    fn, file, line, _ = frame
    _, path = source_kind(file, root)
    fn = ".".join(p for p in fn.split(".") if p != "<locals>")
    return f"{path.removeprefix('pbrl_jax/')}:{line} {fn}"


def physics_copies(ops: list[InlinedOp], funcs_calls: dict[str, int], root: str = ROOT) -> list[dict]:
    """Every inlined copy of MJX code: ops grouped by the outermost ``mujoco`` frame's function
    and everything outside it (so two call sites, or two call paths into one body, are two
    copies)."""
    groups: dict[tuple, dict] = {}
    for op in ops:
        idx = [i for i, f in enumerate(op.frames) if "/site-packages/mujoco/" in f[1]]
        if not idx:
            continue
        j = idx[-1]
        while j > idx[0] and op.frames[j][0].endswith("named_scope.<locals>.wrapper"):
            j -= 1  # mjx's decorator: the function it wraps is the entry
        entry = op.frames[j]
        outer = op.frames[j + 1:]
        key = (entry[0], entry[1], outer)
        g = groups.get(key)
        if g is None:
            env = next((_short(f, root) for f in outer if source_kind(f[1], root)[1].startswith("envs/")), "")
            chain = [_short(f, root) for f in reversed(outer)
                     if source_kind(f[1], root)[1].startswith("pbrl_jax/")
                     and not source_kind(f[1], root)[1].startswith("pbrl_jax/engine/compiled.py")]
            g = groups[key] = {"entry": f"mjx.{entry[0]}", "ops": 0, "env_frame": env,
                               "pbrl_chain": " > ".join(chain), "bodies": collections.Counter()}
        g["ops"] += 1
        g["bodies"][op.func] += 1
    out = []
    for g in groups.values():
        body, _ = g["bodies"].most_common(1)[0]
        out.append({**{k: v for k, v in g.items() if k != "bodies"}, "body": body,
                    "body_call_sites": funcs_calls.get(body, 0)})
    return sorted(out, key=lambda g: (-g["ops"], g["pbrl_chain"]))


def call_counts(funcs: dict[str, Func]) -> dict[str, int]:
    """Call ops naming each function (its call sites in the text, not call paths)."""
    n = collections.Counter()
    for f in funcs.values():
        for callee, _, _ in f.calls:
            n[callee] += 1
    return dict(n)


def path_counts(ops: list[InlinedOp]) -> dict[str, int]:
    """Distinct call paths from main reaching each body that holds ops."""
    paths = collections.defaultdict(set)
    for op in ops:
        paths[op.func].add(op.path)
    return {f: len(p) for f, p in paths.items()}


def breakdown(text: str, root: str = ROOT) -> dict:
    """The whole attribution of one lowered module's text (``as_text(debug_info=True)``)."""
    funcs, locs, counted = parse_module(text)
    main = "main" if "main" in funcs else next(iter(funcs))
    ops = inlined_ops(funcs, locs, main)
    attrs = [attribute(op, root) for op in ops]
    n = len(ops)
    table = lambda key: [{"name": k, "ops": v, "pct": 100.0 * v / max(n, 1)}
                         for k, v in collections.Counter(a[key] for a in attrs).most_common()]
    by_function = collections.Counter(f"{a['module'].removeprefix('pbrl_jax/')}:{a['function']}"
                                      for a in attrs)
    by_phase = collections.Counter(phase(op, root) for op in ops)
    inclusive = collections.Counter()
    for op in ops:  # each op once under every project function on its stack
        inclusive.update({f"{source_kind(f[1], root)[1].removeprefix('pbrl_jax/')}:{f[0]}"
                          for f in op.frames if source_kind(f[1], root)[0] == "project"})
    text_ops = sum(len(f.ops) for f in funcs.values())
    paths = path_counts(ops)
    copies = physics_copies(ops, call_counts(funcs), root)
    for c in copies:
        c["body_call_paths"] = paths.get(c["body"], 0)
    entries = collections.Counter()
    for c in copies:
        entries[c["entry"]] += 1
    bodies = {f: len(funcs[f].ops) for f in funcs}
    physics_bodies = sorted({c["body"] for c in copies})
    return {
        "stablehlo_ops_as_compile_s": counted, "text_ops": text_ops, "inlined_ops": n,
        "functions": len(funcs), "private_calls": sum(len(f.calls) for f in funcs.values()),
        "by_module": table("module"), "by_library": table("library"),
        "inclusive_by_function": [{"name": k, "ops": v, "pct": 100.0 * v / max(n, 1)}
                                  for k, v in inclusive.most_common(80)],
        "by_phase": [{"name": k, "ops": v, "pct": 100.0 * v / max(n, 1)} for k, v in by_phase.most_common()],
        "by_function": [{"name": k, "ops": v, "pct": 100.0 * v / max(n, 1)}
                        for k, v in by_function.most_common(40)],
        "physics_ops": sum(c["ops"] for c in copies),
        "physics_copies_by_entry": dict(entries), "physics": copies,
        "physics_bodies": [{"body": b, "text_ops": bodies[b], "call_sites": call_counts(funcs).get(b, 0),
                            "call_paths": paths.get(b, 0)} for b in physics_bodies],
    }


# --- optimised HLO ------------------------------------------------------------------------------
_HLO_TABLE = re.compile(r'^(\d+) (?:"(.*)"|\{(.*)\})$')
_HLO_FIELD = re.compile(r"(\w+)=(\d+)")
_HLO_FRAME = re.compile(r"stack_frame_id=(\d+)")


def hlo_frames(hlo_text: str) -> list[tuple[str, tuple]]:
    """(instruction line, frames innermost first) of every instruction (a ``name = ...`` line, as
    ``benchmarks/compile_s.py`` counts them) of an optimised HLO module's text. The module's
    ``StackFrames`` table holds whole tracebacks, call sites included once XLA has inlined the
    calls (``parent_frame_id`` is printed one above the parent's id: 1 is none)."""
    tables = {"FileNames": {}, "FunctionNames": {}, "FileLocations": {}, "StackFrames": {}}
    table, out = None, []
    for ln in hlo_text.splitlines():
        if ln in tables:
            table = tables[ln]
            continue
        m = _HLO_TABLE.match(ln) if table is not None else None
        if m:
            fields = {k: int(v) for k, v in _HLO_FIELD.findall(m[3] or "")}
            table[int(m[1])] = m[2] if m[2] is not None else fields
            continue
        table = None
        if " = " in ln:
            out.append(ln)
    files, funcs, locs_, frames_t = (tables[k] for k in ("FileNames", "FunctionNames", "FileLocations",
                                                          "StackFrames"))
    memo: dict[int, tuple] = {}

    def chain(i: int) -> tuple:
        if i not in memo:
            fr, loc = frames_t.get(i), None
            loc = locs_.get(fr["file_location_id"]) if fr else None
            if loc is None:
                memo[i] = ()
            else:
                here = (funcs.get(loc.get("function_name_id"), "?"), files.get(loc.get("file_name_id"), "?"),
                        loc.get("line", 0), loc.get("column", 0))
                parent = fr.get("parent_frame_id", 1) - 1
                memo[i] = (here,) + (chain(parent) if 0 < parent != i else ())
        return memo[i]

    result = []
    for ln in out:
        m = _HLO_FRAME.search(ln)
        result.append((ln, chain(int(m[1])) if m else ()))
    return result


def hlo_breakdown(hlo_text: str, root: str = ROOT) -> dict:
    """Optimised HLO instructions attributed as the StableHLO ops are (module, library, MJX)."""
    rows = hlo_frames(hlo_text)
    attrs = [attribute(InlinedOp("", fr, "", ()), root) for _, fr in rows]
    n = len(rows)
    table = lambda key: [{"name": k, "ops": v, "pct": 100.0 * v / max(n, 1)}
                         for k, v in collections.Counter(a[key] for a in attrs).most_common()]
    physics = sum(any("/site-packages/mujoco/" in f[1] for f in fr) for _, fr in rows)
    return {"hlo_instructions": n, "hlo_while_loops": sum(" while(" in ln for ln, _ in rows),
            "physics_instructions": physics, "by_module": table("module"), "by_library": table("library")}


# --- lowering -------------------------------------------------------------------------------------
@contextlib.contextmanager
def library_frames(libraries=LIBRARIES):
    """Keep the libraries' frames in the tracebacks JAX records (it drops every file under the
    stdlib directory, site-packages included); the previous inclusions come back after."""
    from jax._src import source_info_util as siu

    before = list(siu._include_paths)
    for lib in libraries:
        try:
            mod = __import__(lib)
        except ImportError:
            continue
        siu.register_inclusion(os.path.dirname(os.path.abspath(mod.__file__)) + os.sep)
    try:
        yield
    finally:
        siu._include_paths[:] = before
        siu._include_path_regex.cache_clear()
        siu.is_user_filename.cache_clear()


# --- what-ifs: patched into this process only, to measure a change against today's envs ---------
# The two candidate cuts this script measured first are built: arm_reach's reset runs
# mjx.kinematics, and the MJX envs carry only the physics state (envs._common.physics_only).


@contextlib.contextmanager
def what_if(names: list[str]):
    """Patch changes into the MJX envs for this process: ``full_state`` — the states ``reset``
    and ``step`` return carry every ``mjx.Data`` field again (what they carried before
    ``physics_only``; the same as building each env with ``full_state=True``)."""
    import envs._common as common

    saved = common.physics_only  # what envs._common.carried calls, for every MJX env
    for name in names:
        if name == "full_state":
            common.physics_only = lambda data: data
        elif name:
            raise ValueError(f"unknown what-if {name!r}")
    try:
        yield
    finally:
        common.physics_only = saved


def lower_programs(config, seeds: int) -> dict:
    """``{name: lowering thunk}`` of the sharded programs, as ``pbrl train`` builds them."""
    from compile_s import sharded_inputs  # this directory's: the same inputs compile_s.py times

    import pbrl_jax
    from pbrl_jax.engine import compiled

    hp, keys = sharded_inputs(config, seeds)
    lowered = compiled.lowered_programs(pbrl_jax.make_train(config), hp, keys, seeds)
    lowered.pop("state")
    return lowered


def _md_table(rows: list[dict], top: int, title: str) -> str:
    lines = [f"| {title} | ops | % |", "|---|---:|---:|"]
    lines += [f"| {r['name']} | {r['ops']} | {r['pct']:.1f} |" for r in rows[:top]]
    if len(rows) > top:
        rest = rows[top:]
        lines.append(f"| ({len(rest)} more) | {sum(r['ops'] for r in rest)} | "
                     f"{sum(r['pct'] for r in rest):.1f} |")
    return "\n".join(lines)


def print_report(name: str, b: dict, top: int) -> None:
    print(f"\n## {name}: {b['inlined_ops']} StableHLO ops inlined ({b['text_ops']} in the text, "
          f"{b['functions']} functions, {b['private_calls']} calls; compile_s.py counts "
          f"{b['stablehlo_ops_as_compile_s']}); MJX physics {b['physics_ops']} ops "
          f"({100.0 * b['physics_ops'] / max(b['inlined_ops'], 1):.1f} %)\n")
    print(_md_table(b["by_module"], top, "innermost project module"))
    print()
    print(_md_table(b["by_library"], top, "innermost library"))
    print()
    print(_md_table(b["by_function"], top, "innermost project function"))
    print()
    print(_md_table(b["by_phase"], top, "line of the top-level learner function"))
    print(f"\nMJX copies ({', '.join(f'{k} ×{v}' for k, v in b['physics_copies_by_entry'].items())}):\n")
    print("| entry | ops | env frame | pbrl_jax call chain (outer > inner) | body (call sites / paths) |")
    print("|---|---:|---|---|---|")
    for c in b["physics"]:
        print(f"| {c['entry']} | {c['ops']} | {c['env_frame']} | {c['pbrl_chain']} | "
              f"{c['body']} ({c['body_call_sites']} / {c['body_call_paths']}) |")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="configs/arm_reach_pebble_gpu.py",
                   help="config file, or 'default' for the default config")
    p.add_argument("--num-seeds", type=int, default=1)
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="override config fields")
    p.add_argument("--programs", default="chunk,evaluate,init")
    p.add_argument("--compile", action="store_true",
                   help="also compile each program and attribute its optimised HLO (its stack frames)")
    p.add_argument("--what-if", default="", help="comma-separated candidate cuts to patch in (measure "
                   "only): full_state (see what_if)")
    p.add_argument("--top", type=int, default=15, help="rows per printed table")
    p.add_argument("--label", default="")
    p.add_argument("--out", default=os.path.join("benchmarks", "results", "hlo_breakdown_cpu.json"),
                   help="JSON list; records of the same config, overrides and label are replaced")
    args = p.parse_args(argv)

    from pbrl_jax.cli import apply_overrides, load_config
    from pbrl_jax.report.outputs import write_json

    jax.config.update("jax_enable_compilation_cache", False)
    jax.config.update("jax_traceback_in_locations_limit", -1)
    config_path = None if args.config == "default" else args.config
    config = apply_overrides(load_config(config_path), args.set)
    device = jax.devices()[0]
    command = "python benchmarks/hlo_breakdown.py " + " ".join(argv if argv is not None else sys.argv[1:])
    common = {"device": device.device_kind, "platform": device.platform, "jax_version": jax.__version__,
              "config": args.config, "learner": config.learner, "num_seeds": args.num_seeds,
              "num_envs": config.num_envs, "overrides": args.set, "label": args.label,
              "what_if": args.what_if, "command": command}
    wanted = args.programs.split(",")
    records = []
    with library_frames(), what_if(args.what_if.split(",")):
        for name in wanted:
            # A fresh trace per program: a body JAX jits internally (jax.random's) carries the
            # frames of its first caller, which must be in this program (``inherited_context``).
            jax.clear_caches()
            t = time.perf_counter()
            lowered = lower_programs(config, args.num_seeds)[name]()
            text = lowered.as_text(debug_info=True)
            lower_s = time.perf_counter() - t
            t = time.perf_counter()
            b = breakdown(text)
            rec = {**common, "program": name, "lower_s": lower_s,
                   "attribute_s": time.perf_counter() - t, **b}
            records.append(rec)
            print_report(f"{args.config} {name}", b, args.top)
            if args.compile:
                t = time.perf_counter()
                exe = lowered.compile()
                compile_s = time.perf_counter() - t
                h = hlo_breakdown(exe.as_text() or "")
                records.append({**common, "program": f"{name} (optimised HLO, {device.platform})",
                                "compile_s": compile_s, **h})
                print(f"\n## {args.config} {name}, optimised HLO ({device.platform}): "
                      f"{h['hlo_instructions']} instructions, MJX physics {h['physics_instructions']} "
                      f"({100.0 * h['physics_instructions'] / max(h['hlo_instructions'], 1):.1f} %); "
                      f"compile {compile_s:.0f} s\n")
                print(_md_table(h["by_module"], args.top, "innermost project module"))
                print()
                print(_md_table(h["by_library"], args.top, "innermost library"))
    key = lambda r: (r.get("config"), r.get("overrides"), r.get("label"), r.get("num_seeds"),
                     r.get("what_if", ""), r.get("num_envs"))
    same = lambda r: key(r) == key(common)
    old = []
    if os.path.exists(args.out):
        with open(args.out) as f:
            old = [r for r in json.load(f) if not same(r)]
    os.makedirs(os.path.dirname(args.out) or ".", exist_ok=True)
    write_json(args.out, old + records)
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
