"""Host-work reuse (warpgs.kernels.reuse): recorded launches and the buffer pool must not change any result.

* a replayed launch equals a plain ``wp.launch`` for every argument kind that changes between calls (arrays,
  scalars, vectors, matrices, the launch size), also when two argument sets alternate (two records);
* a pooled buffer is never handed out while anything still references it (a view, a torch tensor), and is
  reused once it is free;
* renders through ``warpgs.torch`` with reuse equal those made of plain Warp calls (``reuse.plain_calls``), bit
  for bit, over a sequence of
  calls that changes the camera, the Gaussian count and the image size, while earlier outputs are still held
  (an output of call k must not be overwritten by call k+1); on CPU with 1 and 2 threads. Images are compared
  bit for bit; gradients too on CPU, and to 1e-5 of their largest value on CUDA (float atomics);
* with every unzeroed buffer handed out poisoned (``reuse.poisoned_buffers``: floats NaN, integers all bits set), renders
  and gradients are unchanged: no kernel reads what it did not write;
* the camera's Warp values (rasterizer, deferred pass) are kept by value: a changed matrix entry or intrinsic
  gives new ones.
"""

from __future__ import annotations

import contextlib

import numpy as np
import pytest
import torch
import warp as wp

from conftest import make_scene, run_impl

import warpgs.torch as wgt
from warpgs._warp import init_warp
from warpgs.kernels import reuse


@wp.kernel
def _affine(a: wp.array(dtype=float), s: float, k: int, v: wp.vec3, m: wp.mat22, out: wp.array(dtype=float)):
    i = wp.tid()
    out[i] = a[i] * s + float(k) + v[1] + m[1, 0]


def _plain(a, s, k, v, m, n):
    out = wp.zeros(n, dtype=float, device=a.device)
    wp.launch(_affine, dim=n, inputs=[a, s, k, v, m], outputs=[out], device=a.device)
    return out.numpy()


@pytest.fixture
def fresh_reuse():
    init_warp()
    reuse.clear()
    yield
    reuse.clear()


