"""k-nearest-neighbour distances on a hash grid (initial Gaussian scales, as the reference's ``distCUDA2``).

For every point: the mean squared distance to its ``k <= 8`` nearest other points among those within
``radius`` (``wp.HashGrid`` query). A point with fewer than ``k`` neighbours in range reports the count it
found; the host retries those with a larger radius.
"""

import warp as wp

MAX_K = 8


@wp.kernel(enable_backward=False)
def knn_mean_sq_dist(
    grid: wp.uint64,
    points: wp.array(dtype=wp.vec3),
    radius: float,
    k: int,
    only: wp.array(dtype=wp.int32),  # indices of the points to process
    mean_sq: wp.array(dtype=float),
    found: wp.array(dtype=wp.int32),
):
    t = wp.tid()
    i = only[t]
    p = points[i]
    best = wp.vector(length=MAX_K, dtype=float)
    for j in range(MAX_K):
        best[j] = 1.0e30
    count = int(0)
    r2 = radius * radius
    query = wp.hash_grid_query(grid, p, radius)
    index = int(0)
    while wp.hash_grid_query_next(query, index):
        if index != i:
            d2 = wp.length_sq(points[index] - p)
            if d2 <= r2 and d2 < best[k - 1]:
                # insertion into the sorted list of the k best
                pos = k - 1
                while pos > 0 and best[pos - 1] > d2:
                    best[pos] = best[pos - 1]
                    pos -= 1
                best[pos] = d2
                count += 1
    found[i] = wp.min(count, k)
    s = float(0.0)
    m = wp.min(count, k)
    for j in range(m):
        s += best[j]
    mean_sq[i] = wp.where(m > 0, s / float(wp.max(m, 1)), 0.0)
