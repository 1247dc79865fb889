"""Per-quantity tolerances: float32 implementation vs float64 reference.

Calibrated on 80 random scenes (the 10 configurations of test_rasterize.py
x 8 seeds, CPU): "observed" is the worst case seen for the implementation,
and for gradients also for the float32 run of the reference itself (same
magnitude: the residue is float32 rounding, not a formula difference).
Bounds leave roughly 3-10x head-room.  Never loosen one globally to make a
failure pass: find out which quantity is off and why first.
"""

# --- projection outputs (visible, unambiguous Gaussians) -----------------
# means2d in pixels: float32 ulp at 64 px is 7.6e-6; observed 1.6e-5
MEANS2D_ATOL = 1e-4
MEANS2D_RTOL = 1e-6
# conics (a, b, c) relative to max(|a|, |c|) of the same Gaussian; observed 7.8e-6
CONICS_RTOL_OF_MAX = 3e-5
# depths (camera z, 2..8): observed 1.1e-6
DEPTHS_ATOL = 1e-5
DEPTHS_RTOL = 1e-6

# --- images (unambiguous pixels) ------------------------------------------
# colour / alpha / normal in [0, 1]: observed 5.0e-6 / 7.7e-6 / 7.2e-6
COLOR_ATOL = 2e-5
ALPHA_ATOL = 3e-5
NORMAL_ATOL = 3e-5
# extra channels ~N(0, 1): observed 1.5e-5 absolute
EXTRA_ATOL = 5e-5
EXTRA_RTOL = 1e-5
# expected depth sum(w z)/alpha, z up to 8: observed 5.7e-5 absolute, i.e.
# 5.5e-6 relative beyond the 2e-5 absolute part (worst where alpha is small)
DEPTH_ATOL = 2e-5
DEPTH_RTOL = 5e-5

# --- gradients --------------------------------------------------------------
# |g - g_ref| <= GRAD_RTOL |g_ref| + atol_frac * max|g_ref|  (per input tensor)
# observed atol_frac needed at rtol 1e-3 (impl / float32 reference):
#   means 9.3e-6, quats 4.2e-5 / 4.7e-5, scales 1.6e-5, opacities 2.4e-5 / 2.7e-5,
#   colors_or_sh 6.5e-7, extra 1.6e-6, background 0
# (the geometric ones carry the float32 cancellation of the expected-depth
# gradient (z_i - D)/alpha on faint pixels)
GRAD_RTOL = 1e-3
GRAD_ATOL_FRAC = {
    "means": 1e-4,
    "quats": 2e-4,
    "scales": 1e-4,
    "opacities": 2e-4,
    "colors_or_sh": 2e-5,
    "extra": 2e-5,
    "background": 2e-5,
}
