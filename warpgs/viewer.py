"""``warpgs view``: a trained scene in the browser, served with viser and rendered by :func:`warpgs.render`.

Every connected browser gets its own camera (viser's controls: drag to orbit, right-drag to pan, scroll to
zoom, W/A/S/D/Q/E to fly) and the GUI panel's choices: which map to show (:data:`OUTPUTS`), the still image's
resolution, a jump to a training view, and relighting (an equirectangular EXR/HDR from a path on the server
or uploaded from the browser, with an exposure; "learned" goes back to the scene's own env map). One render
thread serves all browsers: after a camera move it renders at ``moving_scale`` of the resolution, and once
the camera has been still for ``settle_seconds`` at the full resolution; each image goes to its browser as a
JPEG that the page stretches over its canvas.

viser is an optional dependency (``pip install 'warpgs[viewer]'``), imported only by :meth:`Viewer.start`.
Loading files (PLY, datasets, panoramas) is the caller's job (:mod:`warpgs.cli.view`): this module only sees
a :class:`~warpgs.scene_io.TrainedScene`, cameras and an env-map loading function.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .camera import Camera
from .evaluate import render_scene
from .model import quat_to_rotmat
from .scene_io import TrainedScene

OUTPUTS = {"final": "final", "base colour": "base", "normal": "normal", "reflection strength": "strength",
           "reflected colour": "reflection", "alpha": "alpha", "depth": "depth"}  # GUI label -> Render.maps() key
REFLECTION_MAPS = ("normal", "strength", "reflection")  # only scenes rendered with the deferred pass have them


class ViewerError(RuntimeError):
    """The viewer cannot start (viser missing, the port cannot be bound)."""


@dataclass
class ViewerOptions:
    host: str = "127.0.0.1"  # 0.0.0.0: reachable from other machines
    port: int = 8080  # taken: viser tries the next ones (the printed URL says which)
    max_size: int = 1024  # long side, px, of the still image (at most the browser canvas)
    moving_scale: float = 0.33  # resolution factor while the camera moves
    settle_seconds: float = 0.25  # a camera this long without moves renders at full resolution
    jpeg_quality: int = 90
    output: str = "final"  # a key of OUTPUTS
    exposure: float = 1.0  # scale of relighting panoramas before the LDR clip


@dataclass
class StartView:
    """Where a browser's camera starts, as viser takes it: eye, target, world up, vertical FOV in radians."""

    position: np.ndarray
    look_at: np.ndarray
    up: np.ndarray
    fov_y: float = math.radians(50.0)


def viser_camera(position, wxyz, fov_y: float, width: int, height: int) -> Camera:
    """The :class:`Camera` of a viser camera state: ``wxyz`` rotates camera to world with OpenCV axes (viser's
    convention, like ours), ``fov_y`` is vertical; square pixels, principal point at the image centre."""
    R = quat_to_rotmat(wxyz)
    viewmat = np.eye(4)
    viewmat[:3, :3] = R.T
    viewmat[:3, 3] = -R.T @ np.asarray(position, np.float64)
    f = 0.5 * height / math.tan(0.5 * fov_y)
    K = np.array([[f, 0.0, 0.5 * width], [0.0, f, 0.5 * height], [0.0, 0.0, 1.0]])
    return Camera(viewmat, K, int(width), int(height), "viewer")


def start_view_from_cameras(cameras: list[Camera], target) -> StartView:
    """The first camera, looking at ``target``, with the cameras' mean up (OpenCV: -y) as world up."""
    up = -np.mean([c.viewmat[1, :3] for c in cameras], axis=0)
    up /= max(np.linalg.norm(up), 1e-12)
    c = cameras[0]
    return StartView(c.center, np.asarray(target, np.float64), up, 2.0 * math.atan(0.5 * c.height / c.K[1, 1]))


