"""Tile binning metadata (return_meta=True) rebuilt in numpy from the
implementation's own radii / means2d / depths and compared exactly.

Spec (from the lead): tile_size T (default 16 on CUDA, 8 on CPU; also forced to
16 and 8 here), tiles_x = ceil(W/T), tiles_y = ceil(H/T);
tile rect of a visible Gaussian: x in [clamp(floor((mx-rx)/T), 0, tiles_x),
clamp(ceil((mx+rx)/T), 0, tiles_x)), same for y (float32 arithmetic);
tile_id = ty*tiles_x + tx; key = tile_id << 32 | float32 bits of depth;
entries generated Gaussian by Gaussian in index order, tiles row-major
inside the rect, then stable-sorted by key.  tile_ranges[t] = (start, end)
of tile t's run; for an empty tile only start == end is required (the spec
does not fix its value).

Tight binning (kernels/binning.py step 1): of the rect, a tile is kept only if
the minimum over the rectangle spanned by its pixel centres of
sigma = 0.5 (a dx^2 + c dy^2) + b dx dy, d = mean - centre, is at most
tau (1 + 1e-4) + 1e-4 with tau = 0.5 min(3.33, sqrt(2 ln(255 o_eff)))^2;
rebuilt here in float64 (centre-inside test, then the closed-form minimum on
each edge).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from conftest import make_scene, run_impl, run_ref


def _tile_min_sigma(m, con, x_lo, x_hi, y_lo, y_hi):
    """min of sigma over the box of d = m - p, p in [x_lo, x_hi] x [y_lo, y_hi] (float64)."""
    a, b, c = (float(v) for v in con)
    dx0, dx1, dy0, dy1 = m[0] - x_hi, m[0] - x_lo, m[1] - y_hi, m[1] - y_lo
    if dx0 <= 0 <= dx1 and dy0 <= 0 <= dy1:
        return 0.0
    q = lambda x, y: 0.5 * (a * x * x + c * y * y) + b * x * y  # noqa: E731
    cands = [q(X, np.clip(-b * X / c, dy0, dy1)) for X in (dx0, dx1)]
    cands += [q(np.clip(-b * Y / a, dx0, dx1), Y) for Y in (dy0, dy1)]
    return min(cands)


def _tile_kept(m, con, o, tx, ty, tile_size, width, height):
    tau = 0.5 * min(3.33, np.sqrt(2.0 * np.log(o * 255.0))) ** 2
    x_lo, y_lo = tx * tile_size + 0.5, ty * tile_size + 0.5
    x_hi, y_hi = min((tx + 1) * tile_size, width) - 0.5, min((ty + 1) * tile_size, height) - 0.5
    return _tile_min_sigma(m.astype(np.float64), con, x_lo, x_hi, y_lo, y_hi) <= tau * (1 + 1e-4) + 1e-4


def rebuild_bins(means2d, radii, depths, width, height, tile_size=16, conics=None, opacities=None):
    m = means2d.astype(np.float32)
    r = radii.astype(np.int64)
    z = depths.astype(np.float32)
    tiles_x = -(-width // tile_size)
    tiles_y = -(-height // tile_size)
    ts = np.float32(tile_size)
    keys, ids = [], []
    for g in range(m.shape[0]):
        if r[g, 0] <= 0 or r[g, 1] <= 0:
            continue
        rx, ry = np.float32(r[g, 0]), np.float32(r[g, 1])
        x0 = int(np.clip(np.floor((m[g, 0] - rx) / ts), 0, tiles_x))
        x1 = int(np.clip(np.ceil((m[g, 0] + rx) / ts), 0, tiles_x))
        y0 = int(np.clip(np.floor((m[g, 1] - ry) / ts), 0, tiles_y))
        y1 = int(np.clip(np.ceil((m[g, 1] + ry) / ts), 0, tiles_y))
        dbits = int(np.array([z[g]], dtype=np.float32).view(np.uint32)[0])
        for ty in range(y0, y1):
            for tx in range(x0, x1):
                if conics is not None and not _tile_kept(m[g], conics[g], opacities[g], tx, ty, tile_size, width,
                                                         height):  # fmt: skip
                    continue
                keys.append(((ty * tiles_x + tx) << 32) | dbits)
                ids.append(g)
    keys = np.array(keys, dtype=np.int64)
    ids = np.array(ids, dtype=np.int32)
    order = np.argsort(keys, kind="stable")
    keys, ids = keys[order], ids[order]
    ntiles = tiles_x * tiles_y
    tile_of = keys >> 32
    starts = np.searchsorted(tile_of, np.arange(ntiles), side="left")
    ends = np.searchsorted(tile_of, np.arange(ntiles), side="right")
    ranges = np.stack([starts, ends], -1).astype(np.int32)
    return keys, ids, ranges, tiles_x, tiles_y


def _np(t):
    return t.detach().cpu().numpy()


CASES = [
    ("64x48", dict(seed=30, n=300)),
    ("37x23_wide_margin", dict(seed=31, n=300, width=37, height=23, margin=1.0)),
    ("64x64_big_splats", dict(seed=32, n=150, width=64, height=64, log_scale_range=(math.log(0.1), math.log(1.0)))),
    ("50x33_aa", dict(seed=33, n=400, width=50, height=33, antialiased=True)),
]


@pytest.mark.parametrize("tile", [None, 16, 8], ids=["default_tile", "tile16", "tile8"])
@pytest.mark.parametrize("case", [c[1] for c in CASES], ids=[c[0] for c in CASES])
def test_binning_exact(case, device, tile):
    from warpgs.rasterize import default_tile_size

    scene = make_scene(**case)
    out, _ = run_impl(scene, device, grad=False, return_meta=True, **({} if tile is None else {"tile_size": tile}))
    assert "meta" in out, "return_meta=True must add out['meta']"
    meta = out["meta"]
    W, H = scene.width, scene.height
    ts = int(meta["tile_size"])
    assert ts == (default_tile_size(device) if tile is None else tile)
    opac = meta["rasterization"].opac_eff.numpy()
    keys, ids, ranges, tx, ty = rebuild_bins(_np(out["means2d"]), _np(out["radii"]), _np(out["depths"]), W, H, ts,
                                             conics=_np(out["conics"]), opacities=opac)  # fmt: skip
    rect_keys = rebuild_bins(_np(out["means2d"]), _np(out["radii"]), _np(out["depths"]), W, H, ts)[0]
    assert keys.shape[0] < rect_keys.shape[0], "tight binning kept every tile of every rect"
    assert (int(meta["tiles_x"]), int(meta["tiles_y"])) == (tx, ty), (meta["tiles_x"], meta["tiles_y"], tx, ty)
    ik, ii, ir = meta["isect_keys"], meta["isect_ids"], meta["tile_ranges"]
    assert ik.dtype == torch.int64 and ii.dtype == torch.int32 and ir.dtype == torch.int32, (ik.dtype, ii.dtype, ir.dtype)
    assert tuple(ir.shape) == (tx * ty, 2), tuple(ir.shape)
    ik, ii, ir = _np(ik), _np(ii), _np(ir)
    assert ik.shape == keys.shape, f"M = {ik.shape[0]} intersections, rebuilt {keys.shape[0]}"
    assert np.all(ik[1:] >= ik[:-1]), "isect_keys not sorted"
    if not np.array_equal(ik, keys):
        bad = int(np.nonzero(ik != keys)[0][0])
        raise AssertionError(
            f"isect_keys differ first at {bad}: impl tile {ik[bad] >> 32} bits {ik[bad] & 0xffffffff:#x}, "
            f"rebuilt tile {keys[bad] >> 32} bits {keys[bad] & 0xffffffff:#x}"
        )
    if not np.array_equal(ii, ids):
        bad = int(np.nonzero(ii != ids)[0][0])
        raise AssertionError(f"isect_ids differ first at {bad}: impl {ii[bad]} rebuilt {ids[bad]} (stable order by index?)")
    nonempty = ranges[:, 1] > ranges[:, 0]
    assert np.array_equal(ir[nonempty], ranges[nonempty]), "tile_ranges differ on non-empty tiles"
    assert np.all(ir[~nonempty, 0] == ir[~nonempty, 1]), "empty tiles must have start == end"
    assert np.all((ir >= 0) & (ir <= len(keys)))


def test_bins_cover_every_contributing_pair():
    """Every (pixel, Gaussian) pair that the dense reference composites
    (alpha >= 1/255) must be in that pixel's tile list: the box never cuts
    a visible contribution.  Uses the implementation's bins (CPU)."""
    scene = make_scene(seed=34, n=250, width=64, height=48, log_scale_range=(math.log(0.01), math.log(0.5)))
    out, _ = run_impl(scene, "cpu", grad=False, return_meta=True)
    r, _ = run_ref(scene, grad=False)
    meta = out["meta"]
    tx, ts = int(meta["tiles_x"]), int(meta["tile_size"])
    ids = _np(meta["isect_ids"])
    ranges = _np(meta["tile_ranges"])
    m2 = r["proj"]["raw"]["means2d"].detach()
    con = r["proj"]["raw"]["conics"].detach()
    oe = r["proj"]["raw"]["opacities_eff"].detach()
    vis = r["proj"]["visible"]
    H, W = scene.height, scene.width
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    for g in torch.nonzero(vis)[:, 0].tolist():
        dx = m2[g, 0].item() - jj
        dy = m2[g, 1].item() - ii
        a, b, c = con[g].tolist()
        alpha = oe[g].item() * np.exp(-(0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy))
        pix = np.argwhere(alpha >= (1 / 255) * (1 + 1e-4))
        tiles = set((pix[:, 0] // ts * tx + pix[:, 1] // ts).tolist())
        for t in tiles:
            s, e = ranges[t]
            assert g in set(ids[s:e].tolist()), f"Gaussian {g} contributes to tile {t} but is not binned there"


@pytest.mark.parametrize("case", [c[1] for c in CASES], ids=[c[0] for c in CASES])
def test_tight_binning_changes_nothing_but_the_pair_count(case, monkeypatch):
    """Dropping the tiles the ellipse does not reach leaves every image and gradient bit-identical (the dropped
    pairs have alpha < 1/255 at every pixel of their tile, so the blend skipped them anyway)."""
    import warpgs.kernels.binning as binning

    scene = make_scene(**case)
    gen = torch.Generator().manual_seed(7)
    weights = {k: torch.rand(scene.height, scene.width, *((3,) if k == "color" else ()), generator=gen)
               for k in ("color", "alpha", "depth")}  # fmt: skip

    def run():
        out, leaves = run_impl(scene, "cpu", grad=True, return_meta=True)
        sum((out[k] * w).sum() for k, w in weights.items()).backward()
        grads = {k: v.grad.clone() for k, v in leaves.items() if isinstance(v, torch.Tensor) and v.grad is not None}
        return out, grads

    tight, g_tight = run()
    full = binning.bin_gaussians
    monkeypatch.setattr(binning, "bin_gaussians", lambda *a, footprint=None, **k: full(*a, **k))
    rect, g_rect = run()
    assert tight["meta"]["isect_ids"].shape[0] < rect["meta"]["isect_ids"].shape[0]
    for k in weights:
        assert torch.equal(tight[k], rect[k]), k
    assert {"means", "quats", "scales", "opacities"} <= set(g_tight), sorted(g_tight)
    for k, g in g_tight.items():
        assert torch.equal(g, g_rect[k]), (k, float((g - g_rect[k]).abs().max()))


@pytest.mark.parametrize("ts", [8, 2], ids=["masked", "retested"])
@pytest.mark.parametrize("change", [+1, -1], ids=["count_more", "count_fewer"])
def test_emit_tiles_stays_in_its_slots_when_the_counts_disagree(change, ts):
    """emit_tiles replays count_tiles' decisions (rectangles of at most MASK_TILES tiles: ``masked``, 8 px
    tiles here) or re-runs its test (larger ones: ``retested``, 2 px tiles, most rectangles here); if a count
    ever disagrees with what emit_tiles finds (two compiled kernels may round differently, see
    kernels/binning.py) a Gaussian must still write only its own slots: missing tiles become sentinel entries
    (tile id = num_tiles, outside every range), extra ones are dropped. Here the counts are perturbed by hand."""
    import warp as wp

    from warpgs.kernels import binning as kb

    wp.init()
    dev = "cpu"
    W = H = 40
    tiles_x = tiles_y = W // ts
    num_tiles = tiles_x * tiles_y
    rng = np.random.default_rng(3)
    n = 30
    m = rng.uniform(0, W, (n, 2)).astype(np.float32)
    sd = rng.uniform(2.0, 6.0, n)
    conic = np.stack([1 / sd**2, np.zeros(n), 1 / sd**2], 1).astype(np.float32)
    opa = np.full(n, 0.8, np.float32)
    r = np.ceil(3.33 * sd)
    rect = np.stack([np.clip(np.floor((m[:, 0] - r) / ts), 0, tiles_x), np.clip(np.floor((m[:, 1] - r) / ts), 0, tiles_y),
                     np.clip(np.ceil((m[:, 0] + r) / ts), 0, tiles_x), np.clip(np.ceil((m[:, 1] + r) / ts), 0, tiles_y)],
                    1).astype(np.int32)  # fmt: skip
    depth = rng.uniform(1, 5, n).astype(np.float32)
    a = lambda x, dt: wp.array(x, dtype=dt, device=dev)  # noqa: E731
    fp = (a(m, wp.vec2), a(conic, wp.vec3), a(opa, float), ts, W, H)
    counted = wp.empty(n, dtype=wp.int64, device=dev)
    reached = wp.empty(n, dtype=wp.uint64, device=dev)
    wp.launch(kb.count_tiles, dim=n, inputs=[a(rect, wp.vec4i), *fp], outputs=[counted, reached], device=dev)
    exact = counted.numpy()
    area = (rect[:, 2] - rect[:, 0]) * (rect[:, 3] - rect[:, 1])
    masked = area <= kb.MASK_TILES
    assert masked.all() if ts == 8 else (~masked).sum() > n // 2  # the path this case is meant to take
    bits = reached.numpy()
    assert np.all([bin(int(b)).count("1") == c for b, c in zip(bits[masked], exact[masked])])
    perturbed = exact.copy()
    hit = np.nonzero(exact > 0)[0][::3]
    perturbed[hit] = np.maximum(perturbed[hit] + change, 0)
    touched = a(perturbed, wp.int64)
    order = np.argsort(depth, kind="stable").astype(np.int32)  # the entries are laid out in depth order
    rank = np.empty(n, np.int32)
    rank[order] = np.arange(n, dtype=np.int32)
    offsets = wp.empty(n, dtype=wp.int64, device=dev)
    wp.utils.array_scan(a(perturbed[order], wp.int64), offsets, inclusive=True)
    count = int(perturbed.sum())
    keys = wp.full(2 * count, -7, dtype=wp.int32, device=dev)  # -7: "never written"
    values = wp.full(2 * count, -7, dtype=wp.int32, device=dev)
    wp.launch(kb.emit_tiles, dim=n, inputs=[a(rank, wp.int32), a(order, wp.int32), touched, offsets, a(rect, wp.vec4i),
                                            tiles_x, num_tiles, 1, *fp, reached],
              outputs=[keys, values], device=dev)  # fmt: skip
    k = keys.numpy()[:count]
    v = values.numpy()[:count]
    assert not np.any(k == -7) and not np.any(v == -7), "a slot was left unwritten"
    assert np.all(keys.numpy()[count:] == -7), "an entry was written past the end"
    start = np.cumsum(perturbed[order]) - perturbed[order]
    assert all(np.all(v[start[i]:start[i] + perturbed[g]] == g) for i, g in enumerate(order)), \
        "a Gaussian wrote outside its slots"
    sentinels = int(np.count_nonzero(k == num_tiles))
    assert sentinels == (len(hit) if change > 0 else 0)
    wp.utils.radix_sort_pairs(keys, values, count, end_bit=kb.tile_key_bits(tiles_x, tiles_y))
    ranges = wp.zeros((num_tiles, 2), dtype=wp.int32, device=dev)
    wp.launch(kb.tile_ranges, dim=count, inputs=[keys, count, num_tiles], outputs=[ranges], device=dev)
    rg = ranges.numpy()
    assert rg.max() <= count - sentinels, "a range reaches into the sentinel entries"
    sk = keys.numpy()[:count]
    for t in range(num_tiles):
        s, e = rg[t]
        assert np.all(sk[s:e] == t)
        assert np.count_nonzero(sk == t) == e - s


@pytest.mark.parametrize("tiles", [(5, 3), (64, 40)], ids=["15_tiles", "2560_tiles"])
def test_depth_then_tile_sort_equals_the_64_bit_key_sort(device, tiles):
    """The binning sorts Gaussians by depth, then their entries by 32-bit tile id (kernels/binning.py steps 2-4).
    That must give exactly the order of a stable sort of ``tile << 32 | bits(depth)`` over entries emitted
    Gaussian by Gaussian: here with many exactly tied depths (ties by index), a 1e-30 and a 1e30 depth, and
    Gaussians that touch no tile."""
    import warp as wp

    from warpgs.kernels import binning as kb

    wp.init()
    tiles_x, tiles_y = tiles
    rng = np.random.default_rng(11)
    n = 400
    x0 = rng.integers(0, tiles_x, n)
    y0 = rng.integers(0, tiles_y, n)
    x1 = np.minimum(x0 + rng.integers(0, 4, n), tiles_x)  # width 0: touches nothing
    y1 = np.minimum(y0 + rng.integers(1, 4, n), tiles_y)
    rect = np.stack([x0, y0, x1, y1], 1).astype(np.int32)
    touched = ((x1 - x0) * (y1 - y0)).astype(np.int64)
    depth = rng.choice(np.float32([0.5, 1.0, 1.0000001, 2.0, 7.25]), n).astype(np.float32)
    depth[3], depth[9] = 1e-30, 1e30
    arr = lambda x, dt: wp.array(x, dtype=dt, device=device)  # noqa: E731
    b = kb.bin_gaussians(arr(rect, wp.vec4i), arr(touched, wp.int64), arr(depth, float), tiles_x, tiles_y, device)
    keys, ids = [], []
    bits = depth.view(np.uint32).astype(np.int64)
    for g in range(n):
        for ty in range(y0[g], y1[g]):
            for tx in range(x0[g], x1[g]):
                keys.append(((ty * tiles_x + tx) << 32) | bits[g])
                ids.append(g)
    keys, ids = np.array(keys), np.array(ids)
    order = np.argsort(keys, kind="stable")
    assert b.count == len(keys)
    assert np.array_equal(b.gaussian_ids.numpy(), ids[order]), "entries not in (tile, depth, index) order"
    assert np.array_equal(b.tile_ids.numpy(), keys[order] >> 32)
    rg = b.ranges.numpy()
    for t in range(tiles_x * tiles_y):
        assert rg[t, 1] - rg[t, 0] == np.count_nonzero((keys >> 32) == t)
