"""Adds a golden file made on another kind of machine (by make_golden_tiny.py or make_golden_rime.py
at the same source commit, on the same JAX version) to a committed golden file as a new variant:

    python tests/data/add_golden_variant.py tests/data/golden_tiny_runs.json NEW.json \
        "CPU model, ISA (AVX2/AVX-512), who made it" prefppo_two_seed pebble
"""
import json
import sys

path, new_path, machine, *names = sys.argv[1:]
g, new = json.load(open(path)), json.load(open(new_path))
assert new["jax"] == g["jax"] and new["source_commit"] == g["source_commit"], "another JAX or commit"
assert new.get("patch") in (None, g.get("patch")), "made with another patch"
v = {"machine": machine, **{n: new[n] for n in names}}
assert all(any(v[n] != w[n] for n in names) for w in g["variants"]), "the same runs as a variant"
g["variants"].append(v)
json.dump(g, open(path, "w"), indent=1)
print(path, len(g["variants"]), "variants")