def start_view_from_gaussians(means: np.ndarray, up=(0.0, 0.0, 1.0)) -> StartView:
    """A view of the Gaussians' bulk: looking at their median from 3 times the radius holding 80 % of them,
    30 degrees above the horizontal plane of ``up``."""
    up = np.asarray(up, np.float64) / np.linalg.norm(up)
    target = np.median(means, axis=0) if len(means) else np.zeros(3)
    radius = float(np.percentile(np.linalg.norm(means - target, axis=1), 80)) if len(means) else 1.0
    side = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    direction = math.cos(math.radians(30)) * side + math.sin(math.radians(30)) * up
    return StartView(target + 3.0 * max(radius, 1e-3) * direction, target, up)


def display_image(maps: dict, name: str) -> np.ndarray:
    """One of :meth:`Render.maps` as an 8-bit RGB picture: colours clipped, normals ``n * 0.5 + 0.5``, depth
    between its 1st and 99th percentile over covered pixels (near = bright), scalars as grey."""
    m = np.asarray(maps[name], np.float32)
    if name == "normal":
        m = m / np.maximum(np.linalg.norm(m, axis=-1, keepdims=True), 1e-12) * 0.5 + 0.5
    elif name == "depth":
        covered = maps["alpha"] > 0.5
        d = m[covered] if covered.any() else m.reshape(-1)
        lo, hi = np.percentile(d, 1), np.percentile(d, 99)
        m = np.where(covered, 1.0 - (m - lo) / max(hi - lo, 1e-9), 0.0)
    if m.ndim == 2:
        m = np.repeat(m[..., None], 3, axis=2)
    return np.ascontiguousarray((np.clip(m, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8))


@dataclass
class _Client:
    handle: object
    moved_at: float = 0.0
    shown: tuple | None = None  # what the browser shows: (camera state, size, output, env version)


@dataclass
class _State:
    env: object = None  # replacing env map (relit), None: the scene's own
    env_version: int = 0
    env_request: tuple | None = None  # (path, exposure) to load in the render thread, or ("", _) for learned
    max_size: int = 1024
    output: str = "final"  # the panel is shared: every browser shows this map
    clients: dict = field(default_factory=dict)


class Viewer:
    """A viser server showing ``scene``. ``views``: named training cameras to jump to; ``load_envmap(path,
    exposure)`` returns an :class:`~warpgs.EnvMap` for relighting (None: no relighting controls); it may raise
    ValueError / OSError, shown in the panel."""

    def __init__(self, scene: TrainedScene, options: ViewerOptions, start: StartView,
                 views: list[Camera] | None = None,
                 load_envmap: Callable[[str, float], object] | None = None):  # fmt: skip
        if options.output not in OUTPUTS.values():
            raise ValueError(f"output must be one of {tuple(OUTPUTS.values())}, got {options.output!r}")
        self.scene = scene
        self.options = options
        self.start_view = start
        self.views = list(views or [])
        self.load_envmap = load_envmap
        self.reflective = scene.render_mode != "color" and scene.envmap is not None
        self.outputs = {k: v for k, v in OUTPUTS.items() if self.reflective or v not in REFLECTION_MAPS}
        if options.output not in self.outputs.values():
            raise ValueError(f"this scene has no {options.output!r} map (it was trained without reflection)")
        self._state = _State(max_size=int(options.max_size), output=options.output)
        self._wake = threading.Condition()
        self._stop = threading.Event()
        self._thread = None
        self.server = None
        self.last_render_ms = 0.0
        self._env_label = "learned env map"

    # ------------------------------------------------------------------ server
    def start(self) -> str:
        """Start the server and the render thread; returns the URL to open."""
        try:
            import viser
        except ImportError:
            raise ViewerError("the viewer needs viser: pip install 'warpgs[viewer]'") from None
        try:
            with contextlib.redirect_stdout(io.StringIO()):  # viser's banner: the caller prints the URL
                self.server = viser.ViserServer(host=self.options.host, port=int(self.options.port), verbose=False)
        except OSError as e:
            raise ViewerError(f"cannot serve on {self.options.host}:{self.options.port} ({e.strerror or e})") from None
        s, sv = self.server, self.start_view
        s.scene.set_up_direction(tuple(float(v) for v in sv.up))
        s.initial_camera.position = sv.position
        s.initial_camera.look_at = sv.look_at
        s.initial_camera.up = sv.up
        s.initial_camera.fov = sv.fov_y
        self._build_gui(s)
        s.on_client_connect(self._connect)
        s.on_client_disconnect(self._disconnect)
        self._thread = threading.Thread(target=self._render_loop, name="warpgs-viewer", daemon=True)
        self._thread.start()
        host = "127.0.0.1" if self.options.host in ("0.0.0.0", "::", "") else self.options.host
        return f"http://{host}:{s.get_port()}"

    def stop(self):
        self._stop.set()
        self._notify()
        if self._thread is not None:
            self._thread.join(timeout=10)
        if self.server is not None:
            with contextlib.redirect_stdout(io.StringIO()):
                self.server.stop()

    def _notify(self):
        with self._wake:
            self._wake.notify_all()

    def _connect(self, client):
        c = _Client(client)
        with self._wake:
            self._state.clients[client.client_id] = c

        @client.camera.on_update
        def _(_cam):
            c.moved_at = time.monotonic()
            self._notify()

        self._notify()

    def _disconnect(self, client):
        with self._wake:
            self._state.clients.pop(client.client_id, None)

    # ------------------------------------------------------------------ GUI
    def _build_gui(self, s):
        o = self.options
        initial = next(k for k, v in self.outputs.items() if v == o.output)
        self._output = s.gui.add_dropdown("Output", options=tuple(self.outputs), initial_value=initial)
        self._size = s.gui.add_slider("Resolution", min=64, max=max(4096, o.max_size), step=32,
                                      initial_value=o.max_size, hint="long side of the still image, px")  # fmt: skip
        self._info = s.gui.add_markdown(self._info_text())

        @self._output.on_update
        def _(_event):
            self._state.output = self.outputs[self._output.value]
            self._notify()

        @self._size.on_update
        def _(_event):
            self._state.max_size = int(self._size.value)
            self._notify()

        if self.views:
            names = tuple(f"{i}: {c.name}" if c.name else f"{i}" for i, c in enumerate(self.views))
            jump = s.gui.add_dropdown("Training view", options=("-",) + names, initial_value="-")

            @jump.on_update
            def _(event):
                if jump.value == "-":
                    return
                cam = self.views[names.index(jump.value)]
                for client in s.get_clients().values():
                    self._move_to(client, cam)

        if self.load_envmap is not None and self.reflective:
            with s.gui.add_folder("Relight"):
                path = s.gui.add_text("EXR / HDR path", initial_value="")
                exposure = s.gui.add_number("Exposure", initial_value=float(o.exposure), min=0.0, step=0.1)
                apply = s.gui.add_button("Relight")
                learned = s.gui.add_button("Learned env map")
                upload = s.gui.add_upload_button("Upload EXR / HDR", mime_type="*/*")
                self._env_status = s.gui.add_markdown(self._env_label)

                @apply.on_click
                def _(_event):
                    self.request_envmap(path.value.strip(), float(exposure.value))

                @learned.on_click
                def _(_event):
                    self.request_envmap("", 1.0)

                @upload.on_upload
                def _(_event):
                    f = upload.value
                    suffix = os.path.splitext(f.name)[1] or ".exr"
                    fd, tmp = tempfile.mkstemp(prefix="warpgs_envmap_", suffix=suffix)
                    with os.fdopen(fd, "wb") as fh:
                        fh.write(f.content)
                    self.request_envmap(tmp, float(exposure.value), label=f.name, remove=True)

    def _info_text(self) -> str:
        g = self.scene.gaussians
        mode = "deferred reflection" if self.reflective else "colour only"
        ms = f" · {self.last_render_ms:.0f} ms a frame" if self.last_render_ms else ""
        return f"{g.count} Gaussians · {mode}{ms}"

    def _move_to(self, client, cam: Camera):
        c2w = np.linalg.inv(cam.viewmat)
        client.camera.position = c2w[:3, 3]
        client.camera.look_at = c2w[:3, 3] + c2w[:3, 2]
        client.camera.up_direction = -c2w[:3, 1]
        client.camera.fov = 2.0 * math.atan(0.5 * cam.height / cam.K[1, 1])

    def request_envmap(self, path: str, exposure: float, label: str | None = None, remove: bool = False):
        """Relight with the panorama at ``path`` ("" = the learned env map), loaded in the render thread
        (the thread that owns the device's buffers)."""
        self._state.env_request = (path, exposure, label or path, remove)
        self._notify()

    def relight(self, env, label: str = "") -> None:
        """Show the scene lit by ``env`` (None: its learned env map). Call before :meth:`start` (later, the
        render thread does it for :meth:`request_envmap`)."""
        self._state.env = env
        self._state.env_version += 1
        self._env_label = "learned env map" if env is None else f"relit by {label}"
        if hasattr(self, "_env_status"):
            self._env_status.content = self._env_label

    # ------------------------------------------------------------------ rendering
    def _load_requested_envmap(self):
        path, exposure, label, remove = self._state.env_request
        self._state.env_request = None
        try:
            self.relight(self.load_envmap(path, exposure) if path else None, os.path.basename(label))
        except (ValueError, OSError) as e:
            self._env_status.content = f"**cannot relight:** {' '.join(str(e).split())}"
        finally:
            if remove:
                os.unlink(path)

    def _render_loop(self):
        while not self._stop.is_set():
            with self._wake:
                self._wake.wait(timeout=0.05)
            if self._stop.is_set():
                return
            if self._state.env_request is not None:
                self._load_requested_envmap()
            for c in list(self._state.clients.values()):
                try:
                    self._update(c)
                except Exception as e:  # noqa: BLE001 - one browser's failure must not stop the others
                    self._info.content = f"**render failed:** {type(e).__name__}: {' '.join(str(e).split())}"

    def _update(self, c: _Client):
        cam = c.handle.camera
        try:
            state = (tuple(np.round(cam.position, 6)), tuple(np.round(cam.wxyz, 6)), round(float(cam.fov), 6),
                     int(cam.image_width), int(cam.image_height))  # fmt: skip
        except AssertionError:  # viser: no camera message from this browser yet
            return
        if state[3] <= 0 or state[4] <= 0:
            return
        moving = time.monotonic() - c.moved_at < self.options.settle_seconds
        long_side = min(self._state.max_size, max(state[3], state[4]))
        if moving:
            long_side = max(16, int(long_side * self.options.moving_scale))
        scale = long_side / max(state[3], state[4])
        w, h = max(1, round(state[3] * scale)), max(1, round(state[4] * scale))
        output = self._state.output
        key = (state, (w, h), output, self._state.env_version)
        if key == c.shown:
            return
        camera = viser_camera(state[0], state[1], state[2], w, h)
        t0 = time.perf_counter()
        image = self.render_image(camera, output)
        self.last_render_ms = 1000.0 * (time.perf_counter() - t0)
        c.handle.scene.set_background_image(image, format="jpeg", jpeg_quality=self.options.jpeg_quality)
        c.shown = key
        if not moving:
            self._info.content = self._info_text() + f" · {w}x{h}"

    def render_image(self, camera: Camera, output: str = "final") -> np.ndarray:
        """What the viewer shows for ``camera``: the ``output`` map of the scene (relit when an env map was
        loaded), 8-bit RGB [H, W, 3]."""
        view = type("ViewerView", (), {"camera": camera})
        return display_image(render_scene(self.scene, view, self._state.env).maps(), output)