def test_replayed_launch_matches_plain_launch(device, fresh_reuse):
    rng = np.random.default_rng(0)
    arrays = [wp.array(rng.normal(size=40).astype(np.float32), device=device) for _ in range(3)]
    outs = [wp.zeros(40, dtype=float, device=device) for _ in range(3)]
    # alternating sets (two records), a third set, then scalar / vector / matrix / size changes one at a time
    calls = [(0, 2.0, 1, (0.0, 1.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40), (1, 3.0, 1, (0.0, 1.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40),
             (0, 2.0, 1, (0.0, 1.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40), (2, 2.0, 1, (0.0, 1.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40),
             (2, -1.5, 1, (0.0, 1.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40), (2, -1.5, 7, (0.0, 1.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40),
             (2, -1.5, 7, (0.0, 5.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40), (2, -1.5, 7, (0.0, 5.0, 0.0), (1.0, 0.0, -3.0, 0.0), 40),
             (2, -1.5, 7, (0.0, 5.0, 0.0), (1.0, 0.0, -3.0, 0.0), 17), (1, 3.0, 1, (0.0, 1.0, 0.0), (1.0, 0.0, 2.0, 0.0), 40)]  # fmt: skip
    for j, (ai, s, k, v, m, n) in enumerate(calls):
        a, out = arrays[ai], outs[j % 3]
        out.zero_()
        vec, mat = wp.vec3(*v), wp.mat22(*m)
        reuse.launch(_affine, dim=n, inputs=[a, s, k, vec, mat], outputs=[out], device=device)
        got = out.numpy()
        want = _plain(a, s, k, vec, mat, n)
        np.testing.assert_array_equal(got[:n], want[:n], err_msg=f"call {j}")
        assert not got[n:].any(), f"call {j} wrote past its launch size"


def test_pooled_buffer_is_not_reused_while_referenced(device, fresh_reuse):
    a = reuse.buffer("t", (8, 3), float, device)
    ptr = a.ptr
    view = a[2:4]
    del a
    b = reuse.buffer("t", (8, 3), float, device)
    assert b.ptr != ptr, "handed out again while a view of it was alive"
    del view
    tensor = wp.to_torch(b, requires_grad=False)
    ptr_b = b.ptr
    del b
    c = reuse.buffer("t", (8, 3), float, device)
    assert c.ptr not in (ptr_b,), "handed out again while a torch tensor of it was alive"
    del tensor, c
    d = reuse.buffer("t", (8, 3), float, device)
    assert d.ptr in (ptr, ptr_b), "a free buffer was not reused"
    d.fill_(7.0)
    del d
    z = reuse.buffer("t", (8, 3), float, device, zero=True)
    assert not z.numpy().any()
    assert reuse.buffer("t", (9, 3), float, device).shape == (9, 3)  # a new shape for the role


def _sequence(device):
    """(scene, kwargs) of consecutive renders: camera, count, size and channels change along the way."""
    base = dict(sh_degree=2, n_extra=4, normals="shortest_axis")
    return [make_scene(seed=10, **base), make_scene(seed=11, **base), make_scene(seed=10, **base),
            make_scene(seed=12, n=450, **base), make_scene(seed=13, n=450, width=37, height=23, **base),
            make_scene(seed=14, n=450, width=37, height=23, sh_degree=None), make_scene(seed=10, **base)]  # fmt: skip


def _run_sequence(device):
    """Render each scene, keep every output alive, backward a weighted loss. Returns numpy copies, taken
    after the whole sequence ran (so an output overwritten by a later call shows)."""
    kept = []
    for sc in _sequence(device):
        out, lv = run_impl(sc, device)
        g = torch.Generator().manual_seed(sc.width * 1000 + sc.height)
        loss = sum((out[k] * torch.rand(out[k].shape, generator=g).to(out[k].device)).sum()
                   for k in ("color", "alpha", "normal", "extra") if k in out)  # fmt: skip
        loss.backward()
        kept.append((out, {k: v.grad for k, v in lv.items() if v.grad is not None}))
    return [({k: v.detach().cpu().numpy().copy() for k, v in out.items() if torch.is_tensor(v)},
             {k: v.cpu().numpy().copy() for k, v in grads.items()}) for out, grads in kept]  # fmt: skip


@pytest.mark.parametrize("threads", [1, 2])
def test_renders_with_reuse_equal_renders_without(device, threads, fresh_reuse, monkeypatch):
    if device == "cuda" and threads > 1:
        pytest.skip("CPU threading only")
    monkeypatch.setenv("WARPGS_CPU_THREADS", str(threads))
    with reuse.plain_calls():
        want = _run_sequence(device)
    got = _run_sequence(device)
    got_again = _run_sequence(device)  # now every site has records and every role pooled buffers
    for run in (got, got_again):
        for i, ((out_w, grad_w), (out_g, grad_g)) in enumerate(zip(want, run)):
            for k in out_w:
                np.testing.assert_array_equal(out_g[k], out_w[k], err_msg=f"render {i}: {k}")
            assert grad_g.keys() == grad_w.keys()
            for k in grad_w:
                if device == "cpu":  # CPU sums in a fixed order: bit for bit
                    np.testing.assert_array_equal(grad_g[k], grad_w[k], err_msg=f"render {i}: grad {k}")
                else:  # CUDA float atomics sum in any order (run to run too)
                    scale = max(float(np.abs(grad_w[k]).max()), 1e-12)
                    np.testing.assert_allclose(grad_g[k], grad_w[k], rtol=0, atol=1e-5 * scale,
                                               err_msg=f"render {i}: grad {k}")


@pytest.mark.parametrize("pooled", [False, True])
def test_no_render_reads_a_buffer_it_did_not_write(device, pooled, fresh_reuse):
    """With every unzeroed buffer handed out poisoned (reuse.poisoned_buffers: floats NaN, integers all bits set),
    the renders and gradients are unchanged: nothing reads an element that no kernel wrote (an unzeroed gradient
    buffer would show)."""
    with contextlib.nullcontext() if pooled else reuse.plain_calls():
        want = _run_sequence(device)
        with reuse.poisoned_buffers():
            got = _run_sequence(device)
    for i, ((out_w, grad_w), (out_g, grad_g)) in enumerate(zip(want, got)):
        for k in out_w:
            np.testing.assert_array_equal(out_g[k], out_w[k], err_msg=f"render {i}: {k}")
        assert grad_g.keys() == grad_w.keys()
        for k in grad_w:
            assert np.isfinite(grad_g[k]).all(), f"render {i}: grad {k} read an unwritten buffer"
            scale = max(float(np.abs(grad_w[k]).max()), 1e-12)
            atol = 0.0 if device == "cpu" else 1e-5 * scale  # CUDA float atomics sum in any order
            np.testing.assert_allclose(grad_g[k], grad_w[k], rtol=0, atol=atol, err_msg=f"render {i}: grad {k}")


def test_poisoned_buffers_are_nan(device, fresh_reuse):
    with reuse.poisoned_buffers():
        assert np.isnan(reuse.buffer("p", (5, 2), wp.vec3, device).numpy()).all()
        assert not reuse.buffer("p", (5, 2), wp.vec3, device, zero=True).numpy().any()
        assert (reuse.buffer("q", 4, wp.int32, device).numpy() == -1).all()  # integer ones: all bits set
        assert (reuse.buffer("u", 3, wp.uint32, device).numpy() == 0xFFFFFFFF).all()
        assert (reuse.empty((2, 2), wp.vec3i, device).numpy() == -1).all()


def test_pool_stays_bounded(device, fresh_reuse):
    """A role keeps at most BUFFERS_PER_ROLE arrays (more callers holding buffers get plain allocations), a new
    shape replaces the role's arrays, and capacity_buffer keeps one allocation while the length varies within
    [cap / 4, cap]."""
    held = [reuse.buffer("b", 16, float, device) for _ in range(reuse.BUFFERS_PER_ROLE + 2)]
    assert len({a.ptr for a in held}) == len(held), "a held buffer was handed out twice"
    key = next(k for k in reuse._pool if k[0] == "b")
    assert len(reuse._pool[key][2]) == reuse.BUFFERS_PER_ROLE
    reuse.buffer("b", 32, float, device)
    assert reuse._pool[key][0] == (32,) and len(reuse._pool[key][2]) == 1
    del held
    first = reuse.capacity_buffer("c", 1000, wp.int32, device)
    cap, ptr = first.shape[0], first.ptr
    assert cap >= 1000
    del first
    for length in (900, 400, cap):  # within [cap / 4, cap]: the same allocation
        a = reuse.capacity_buffer("c", length, wp.int32, device)
        assert a.ptr == ptr and a.shape[0] == cap, length
        del a
    assert reuse.capacity_buffer("c", cap + 1, wp.int32, device).shape[0] >= cap + 1  # grows
    assert reuse.capacity_buffer("c", 10, wp.int32, device).shape[0] < cap  # far too large: shrinks


def test_row_view_is_the_slice_and_does_not_pin_its_buffer(device, fresh_reuse):
    """``reuse.row_view`` (the CPU threads' per-row arguments) reads and writes the same memory as the Warp
    slice, comes back as the same cached object for the same rows, and, unlike a Warp slice (which references
    its parent), leaves a pooled buffer free to be handed out again."""
    a = reuse.buffer("row_view_test", (10, 3), float, device)
    a.assign(np.arange(30, dtype=np.float32).reshape(10, 3))
    v = reuse.row_view(a, 2, 7)
    assert v.shape == (5, 3) and np.array_equal(v.numpy(), a[2:7].numpy())
    assert reuse.row_view(a, 2, 7) is v
    v.fill_(-1.0)
    assert np.array_equal(a.numpy()[2:7], np.full((5, 3), -1.0, np.float32))
    a_ptr = a.ptr
    del a
    again = reuse.buffer("row_view_test", (10, 3), float, device)
    assert again.ptr == a_ptr, "a row view pinned the pooled buffer"
    pinned = again[2:7]  # the Warp slice, by contrast, keeps it referenced
    assert reuse.buffer("row_view_test", (10, 3), float, device).ptr != again.ptr
    del pinned


def test_flat_float_view_is_the_flattened_array_and_does_not_pin_it(device, fresh_reuse):
    """``reuse.flat_float_view`` (Adam's flat float views) covers the same floats as Warp's flatten + view, in
    order, comes back as the same cached object, and leaves a pooled buffer free to be handed out again."""
    a = reuse.buffer("flat_view_test", (4, 5), wp.vec3, device)
    a.assign(np.arange(60, dtype=np.float32).reshape(4, 5, 3))
    f = reuse.flat_float_view(a)
    assert f.dtype is wp.float32 and f.shape == (60,)
    assert np.array_equal(f.numpy(), a.flatten().view(wp.float32).numpy().reshape(-1))
    assert reuse.flat_float_view(a) is f
    f.fill_(2.0)
    assert np.all(a.numpy() == 2.0)
    a_ptr = a.ptr
    del a
    again = reuse.buffer("flat_view_test", (4, 5), wp.vec3, device)
    assert again.ptr == a_ptr, "a flat view pinned the pooled buffer"


def test_reshaped_view_is_the_reshape_and_refuses_a_mismatch(device, fresh_reuse):
    """``reuse.reshaped_view`` (the uniform background read as [1, 1]) is the same memory as Warp's reshape,
    comes back as the same cached object, leaves a pooled buffer free, and refuses a shape of another size."""
    a = reuse.buffer("reshape_test", 6, wp.vec3, device)
    a.assign(np.arange(18, dtype=np.float32).reshape(6, 3))
    v = reuse.reshaped_view(a, (2, 3))
    assert v.shape == (2, 3) and v.dtype is wp.vec3
    assert np.array_equal(v.numpy(), a.reshape((2, 3)).numpy())
    assert reuse.reshaped_view(a, (2, 3)) is v
    v.fill_(wp.vec3(1.0, 2.0, 3.0))
    assert np.all(a.numpy() == np.array([1.0, 2.0, 3.0], dtype=np.float32))
    with pytest.raises(ValueError, match="cannot view"):
        reuse.reshaped_view(a, (4, 2))
    a_ptr = a.ptr
    del a
    assert reuse.buffer("reshape_test", 6, wp.vec3, device).ptr == a_ptr, "a reshaped view pinned the pooled buffer"


def test_camera_host_copy_is_reused_only_for_the_same_unmodified_tensor():
    """warpgs.torch keeps the host copy of a CUDA camera matrix per tensor object (each copy waits for the
    stream): the same object, unmodified, gives the kept copy; an in-place change, another tensor (also one
    made after the first died, which may reuse its id) or an inference tensor get a fresh copy."""
    wgt._HOST_COPIES.clear()
    a = torch.eye(4)
    first = wgt._cached_host_copy(a)
    assert wgt._cached_host_copy(a) is first
    a[0, 3] = 2.5  # in place: the version counter moves
    again = wgt._cached_host_copy(a)
    assert again is not first and again[0, 3] == 2.5
    with pytest.raises(ValueError):
        again[0, 0] = 7.0  # shared by later calls: read-only
    b = torch.full((4, 4), 3.0)
    assert (wgt._cached_host_copy(b) == 3.0).all()
    for _ in range(3):  # a new object whose id may be a dead one's
        del b
        b = torch.full((4, 4), 4.0)
        assert (wgt._cached_host_copy(b) == 4.0).all()
    with torch.inference_mode():
        c = torch.full((3, 3), 5.0)
    assert (wgt._cached_host_copy(c) == 5.0).all()


def test_camera_constants_are_kept_by_value():
    """warpgs.rasterize._camera_constants: the same camera values give the kept Warp values, any changed entry
    new ones (the centre -R^T t recomputed)."""
    from warpgs.rasterize import _camera_constants

    init_warp()
    rng = np.random.default_rng(3)
    q = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    view = np.eye(4, dtype=np.float32)
    view[:3, :3], view[:3, 3] = q, rng.normal(size=3)
    K = np.array([[300.0, 0, 20.5], [0, 310.0, 15.5], [0, 0, 1]])
    first = _camera_constants(view, K)
    assert _camera_constants(view.copy(), K.copy()) is first
    np.testing.assert_allclose(np.array(first[2]), -q.T.astype(np.float32).astype(np.float64) @ view[:3, 3],
                               rtol=1e-6, atol=1e-6)  # fmt: skip
    assert list(first[1]) == [300.0, 310.0, 20.5, 15.5]
    moved = view.copy()
    moved[2, 3] += 1.0
    other = _camera_constants(moved, K)
    assert other is not first and np.array(other[0]).reshape(4, 4)[2, 3] == moved[2, 3]
    assert not np.allclose(np.array(other[2]), np.array(first[2]))
    K2 = K.copy()
    K2[0, 2] = 21.0
    assert list(_camera_constants(view, K2)[1]) == [300.0, 310.0, 21.0, 15.5]


def test_camera_warp_values_follow_the_camera():
    """warpgs.camera.Camera's kept rotation and intrinsics change with the matrices they come from."""
    from warpgs.camera import Camera

    init_warp()
    cam = Camera.look_at([0.0, 0.5, -3.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.8, 64, 48)
    first = cam.cam_to_world_rotation
    assert cam.cam_to_world_rotation is first
    np.testing.assert_allclose(np.array(first).reshape(3, 3), cam.viewmat[:3, :3].T, atol=1e-7)
    turned = Camera.look_at([3.0, 0.5, 0.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 0.8, 64, 48)
    np.testing.assert_allclose(np.array(turned.cam_to_world_rotation).reshape(3, 3), turned.viewmat[:3, :3].T,
                               atol=1e-7)  # fmt: skip
    cam.K = cam.K.copy()
    cam.K[0, 2] = 30.0
    assert list(cam.intrinsics)[2] == 30.0
