"""``warpgs.cpu_parallel.launch_rows``: per-row CPU launches split over threads give bit-identical results to one
launch (row-local kernels), respect the alignment a ``tid % row`` table needs, and refuse per-row arguments of
the wrong length. Also the whole render + backward with every per-Gaussian launch split (3 threads, tiny
ranges) against one thread, and the deferred pass cut into row bands (``row_bands``) against one band."""

import importlib

import numpy as np
import pytest
import warp as wp

import warpgs
from warpgs import cpu_parallel
from warpgs.cpu_parallel import Rows, launch_rows
from warpgs.kernels import adam as _adam
from conftest import make_scene


@pytest.fixture
def threads(monkeypatch):
    def set_threads(t, min_rows=1):
        monkeypatch.setenv("WARPGS_CPU_THREADS", str(t))
        monkeypatch.setattr(cpu_parallel, "MIN_ROWS_PER_THREAD", min_rows)
        monkeypatch.setattr(cpu_parallel, "MEMORY_BOUND_MIN_ROWS", min_rows)

    return set_threads


def _adam_once(n, row, lr_scale):
    rng = np.random.default_rng(n)
    p, g, m, v = (wp.array(rng.normal(size=n).astype(np.float32), dtype=float) for _ in range(4))
    scale = wp.array(lr_scale, dtype=float)
    launches = launch_rows(_adam.adam_step, n, inputs=[Rows(p), Rows(g), Rows(m), Rows(v), 0.9, 0.1, 0.999, 0.001,
                                                        0.01, 0.3, 1e-15, 1, scale, row, 1, row], device="cpu",
                         align=row)
    return launches, p.numpy(), m.numpy(), v.numpy()


def test_split_adam_is_bit_identical_and_row_aligned(threads):
    row = 16
    n = row * 37  # 37 rows over 3 threads: uneven ranges
    scale = np.linspace(0.05, 1.0, row).astype(np.float32)  # a per-position pattern: misalignment would show
    threads(1)
    one, *ref = _adam_once(n, row, scale)
    threads(3)
    three, *got = _adam_once(n, row, scale)
    assert (one, three) == (1, 3)
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a, b)


def test_split_adam_row_prefix_is_bit_identical(threads):
    """Adam on the first 3 of every 48 floats (the trainer's SH bands at degree 0), one thread vs three."""
    from warpgs.optim import Adam

    rng = np.random.default_rng(3)
    p0, g0 = (rng.normal(size=(37, 16, 3)).astype(np.float32) for _ in range(2))

    def run():
        p = wp.array(p0, dtype=wp.vec3)
        opt = Adam()
        opt.add_group("sh", p, 0.01, row_lr_scale=np.linspace(0.05, 1.0, 48))
        opt.set_row_prefix("sh", 3)
        for _ in range(3):
            opt.step({"sh": wp.array(g0, dtype=wp.vec3)})
        return opt.launches, p.numpy()

    threads(1)
    one, ref = run()
    threads(3)
    three, got = run()
    assert (one, three) == (3, 9)
    np.testing.assert_array_equal(ref, got)
    np.testing.assert_array_equal(got[:, 1:], p0[:, 1:])  # only the prefix moved


def test_small_launches_are_not_split(threads):
    threads(2, min_rows=1000)
    assert _adam_once(1999, 1, np.ones(1, np.float32))[0] == 1
    assert _adam_once(2000, 1, np.ones(1, np.float32))[0] == 2


def test_per_row_argument_of_wrong_length_is_refused():
    a = wp.zeros(10, dtype=float)
    with pytest.raises(ValueError, match="9 rows, the launch 10"):
        launch_rows(_adam.adam_step, 10, inputs=[Rows(a), Rows(a[:9]), Rows(a), Rows(a), 0.9, 0.1, 0.999, 0.001,
                                                 0.01, 0.3, 1e-15, 1, a, 1, 0, 1], device="cpu")


def _render_grads(sc):
    params = dict(means=sc.means.numpy(), quats=sc.quats.numpy(), log_scales=np.log(sc.scales.numpy()),
                  opacity_logits=np.log(sc.opacities.numpy() / (1 - sc.opacities.numpy())),
                  sh=sc.colors_or_sh.numpy(), refl_logits=np.full(sc.means.shape[0], -1.0, np.float32))
    g = warpgs.Gaussians.from_numpy(params)
    cam = warpgs.Camera(sc.viewmat.numpy(), sc.K.numpy(), sc.width, sc.height)
    env = warpgs.EnvMap.random(resolution=4, seed=1)
    r = warpgs.render(g, cam, env, mode="deferred", sh_degree=sc.sh_degree, background=sc.background.numpy())
    v = np.random.default_rng(3).normal(size=(sc.height, sc.width, 3)).astype(np.float32)
    grads = r.backward(wp.array(v, dtype=wp.vec3))
    b = r.raster.binning
    out = {k: (a.numpy() if a is not None else None) for k, a in grads.as_dict().items()}
    out.update(binning_ids=b.gaussian_ids.numpy(), binning_tiles=b.tile_ids.numpy())
    return r.image.numpy(), out


