"""Hand-written Warp kernels of warpgs, one module per pipeline stage, forward and adjoint side by side.

- :mod:`.sh` -- spherical-harmonics colour
- :mod:`.projection` -- EWA projection, culling, tile rectangles, shortest-axis normals
- :mod:`.binning` -- tile keys, radix sort, per-tile ranges
- :mod:`.blend` -- front-to-back blending of colour and extra channels

This package imports only ``warp`` and ``numpy``.
"""
