"""Behaviour pinned bit for bit: bakes, preview node trees, drivers and CPU/DISTANT preview values
on small versions of the report's scenes equal the fingerprints in ``tests/data/golden.json``.

A change meant to keep behaviour (a refactor, a speed-up) must leave this green. A change meant
to alter it regenerates the file (``scripts/golden.py --write``) and says why in its commit.
"""

import json

import golden


def _flatten(tree, prefix=""):
    if isinstance(tree, dict):
        out = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}/{key}"))
        return out
    return {prefix: tree}


def test_bakes_and_node_trees_match_the_stored_fingerprints():
    with open(golden.golden_file()) as fh:  # per release: Blender 4.x has other primitives
        stored = _flatten(json.load(fh))
    now = _flatten(json.loads(json.dumps(golden.fingerprints())))
    changed = sorted(k for k in stored.keys() | now.keys() if stored.get(k) != now.get(k))
    assert not changed, f"{len(changed)} fingerprints differ, e.g. {changed[:8]}"

