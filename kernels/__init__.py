"""Hand-written Warp kernels of warpgs, one module per pipeline stage, forward and adjoint side by side.

- :mod:`.sh` -- spherical-harmonics colour
- :mod:`.projection` -- EWA projection, culling, tile rectangles, shortest-axis normals
- :mod:`.binning` -- tile keys, radix sort, per-tile ranges
- :mod:`.blend` -- front-to-back blending of colour and extra channels
- :mod:`.envmap` -- the cube environment map: seamless bilinear lookup, lat-long conversions
- :mod:`.deferred` -- the per-pixel deferred reflection pass (and per-Gaussian forward shading)
- :mod:`.loss` -- fused L1 + SSIM loss and its gradient
- :mod:`.evidence` -- the ``--reflection auto`` decision's evidence: per-texel and per-row sums (forward only)
- :mod:`.adam` -- Adam and the row bookkeeping of densification
- :mod:`.order` -- Morton codes of the means: the Gaussians' storage order
- :mod:`.activations` -- exp / sigmoid parameter activations
- :mod:`.knn` -- k-nearest-neighbour distances (initial scales)
- :mod:`.nonfinite` -- one flag per array that holds a NaN or an infinity (NaN safety)
- :mod:`.reuse` -- host side: recorded launches and the buffer pool kept between iterations
- :mod:`.options` -- :class:`~.options.KernelOptions` and the environment variables, read there only

This package imports only ``warp`` and ``numpy``.
"""
