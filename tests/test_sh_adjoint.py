"""The SH adjoint's two forms (kernels/sh.py) agree: ``sh_backward`` (one thread per Gaussian, the CPU path) and
``sh_backward_coefficients`` + ``sh_backward_direction`` (one thread per coefficient, then one per Gaussian:
the CUDA path, with coalesced coefficient writes).

Both compute each value with the same expressions (``_sh_basis`` and ``_sh_mean_grad``), so on CPU they
agree bit for bit; on CUDA the compiler may contract the two kernels' arithmetic differently: 1e-6 of each
output's largest value. Cases: degrees 0-3, rows of exactly the used coefficients and of 16, culled Gaussians
(``radii == 0``: zero rows, ``v_means`` untouched), clamped colour channels; the outputs start filled with a
sentinel so a coefficient left unwritten shows. The math itself is checked against the float64 reference
through the rasterizer (test_rasterize.py), on CUDA through the split form.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp

from warpgs._warp import init_warp
from warpgs.kernels import sh as ksh

init_warp()

SENTINEL = 9.0


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize("full_rows", [False, True])
def test_split_sh_adjoint_equals_one_thread_per_gaussian(device, degree, full_rows):
    rng = np.random.default_rng(degree * 2 + full_rows)
    n = 300
    k = 16 if full_rows else (degree + 1) ** 2
    means = (rng.normal(size=(n, 3)) * 2.0).astype(np.float32)
    sh = rng.normal(size=(n, k, 3)).astype(np.float32)
    radii = np.where(rng.random((n, 1)) < 0.2, 0, 3).repeat(2, axis=1).astype(np.int32)
    colors = np.maximum(rng.normal(size=(n, 3)), 0.0).astype(np.float32)  # zeros: clamped channels
    v_colors = rng.normal(size=(n, 3)).astype(np.float32)
    v_means0 = rng.normal(size=(n, 3)).astype(np.float32)

    def arr(a, dtype):
        return wp.array(a, dtype=dtype, device=device)

    campos = wp.vec3(0.3, -0.2, 0.1)
    args = [arr(means, wp.vec3), arr(sh, wp.vec3), degree, campos, arr(radii, wp.vec2i), arr(colors, wp.vec3),
            arr(v_colors, wp.vec3)]  # fmt: skip

    def outputs():
        return arr(np.full((n, k, 3), SENTINEL, np.float32), wp.vec3), arr(v_means0, wp.vec3)

    v_sh_a, v_means_a = outputs()
    wp.launch(ksh.sh_backward, dim=n, inputs=args, outputs=[v_sh_a, v_means_a], device=device)
    v_sh_b, v_means_b = outputs()
    wp.launch(ksh.sh_backward_coefficients, dim=n * k, inputs=[args[0], *args[2:]], outputs=[v_sh_b], device=device)
    wp.launch(ksh.sh_backward_direction, dim=n, inputs=args, outputs=[v_means_b], device=device)
    a = (v_sh_a.numpy(), v_means_a.numpy())
    b = (v_sh_b.numpy(), v_means_b.numpy())

    culled = radii[:, 0] == 0
    used = (degree + 1) ** 2
    for v_sh in (a[0], b[0]):
        assert not (v_sh == SENTINEL).any(), "a coefficient was left unwritten"
        assert not v_sh[culled].any() and not v_sh[:, used:].any()
    for v_means in (a[1], b[1]):
        np.testing.assert_array_equal(v_means[culled], v_means0[culled])
    assert np.abs(a[0]).max() > 0  # the case is not trivial (degree 0 has no direction gradient)
    assert (np.abs(a[1] - v_means0).max() > 0) == (degree > 0)
    for name, x, y in (("v_sh", a[0], b[0]), ("v_means", a[1], b[1])):
        if device == "cpu":
            np.testing.assert_array_equal(y, x, err_msg=name)
        else:
            np.testing.assert_allclose(y, x, rtol=0, atol=1e-6 * float(np.abs(x).max()), err_msg=name)
