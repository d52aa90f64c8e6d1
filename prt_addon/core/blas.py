"""Matrix products that keep OpenBLAS on the calling thread (pure numpy).

OpenBLAS hands a product above its single-thread size to its worker threads, which then spin
for about 0.1 s after the call: against embree's threads during a bake, and as CPU time of a
whole process on these 2-core machines (a (1M, 3) × (3, 3) product took 115 CPU-ms whole and
14 in blocks; docs/blender_bake.md, "Measured"). :func:`matmul` cuts the rows into blocks of at
most :data:`GEMM_ELEMENTS` multiply-adds. Each output row is computed by the same kernel
whatever the blocking when the inner dimension is small (OpenBLAS splits only long ones), so
a (N, 3) × (3, 3) transform is the whole product's to the bit (``tests/test_blas.py``); no block
has a single row (numpy would hand it to gemv, which rounds differently). Longer inner
dimensions may round differently per blocking: the bake's basis tables make their sums exact.
"""

from __future__ import annotations

import numpy as np

__all__ = ["GEMM_ELEMENTS", "matmul"]

#: Multiply-adds per product: at most OpenBLAS's single-thread bound (65536 × 4).
GEMM_ELEMENTS = 1 << 18


def matmul(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """``a @ b`` for 2-D ``a`` (N, K) and ``b`` (K, M), in row blocks (see module docstring)."""
    if out is None:
        out = np.empty((a.shape[0], b.shape[1]), dtype=np.result_type(a, b))
    rows = a.shape[0]
    block = max(1, GEMM_ELEMENTS // max(1, a.shape[1] * b.shape[1]))
    # A one-row block would go to numpy's vector-matrix path (gemv), whose rounding differs
    # from gemm's: a last row alone joins the block before it (unless a row alone is already
    # the most one thread takes: then every block is one row).
    last = block + 1 if block > 1 else 1
    s = 0
    while s < rows:
        e = rows if rows - s <= last else s + block
        np.matmul(a[s:e], b, out=out[s:e])
        s = e
    return out
