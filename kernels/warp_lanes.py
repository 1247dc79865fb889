"""Warp-lane (32-thread SIMT group) and thread-block helpers for CUDA kernels, identities on CPU.

A gradient that every pixel of a tile adds to the same Gaussian is summed across the 32 lanes of a CUDA warp
with register shuffles first, and only lane 0 issues the atomic: 32x fewer atomics on the hottest addresses.
On CPU (one thread at a time, no lanes) each helper is the identity and every thread is its own leader, so a
kernel written with them means the same thing on both devices.

Contract on CUDA: every lane of the warp must call a reducing helper together (warp-uniform control flow; full
mask). Kernels using them launch 1-D with block sizes that are multiples of 32 and never ``return`` early.

**Reduce-scatter** (``lane_scatter16`` / ``lane_scatter32``): P values per lane summed over the warp in
P - 1 shuffles (plus one) instead of ``5 P``: at each step a lane keeps one half of its values and swaps the
other half with the partner ``lane ^ offset`` (offset 16 for P = 32, then 8, 4, 2, 1), adding what it gets;
afterwards lane L holds the warp's total of component ``L & (P - 1)`` (for P = 16 also on lane L + 16, after a
last ``+= shfl(16)``). ``lane_component16`` / ``lane_component32`` give that component (-1 on a duplicate lane),
so P lanes can issue P atomics to P neighbouring addresses in one instruction instead of lane 0 issuing P
one after another. On CPU there are no lanes: never called there (the component is -1; the sum 0).

Block helpers (``block_sync``, ``block_max``, ``block_all``) are barriers: every thread of the block must reach
them together (block-uniform control flow). ``batch_buffer()`` is the address of one static shared-memory
array of ``BATCH_BUFFER_FLOATS`` floats per block (16-byte aligned), read and written a quad of 4 floats at a
time with ``shared_load4``/``shared_store4`` (128-bit accesses; ``int_bits``/``float_bits`` carry an int in a
float lane); the blend stages a batch of Gaussians there. On CPU these helpers are never reached with a non-zero batch (the blend passes ``batch = 0`` there); they return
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


# 256 Gaussians (one 16x16 tile's batch) x (12 fields + up to 8 extra channels) x 4 B = 20 KiB per block
BATCH_BUFFER_FLOATS = 256 * 20

_BATCH_BUFFER = f"""
#if defined(__CUDA_ARCH__)
    __shared__ __align__(16) float batch_floats[{BATCH_BUFFER_FLOATS}];
    return (wp::uint64)(&batch_floats[0]);
#else
    return (wp::uint64)0;
#endif
"""

_STORE4 = """
#if defined(__CUDA_ARCH__)
    reinterpret_cast<float4*>(p)[i] = make_float4(v.c[0], v.c[1], v.c[2], v.c[3]);
#endif
"""

_LOAD4 = """
#if defined(__CUDA_ARCH__)
    const float4 q = reinterpret_cast<const float4*>(p)[i];
    return wp::vec4(q.x, q.y, q.z, q.w);
#else
    return wp::vec4(0.0f);
#endif
"""

_FLOAT_BITS = """
#if defined(__CUDA_ARCH__)
    return __float_as_int(x);
#else
    union { float f; int i; } u;
    u.f = x;
    return u.i;
#endif
"""

_INT_BITS = """
#if defined(__CUDA_ARCH__)
    return __int_as_float(x);
#else
    union { float f; int i; } u;
    u.i = x;
    return u.f;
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


@wp.func_native(_STORE4)
def shared_store4(p: wp.uint64, i: int, v: wp.vec4):
    """Store ``v`` as the i-th 16-byte quad of the buffer (one 128-bit shared store; CUDA only)."""
    ...


@wp.func_native(_LOAD4)
def shared_load4(p: wp.uint64, i: int) -> wp.vec4:
    """The i-th 16-byte quad of the buffer (one 128-bit shared load; zeros on CPU)."""
    ...


@wp.func_native(_FLOAT_BITS)
def float_bits(x: float) -> int:
    """The 32 bits of ``x`` as an int (an int carried in a float lane of a quad)."""
    ...


@wp.func_native(_INT_BITS)
def int_bits(x: int) -> float:
    """The 32 bits of ``x`` as a float (inverse of :func:`float_bits`)."""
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

def _scatter_snippet(width: int) -> str:
    """CUDA source of the reduce-scatter of ``width`` (16 or 32) floats ``x`` (see the module docstring)."""
    steps = []
    half = width // 2
    while half >= 1:  # keep one half, swap the other with lane ^ half, add
        steps.append(f"""
    {{
        const bool up = (lane & {half}) != 0;
        #pragma unroll
        for (int i = 0; i < {half}; ++i) {{
            const float send = up ? v[i] : v[i + {half}];
            const float keep = up ? v[i + {half}] : v[i];
            v[i] = keep + __shfl_xor_sync(0xffffffffu, send, {half});
        }}
    }}""")
        half //= 2
    last = "\n    v[0] += __shfl_xor_sync(0xffffffffu, v[0], 16);" if width == 16 else ""
    return f"""
#if defined(__CUDA_ARCH__)
    const unsigned lane = threadIdx.x & 31;
    float v[{width}];
    #pragma unroll
    for (int i = 0; i < {width}; ++i) v[i] = x.c[i];{"".join(steps)}{last}
    return v[0];
#else
    return 0.0f;
#endif
"""


_SCATTER16 = _scatter_snippet(16)
_SCATTER32 = _scatter_snippet(32)

_COMPONENT16 = """
#if defined(__CUDA_ARCH__)
    return (threadIdx.x & 16) ? -1 : (int)(threadIdx.x & 15);
#else
    return -1;
#endif
"""

_COMPONENT32 = """
#if defined(__CUDA_ARCH__)
    return (int)(threadIdx.x & 31);
#else
    return -1;
#endif
"""

vec16f = wp.types.vector(length=16, dtype=wp.float32)
vec32f = wp.types.vector(length=32, dtype=wp.float32)


@wp.func_native(_SCATTER16)
def lane_scatter16(x: vec16f) -> float:
    """The warp's total of component ``lane_component16()`` of ``x`` (a reduce-scatter; CUDA only)."""
    ...


@wp.func_native(_SCATTER32)
def lane_scatter32(x: vec32f) -> float:
    """The warp's total of component ``lane_component32()`` of ``x`` (a reduce-scatter; CUDA only)."""
    ...


@wp.func_native(_COMPONENT16)
def lane_component16() -> int:
    """The component of :func:`lane_scatter16`'s result on this lane, -1 on lanes 16-31 (duplicates)."""
    ...


@wp.func_native(_COMPONENT32)
def lane_component32() -> int:
    """The component of :func:`lane_scatter32`'s result on this lane."""
    ...
