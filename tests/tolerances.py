"""Per-quantity tolerances: float32 implementation vs float64 reference.

Calibrated on the random scenes of this suite (see the final report in the
test-suite notes): the observed worst case is quoted next to each bound; the
bounds leave roughly 3-10x head-room.  Never loosen one globally to make a
failure pass: find out which quantity is off and why first.
"""

# --- projection outputs (visible, unambiguous Gaussians) -----------------
# means2d in pixels: float32 ulp at 64 px is 7.6e-6; observed max ~1.5e-5
MEANS2D_ATOL = 1e-4
MEANS2D_RTOL = 1e-6
# conics (a, b, c): relative to the conic's own magnitude max(|a|,|c|); observed ~2e-6
CONICS_RTOL_OF_MAX = 3e-5
# depths: float32 of Rv m + tv with |terms| ~ 10: observed ~5e-7
DEPTHS_ATOL = 1e-5
DEPTHS_RTOL = 1e-6

# --- images (unambiguous pixels) ------------------------------------------
# values in [0, 1]: observed max ~5e-6 (float32 accumulation over <=70 splats)
COLOR_ATOL = 2e-5
ALPHA_ATOL = 2e-5
NORMAL_ATOL = 2e-5
# extra channels ~N(0,1): absolute plus relative part
EXTRA_ATOL = 3e-5
EXTRA_RTOL = 1e-5
# expected depth = sum(w z)/alpha, z up to 8: observed ~6e-5 where alpha is
# small (ratio of two float32 sums)
DEPTH_ATOL = 2e-5
DEPTH_RTOL = 5e-5

# --- gradients --------------------------------------------------------------
# |g - g_ref| <= rtol |g_ref| + atol_frac * max|g_ref|   (per input tensor)
# observed needs at rtol 1e-3: atol_frac <= ~1e-5 for every input
GRAD_RTOL = 1e-3
GRAD_ATOL_FRAC = {
    "means": 1e-4,
    "quats": 1e-4,
    "scales": 1e-4,
    "opacities": 1e-4,
    "colors_or_sh": 1e-4,
    "extra": 1e-4,
    "background": 1e-4,
}
