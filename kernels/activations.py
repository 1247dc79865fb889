"""Parameter activations of the trainer's Gaussians, forward and adjoint (one thread per Gaussian).

The rasterizer takes activated values; the trainer stores raw ones::

    scale = exp(log_scale)          d scale / d log_scale = scale
    opacity = sigmoid(logit)        d opacity / d logit = opacity (1 - opacity)
    refl = sigmoid(refl_logit)      (same)
"""

import warp as wp


@wp.func
def sigmoid(x: float):
    return 1.0 / (1.0 + wp.exp(-x))


@wp.kernel(enable_backward=False)
def activate_forward(
    log_scales: wp.array(dtype=wp.vec3),
    opacity_logits: wp.array(dtype=float),
    refl_logits: wp.array(dtype=float),
    scales: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    refl: wp.array(dtype=float),
):
    i = wp.tid()
    s = log_scales[i]
    scales[i] = wp.vec3(wp.exp(s[0]), wp.exp(s[1]), wp.exp(s[2]))
    opacities[i] = sigmoid(opacity_logits[i])
    refl[i] = sigmoid(refl_logits[i])


@wp.kernel(enable_backward=False)
def activate_backward(
    scales: wp.array(dtype=wp.vec3),
    opacities: wp.array(dtype=float),
    refl: wp.array(dtype=float),
    v_scales: wp.array(dtype=wp.vec3),
    v_opacities: wp.array(dtype=float),
    v_refl: wp.array(dtype=float),
    has_v_refl: int,
    v_log_scales: wp.array(dtype=wp.vec3),
    v_opacity_logits: wp.array(dtype=float),
    v_refl_logits: wp.array(dtype=float),
):
    i = wp.tid()
    v_log_scales[i] = wp.cw_mul(v_scales[i], scales[i])
    o = opacities[i]
    v_opacity_logits[i] = v_opacities[i] * o * (1.0 - o)
    if has_v_refl != 0:
        r = refl[i]
        v_refl_logits[i] = v_refl[i] * r * (1.0 - r)
