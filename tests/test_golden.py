"""Behaviour pinned bit for bit: bakes, preview node trees, drivers and CPU/DISTANT preview values
on small versions of the report's scenes equal the fingerprints in ``tests/data/golden.json``.

A change meant to keep behaviour (a refactor, a speed-up) must leave this green. A change meant
to alter it regenerates the file (``scripts/golden.py --write``) and says why in its commit.
"""

import json
import math

import golden


def _flatten(tree, prefix=""):
    if isinstance(tree, dict):
        out = {}
        for key, value in tree.items():
            out.update(_flatten(value, f"{prefix}/{key}"))
        return out
    return {prefix: tree}


def _same(a, b) -> bool:
    """Equal, except the float sums of a machine-dependent bake (``golden.machine_independent``):
    those to ``golden.STATS_RTOL`` relative. One more or one fewer sample, or another seed, moves
    them by far more (see ``test_the_sums_see_a_change_of_one_sample``)."""
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=golden.STATS_RTOL, abs_tol=1e-12)
    return a == b


def test_bakes_and_node_trees_match_the_stored_fingerprints():
    with open(golden.golden_file()) as fh:  # per release: Blender 4.x has other primitives
        stored = _flatten(json.load(fh))
    now = _flatten(json.loads(json.dumps(golden.fingerprints())))
    changed = sorted(k for k in stored.keys() | now.keys() if not _same(stored.get(k), now.get(k)))
    assert not changed, f"{len(changed)} fingerprints differ, e.g. {changed[:8]}"


def test_the_sums_see_a_change_of_one_sample():
    """The interreflected cases' sums are a real check: baking the box with one sample fewer
    moves every transfer attribute's sum of squares by more than 5 × ``STATS_RTOL`` (measured:
    7e-4 to 2e-2 on 5.0.1)."""
    assert not golden.machine_independent(golden.CASES["box"][1])
    with open(golden.golden_file()) as fh:
        stored = json.load(fh)["box"]["objects"]
    samples = golden.CASES["box"][1]["samples"]
    now = json.loads(json.dumps(golden.fingerprint_case("box", samples=samples - 1)))["objects"]
    moved = []
    for ob, entry in stored.items():
        for name, old in entry["attributes"].items():
            new = now[ob]["attributes"][name]
            moved.append(abs(new["sumsq"] - old["sumsq"]) / old["sumsq"])
    assert len(moved) > 20 and min(moved) > 5 * golden.STATS_RTOL, sorted(moved)[:5]
