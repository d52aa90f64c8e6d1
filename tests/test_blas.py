"""``core.blas.matmul`` (row blocks that keep OpenBLAS on one thread) equals the whole product
to the bit, for the shapes the bake uses: (N, 3) × (3, 3) transforms of any row count (every
length of the last block), and masks × basis tables whose values sit on the grid
``sampling.local_basis_table`` rounds them to (exact sums in any order)."""

import numpy as np
import pytest

from prt_addon.core import blas


def _transform_rows():
    block = blas.GEMM_ELEMENTS // 9
    return [0, 1, 2, 3, 17, block - 1, block, block + 1, block + 2, block + 3, 2 * block + 1, 300001]


@pytest.mark.parametrize("rows", _transform_rows())
def test_blocked_transform_is_the_whole_product(rows):
    rng = np.random.default_rng(rows)
    a = rng.normal(size=(rows, 3)) * 10.0 ** rng.uniform(-4, 4, size=(rows, 1))
    b = rng.normal(size=(3, 3)).T  # a transposed view, as ``to_world`` passes ``linear.T``
    whole = a @ b
    got = blas.matmul(a, b)
    assert got.dtype == whole.dtype and got.shape == whole.shape
    assert got.tobytes() == whole.tobytes()
    out = np.full_like(whole, np.nan)
    assert blas.matmul(a, b, out=out) is out and out.tobytes() == whole.tobytes()


@pytest.mark.parametrize("rows, samples, width", [(3000, 256, 16), (1025, 256, 25), (41, 1024, 16)])
def test_blocked_mask_product_is_the_whole_product(rows, samples, width):
    from prt_addon.core import sampling

    rng = np.random.default_rng(rows)
    local = sampling.local_directions(samples, 1)
    ytab, _ = sampling.local_basis_table(local, int(np.sqrt(width)))
    masks = (rng.random((rows, samples)) < 0.5).astype(np.float64)
    whole = masks @ ytab[0]
    assert blas.matmul(masks, ytab[0]).tobytes() == whole.tobytes()


def test_rows_larger_than_a_block_go_one_by_one():
    calls = []
    real = np.matmul
    a, b = np.ones((5, 4096)), np.ones((4096, 65))  # 4096 samples × order 8 (+ the ones column)
    try:
        np.matmul = lambda x, y, out: calls.append(x.shape[0]) or real(x, y, out=out)
        got = blas.matmul(a, b)
    finally:
        np.matmul = real
    assert calls == [1] * 5 and np.array_equal(got, a @ b)


def test_blocks_stay_under_the_single_thread_size():
    calls = []
    real = np.matmul
    a, b = np.ones((100000, 3)), np.eye(3)
    try:
        np.matmul = lambda x, y, out: calls.append(x.shape[0] * x.shape[1] * y.shape[1]) or real(x, y, out=out)
        blas.matmul(a, b)
    finally:
        np.matmul = real
    assert max(calls) <= blas.GEMM_ELEMENTS + 9 and min(calls) > 3 and sum(calls) == a.size * 3
