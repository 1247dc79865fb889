"""The sphere domain of real scenes: a penalty on the reflection strength of Gaussians outside it.

    L_scope = w * mean_{i outside} sigmoid(refl_logit_i),   outside: |mean_i - c|^2 > r^2        ([ref], w = 0.4)
    dL/drefl_logit_i = w / n_outside * r_i (1 - r_i)   for outside i

Two launches and no host sync: ``count_outside`` (atomic count), then ``add_outside_refl_penalty``.
"""

import warp as wp


@wp.kernel(enable_backward=False)
def count_outside(means: wp.array(dtype=wp.vec3), center: wp.vec3, radius_sq: float, count: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if wp.length_sq(means[i] - center) > radius_sq:
        wp.atomic_add(count, 0, 1)


@wp.kernel(enable_backward=False)
def add_outside_refl_penalty(
    means: wp.array(dtype=wp.vec3),
    center: wp.vec3,
    radius_sq: float,
    refl_logits: wp.array(dtype=float),
    weight: float,
    count: wp.array(dtype=wp.int32),
    v_refl_logits: wp.array(dtype=float),
):
    i = wp.tid()
    if wp.length_sq(means[i] - center) > radius_sq:
        r = 1.0 / (1.0 + wp.exp(-refl_logits[i]))
        v_refl_logits[i] = v_refl_logits[i] + weight / float(wp.max(count[0], 1)) * r * (1.0 - r)
