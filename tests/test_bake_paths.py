"""The bake's alternative hot paths give the same bits (no bpy).

``transfer._Bake._occluded_sums`` sums a chunk's occluded table rows either by a matrix product
per local set or, for a sparsely occluded chunk, by gathering the occluded rays' rows
(``transfer.SPARSE_FRACTION``); both are exact, so every output must be bit-identical.
"""

import numpy as np
import pytest

from prt_addon.core import transfer
from prt_addon.core.transfer import bake_transfer

from meshes import floor, merge, uv_sphere  # scripts/meshes.py, on sys.path through conftest.py


def _scenes():
    lit = merge(floor(14, 3.0), uv_sphere(16, 9, 0.4, (0.0, 0.0, 0.6)))  # mostly unoccluded
    p, n, t = uv_sphere(16, 9, 1.0, (0.0, 0.0, 0.0))
    inside = (p, -n, t)  # every ray blocked
    crowd = merge(floor(10, 2.0), *(uv_sphere(12, 7, 0.35, (x, y, 0.3)) for x in (-0.5, 0.5) for y in (-0.5, 0.5)))
    return {"lit": lit, "inside": inside, "crowd": crowd}


def _bake(monkeypatch, fraction, scene, **kw):
    monkeypatch.setattr(transfer, "SPARSE_FRACTION", fraction)
    return bake_transfer(*scene, order=4, seed=3, **kw)


@pytest.mark.parametrize("samples", [1, 16, 64])
@pytest.mark.parametrize("name", ["lit", "inside", "crowd"])
def test_sparse_and_dense_occluded_sums_give_the_same_bits(monkeypatch, name, samples):
    scene = _scenes()[name]
    for kw in ({}, {"kind": "INTERREFLECTED", "bounces": 1, "albedo": np.full(scene[2].shape[0], 0.5)},
               {"shells": 3}):
        dense = _bake(monkeypatch, 0.0, scene, samples=samples, **kw)  # always the matrix product
        sparse = _bake(monkeypatch, 2.0, scene, samples=samples, **kw)  # always the gathered rows
        assert dense.stats.rays == sparse.stats.rays > 0
        for field in ("transfer", "stderr", "visibility") + (("shells",) if "shells" in kw else ()):
            a, b = getattr(dense, field), getattr(sparse, field)
            assert a.tobytes() == b.tobytes(), (name, samples, kw, field)
