"""kernels/order.py: Morton codes of the means (the Gaussians' storage order), against a numpy reference."""

import numpy as np
import pytest
import warp as wp

from warpgs.kernels import order

from conftest import DEVICES


def _reference_codes(means, lo, scale):
    t = (means.astype(np.float32) - lo.astype(np.float32)) * scale.astype(np.float32) * np.float32(1023.0)
    q = np.where(t >= 0, np.minimum(np.nan_to_num(t, posinf=1023.0), 1023.0), 0.0).astype(np.int64)
    code = np.zeros(len(means), np.int64)
    for bit in range(order.MORTON_BITS):
        for axis in range(3):
            code |= ((q[:, axis] >> bit) & 1) << (3 * bit + axis)
    return code


def _iota(n, device):
    return wp.array(np.arange(n, dtype=np.int32), dtype=wp.int32, device=device)


@pytest.mark.parametrize("device", DEVICES)
def test_morton_codes_and_sorted_rows(device):
    rng = np.random.default_rng(0)
    n = 2000
    means = rng.uniform(-2.0, 3.0, (n, 3)).astype(np.float32)
    means[:50] = means[50:100]  # ties: the sort keeps the first order
    means[100] = np.nan
    means[101] = [np.inf, -np.inf, 0.5]
    means[102] = [-10.0, 10.0, 3.0]  # outside the box: clamps to its faces
    means[103] = [-2.0, -2.0, -2.0]  # the low corner, code 0
    means[104] = [3.0, 3.0, 3.0]  # the high corner, every bit set
    lo = np.full(3, -2.0)
    scale = np.full(3, 1.0 / 5.0)
    codes = wp.empty(2 * n, dtype=wp.int32, device=device)
    rows = wp.empty(2 * n, dtype=wp.int32, device=device)
    wp.launch(order.morton_codes, dim=n, inputs=[wp.array(means, dtype=wp.vec3, device=device), _iota(n, device),
                                                  wp.vec3(*lo), wp.vec3(*scale)],
              outputs=[codes, rows], device=device)  # fmt: skip
    got = codes.numpy()[:n]
    ref = _reference_codes(means, lo, scale)
    np.testing.assert_array_equal(got, ref)
    assert got[103] == 0 and got[104] == (1 << 30) - 1 and got[100] == 0
    np.testing.assert_array_equal(rows.numpy()[:n], np.arange(n))
    wp.utils.radix_sort_pairs(codes, rows, n)
    perm = rows.numpy()[:n]
    np.testing.assert_array_equal(perm, np.argsort(ref, kind="stable"))
    # a subset of the rows (as a prune keeps them, in increasing order): the codes of those rows, and the sorted
    # rows are that subset in Morton order, ties in the subset's order
    src = np.nonzero(rng.random(n) < 0.6)[0].astype(np.int32)
    k = len(src)
    wp.launch(order.morton_codes, dim=k, inputs=[wp.array(means, dtype=wp.vec3, device=device),
                                                  wp.array(src, dtype=wp.int32, device=device), wp.vec3(*lo),
                                                  wp.vec3(*scale)], outputs=[codes, rows], device=device)  # fmt: skip
    np.testing.assert_array_equal(codes.numpy()[:k], ref[src])
    np.testing.assert_array_equal(rows.numpy()[:k], src)
    wp.utils.radix_sort_pairs(codes, rows, k)
    np.testing.assert_array_equal(rows.numpy()[:k], src[np.argsort(ref[src], kind="stable")])


def test_morton_order_keeps_neighbours_near():
    # along the curve, consecutive rows are spatially close: the mean step between consecutive sorted points
    # of a uniform cloud is far below that of the unsorted order
    rng = np.random.default_rng(1)
    n = 4096
    means = rng.random((n, 3)).astype(np.float32)
    codes = wp.empty(2 * n, dtype=wp.int32, device="cpu")
    rows = wp.empty(2 * n, dtype=wp.int32, device="cpu")
    wp.launch(order.morton_codes, dim=n, inputs=[wp.array(means, dtype=wp.vec3, device="cpu"), _iota(n, "cpu"),
                                                  wp.vec3(0.0), wp.vec3(1.0)],
              outputs=[codes, rows], device="cpu")  # fmt: skip
    wp.utils.radix_sort_pairs(codes, rows, n)
    sorted_means = means[rows.numpy()[:n]]
    step_sorted = np.linalg.norm(np.diff(sorted_means, axis=0), axis=1).mean()
    step_random = np.linalg.norm(np.diff(means, axis=0), axis=1).mean()
    assert step_sorted < 0.2 * step_random