def test_render_and_backward_do_not_depend_on_the_row_split(threads):
    """Same blend split (3 threads) both times; per-Gaussian launches (the binning's tile tests among them)
    whole, then cut into ~17-row ranges."""
    sc = make_scene(seed=4, n=50, width=24, height=20, sh_degree=3, background="rgb")
    threads(3, min_rows=10**9)
    img1, g1 = _render_grads(sc)
    threads(3, min_rows=1)
    img3, g3 = _render_grads(sc)
    np.testing.assert_array_equal(img1, img3)
    for k in g1:
        if g1[k] is not None:
            np.testing.assert_array_equal(g3[k], g1[k], err_msg=k)


def test_row_bands_cover_the_image_once(threads):
    threads(3)
    for h, w, min_pixels, want in ((20, 24, 1, 3), (2, 24, 1, 2), (20, 24, 200, 2), (20, 24, 10**9, 1)):
        bands = cpu_parallel.row_bands(h, w, "cpu", min_pixels)
        assert len(bands) == want
        assert [r0 for r0, _ in bands] == list(np.cumsum([0] + [n for _, n in bands[:-1]]))
        assert sum(n for _, n in bands) == h and all(n > 0 for _, n in bands)


@pytest.mark.parametrize("background", ["rgb", "pixel"])
def test_deferred_pass_in_row_bands(threads, monkeypatch, background):
    """The deferred pass and its adjoint in 3 row bands (uneven: 20 rows) against one band, the blend split the
    same both times: the image and every per-pixel gradient bit for bit; the env-map gradient (each band adds
    into its own buffer, summed in band order) within float rounding of the order."""
    sc = make_scene(seed=5, n=60, width=24, height=20, sh_degree=1, background=background)
    threads(3)
    monkeypatch.setattr(cpu_parallel, "MIN_PIXELS_PER_BAND", 10**9)
    img1, g1 = _render_grads(sc)
    monkeypatch.setattr(cpu_parallel, "MIN_PIXELS_PER_BAND", 1)
    assert len(cpu_parallel.row_bands(sc.height, sc.width, "cpu")) == 3
    img3, g3 = _render_grads(sc)
    np.testing.assert_array_equal(img1, img3)
    assert np.abs(g1["envmap"]).max() > 0
    for k in g1:
        if g1[k] is None:
            continue
        if k == "envmap":
            np.testing.assert_allclose(g3[k], g1[k], rtol=1e-5, atol=1e-6 * np.abs(g1[k]).max(), err_msg=k)
        else:
            np.testing.assert_array_equal(g3[k], g1[k], err_msg=k)


def test_guided_claims_hand_out_every_chunk_once_in_order():
    R = importlib.import_module("warpgs.rasterize")
    for n_chunks, n_threads in ((32, 2), (48, 3), (5, 4), (1, 2)):
        claim, runs = R._guided_claims(n_chunks, n_threads), []
        while (run := claim()) is not None:
            runs.append(run)
        assert [c0 for c0, _ in runs] == list(np.cumsum([0] + [m for _, m in runs[:-1]]))
        assert sum(m for _, m in runs) == n_chunks and all(m >= 1 for _, m in runs)
        assert [m for _, m in runs] == sorted((m for _, m in runs), reverse=True)  # big runs first


@pytest.mark.parametrize("n_threads", [2, 3])
def test_claimed_forward_chunks_match_one_thread(threads, n_threads):
    """The blend forward with its tile chunks claimed at run time (63 tiles of 8x8: a short last chunk) gives
    every output bit for bit as one thread; unzeroed buffers are poisoned, so a tile the claims skipped would
    show."""
    from warpgs.kernels import reuse

    sc = make_scene(seed=6, n=200, width=72, height=56, sh_degree=1, background="rgb")

    def outputs():
        args = [wp.array(getattr(sc, k).numpy(), dtype=t) for k, t in
                (("means", wp.vec3), ("quats", wp.vec4), ("scales", wp.vec3), ("opacities", float),
                 ("colors_or_sh", wp.vec3))]  # fmt: skip
        r = warpgs.rasterize(*args, sc.viewmat.numpy(), sc.K.numpy(), sc.width, sc.height, sh_degree=sc.sh_degree)
        assert r.settings.tiles_x * r.settings.tiles_y == 63
        return [a.numpy().copy() for a in (r.color, r.alpha, r.depth, r.final_T, r.last_contributor)]

    with reuse.poisoned_buffers():
        threads(1)
        want = outputs()
        assert np.isfinite(want[0]).all() and np.isfinite(want[3]).all()  # (NaN: a pixel no launch wrote)
        threads(n_threads)
        for w, g in zip(want, outputs()):
            np.testing.assert_array_equal(g, w)
