"""Warp-lane (32-thread SIMT group) and thread-block helpers for CUDA kernels, identities on CPU.

A gradient that every pixel of a tile adds to the same Gaussian is summed across the 32 lanes of a CUDA warp
with register shuffles first, and only lane 0 issues the atomic: 32x fewer atomics on the hottest addresses.
On CPU (one thread at a time, no lanes) each helper is the identity and every thread is its own leader, so a
kernel written with them means the same thing on both devices.

Contract on CUDA: every lane of the warp must call a reducing helper together (warp-uniform control flow; full
mask). Kernels using them launch 1-D with block sizes that are multiples of 32 and never ``return`` early.

Block helpers (``block_sync``, ``block_max``, ``block_all``) are barriers: every thread of the block must reach
them together (block-uniform control flow). ``batch_buffer()`` is the address of one static shared-memory
array of ``BATCH_BUFFER_FLOATS`` floats per block, read and written with ``shared_load``/``shared_store`` (and
the ``_int`` forms, which reinterpret the same 4-byte words); the blend stages a batch of Gaussians there. On
CPU these helpers are never reached with a non-zero batch (the blend passes ``batch = 0`` there); they return
zeros and the barriers are no-ops.
"""

import warp as wp

_SUM = """
#if defined(__CUDA_ARCH__)
    float s = x;
    for (int offset = 16; offset > 0; offset >>= 1)
        s += __shfl_xor_sync(0xffffffffu, s, offset);
    return s;
#else
    return x;
#endif
"""

_MAX_INT = """
#if defined(__CUDA_ARCH__)
    int m = x;
    for (int offset = 16; offset > 0; offset >>= 1)
        m = max(m, __shfl_xor_sync(0xffffffffu, m, offset));
    return m;
#else
    return x;
#endif
"""

_ANY = """
#if defined(__CUDA_ARCH__)
    return __any_sync(0xffffffffu, x != 0) ? 1 : 0;
#else
    return x != 0 ? 1 : 0;
#endif
"""

_LEADER = """
#if defined(__CUDA_ARCH__)
    return (threadIdx.x & 31) == 0 ? 1 : 0;
#else
    return 1;
#endif
"""


# 256 Gaussians (one 16x16 tile's batch) x (11 fields + up to 8 extra channels) x 4 B = 19 KiB per block
BATCH_BUFFER_FLOATS = 256 * 19

_BATCH_BUFFER = f"""
#if defined(__CUDA_ARCH__)
    __shared__ float batch_floats[{BATCH_BUFFER_FLOATS}];
    return (wp::uint64)(&batch_floats[0]);
#else
    return (wp::uint64)0;
#endif
"""

_STORE = """
#if defined(__CUDA_ARCH__)
    reinterpret_cast<float*>(p)[i] = v;
#endif
"""

_LOAD = """
#if defined(__CUDA_ARCH__)
    return reinterpret_cast<const float*>(p)[i];
#else
    return 0.0f;
#endif
"""

_STORE_INT = """
#if defined(__CUDA_ARCH__)
    reinterpret_cast<int*>(p)[i] = v;
#endif
"""

_LOAD_INT = """
#if defined(__CUDA_ARCH__)
    return reinterpret_cast<const int*>(p)[i];
#else
    return 0;
#endif
"""

_BLOCK_SYNC = """
#if defined(__CUDA_ARCH__)
    __syncthreads();
#endif
"""

_BLOCK_MAX = """
#if defined(__CUDA_ARCH__)
    __shared__ int block_max_value;
    __syncthreads();
    if (threadIdx.x == 0) block_max_value = -2147483647 - 1;
    __syncthreads();
    atomicMax(&block_max_value, x);
    __syncthreads();
    return block_max_value;
#else
    return x;
#endif
"""

_BLOCK_ALL = """
#if defined(__CUDA_ARCH__)
    return __syncthreads_and(x != 0) ? 1 : 0;
#else
    return x != 0 ? 1 : 0;
#endif
"""


@wp.func_native(_BATCH_BUFFER)
def batch_buffer() -> wp.uint64:
    """Address of this block's shared batch buffer (CUDA); 0 on CPU."""
    ...


@wp.func_native(_STORE)
def shared_store(p: wp.uint64, i: int, v: float):
    ...


@wp.func_native(_LOAD)
def shared_load(p: wp.uint64, i: int) -> float:
    ...


@wp.func_native(_STORE_INT)
def shared_store_int(p: wp.uint64, i: int, v: int):
    ...


@wp.func_native(_LOAD_INT)
def shared_load_int(p: wp.uint64, i: int) -> int:
    ...


@wp.func_native(_BLOCK_SYNC)
def block_sync():
    """__syncthreads() on CUDA; nothing on CPU."""
    ...


@wp.func_native(_BLOCK_MAX)
def block_max(x: int) -> int:
    """Maximum of ``x`` over the thread block (a barrier); ``x`` on CPU."""
    ...


@wp.func_native(_BLOCK_ALL)
def block_all(x: int) -> int:
    """1 if ``x`` is non-zero on every thread of the block (a barrier)."""
    ...


@wp.func_native(_SUM)
def lane_sum(x: float) -> float:
    """Sum of ``x`` over the warp's 32 lanes (every lane gets it); ``x`` on CPU."""
    ...


@wp.func_native(_MAX_INT)
def lane_max(x: int) -> int:
    """Maximum of ``x`` over the warp's lanes; ``x`` on CPU."""
    ...


@wp.func_native(_ANY)
def lane_any(x: int) -> int:
    """1 if ``x`` is non-zero on any lane of the warp."""
    ...


@wp.func_native(_LEADER)
def lane_leader() -> int:
    """1 on lane 0 of each warp (the lane that issues the reduced atomics); 1 on CPU."""
    ...


@wp.func
def lane_sum2(v: wp.vec2):
    return wp.vec2(lane_sum(v[0]), lane_sum(v[1]))


@wp.func
def lane_sum3(v: wp.vec3):
    return wp.vec3(lane_sum(v[0]), lane_sum(v[1]), lane_sum(v[2]))
