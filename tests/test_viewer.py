"""``warpgs view`` in a real headless browser (Debian's chromium + chromium-driver, driven through selenium).

A tiny run is trained here (the built-in reflective scene, 32 px, 100 iterations, reflection on); ``warpgs view
RUN --device cpu`` is started as a user starts it, the page it prints is opened, and the browser's own
screenshots are checked: the picture shows the scene (not a blank canvas: it varies, and over the part of the
canvas that no panel covers it correlates with warpgs' render of the start camera at the canvas' size), and
picking "normal" in the panel's Output dropdown, a click like a user's, replaces it by the normal map (far from
the first picture, close to the render of the normal map). The tests skip without chromium (except in CI,
where ``.ci/run`` installs it and a missing browser fails).
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from warpgs.camera import Camera

from selenium import webdriver  # the dev extra: a missing selenium (or viser) is a failure, not a skip
from selenium.webdriver.common.by import By

from warpgs.viewer import display_image, viser_camera

CHROMIUM, DRIVER = shutil.which("chromium"), shutil.which("chromedriver")
needs_browser = pytest.mark.skipif(not (CHROMIUM and DRIVER) and not os.environ.get("CI"),
                                   reason="no chromium / chromedriver (apt-get install chromium chromium-driver)")

WINDOW = (800, 600)
MAX_SIZE = 400
REGION = (slice(0.35, 0.9), slice(0.05, 0.55))  # (rows, cols) fractions of the canvas no panel covers


def warpgs(*args, timeout=300):
    env = dict(os.environ, PYTHONWARNINGS="ignore")
    return subprocess.run([sys.executable, "-m", "warpgs.cli.main", *map(str, args)], capture_output=True,
                          text=True, env=env, timeout=timeout)  # fmt: skip


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("viewer") / "run"
    p = warpgs("train", "--out", out, "--builtin-size", 32, "--iterations", 100, "--reflection", "on", "--no-progress")
    assert p.returncode == 0, p.stderr
    return out


@pytest.fixture(scope="module")
def viewer(run):
    port = free_port()
    env = dict(os.environ, PYTHONWARNINGS="ignore", PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "warpgs.cli.main", "view", str(run), "--port", str(port),
                             "--device", "cpu", "--max-size", str(MAX_SIZE)], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)  # fmt: skip
    url, seen, t0 = None, [], time.monotonic()
    while url is None and time.monotonic() - t0 < 120:
        line = proc.stdout.readline()
        if not line:
            break
        seen.append(line)
        m = re.search(r"warpgs: viewing .* at (http://\S+)", line)
        url = m.group(1) if m else None
    assert url is not None, "".join(seen)
    assert url.endswith(f":{port}")
    yield url
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    assert CHROMIUM and DRIVER, "CI runs the viewer tests: .ci/run installs chromium and chromium-driver"

    opts = Options()
    for flag in ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync",
                 "--disable-dev-shm-usage",
                 f"--window-size={WINDOW[0]},{WINDOW[1]}",
                 f"--user-data-dir={tmp_path_factory.mktemp('chromium')}"):  # fmt: skip
        opts.add_argument(flag)
    opts.binary_location = CHROMIUM
    driver = webdriver.Chrome(options=opts, service=Service(DRIVER))
    yield driver
    driver.quit()


def screenshot(driver) -> np.ndarray:
    import cv2

    png = np.frombuffer(driver.get_screenshot_as_png(), np.uint8)
    return cv2.imdecode(png, cv2.IMREAD_COLOR)[..., ::-1].astype(np.float32)


def region(img: np.ndarray) -> np.ndarray:
    h, w = img.shape[:2]
    rows, cols = REGION
    return img[int(rows.start * h) : int(rows.stop * h), int(cols.start * w) : int(cols.stop * w)]


def wait_for_picture(driver, differs_from=None, timeout=60.0) -> np.ndarray:
    """The canvas once it shows a rendered picture (and, given one, a picture other than ``differs_from``)."""
    t0 = time.monotonic()
    while True:
        img = screenshot(driver)
        r = region(img)
        changed = differs_from is None or np.abs(r - region(differs_from)).mean() > 10.0
        if r.std() > 10.0 and changed:
            time.sleep(1.0)  # the full-resolution image follows the first one once the camera settles
            return screenshot(driver)
        if time.monotonic() - t0 > timeout:
            return img
        time.sleep(0.5)


def save(folder, **images):
    """Keep the screenshots beside the test's files (and in $WARPGS_VIEWER_SCREENSHOTS when set)."""
    import cv2

    for name, img in images.items():
        bgr = np.ascontiguousarray(img[..., ::-1]).astype(np.uint8)
        for d in (str(folder), os.environ.get("WARPGS_VIEWER_SCREENSHOTS")):
            if d:
                cv2.imwrite(os.path.join(d, f"viewer_{name}.png"), bgr)


def pick(driver, current: str, new: str):
    """Choose ``new`` in the dropdown showing ``current``, with clicks, as a user does."""
    field = next(e for e in driver.find_elements(By.TAG_NAME, "input")
                 if e.get_attribute("type") == "text" and e.get_attribute("value") == current)  # fmt: skip
    field.click()
    time.sleep(0.3)
    next(e for e in driver.find_elements(By.XPATH, "//*[@role='option']") if e.text == new).click()


def correlation(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a.reshape(-1) - a.mean(), b.reshape(-1) - b.mean()
    return float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-9))


def expected(run, output: str, size, envmap: str | None = None) -> np.ndarray:
    """warpgs' picture of the viewer's start camera at the canvas size, as the viewer computes it (relit by the
    panorama ``envmap``)."""
    from warpgs._warp import resolve_device
    from warpgs.cli.view import dataset_cameras, load_scene
    from warpgs.viewer import Viewer, ViewerOptions, start_view_from_cameras

    scene = load_scene(str(run), resolve_device("cpu"))
    cams, target = dataset_cameras(scene)
    sv = start_view_from_cameras(cams, target)
    w, h = size
    fov_x = 2.0 * np.arctan(np.tan(0.5 * sv.fov_y) * w / h)
    cam = Camera.look_at(sv.position, sv.look_at, sv.up, fov_x, w, h)
    viewer = Viewer(scene, ViewerOptions(), sv)
    if envmap:
        from warpgs.cli.scene_cmds import relight_envmap

        viewer.relight(relight_envmap(scene, envmap))
    return viewer.render_image(cam, output).astype(np.float32)


@needs_browser
def test_browser_shows_the_scene_and_switches_to_normals(run, viewer, browser, tmp_path):
    browser.get(viewer)
    final = wait_for_picture(browser)
    h, w = final.shape[:2]
    want_final = expected(run, "final", (w, h))
    want_normal = expected(run, "normal", (w, h))
    assert region(final).std() > 10.0, "the canvas is blank"
    c_final = correlation(region(final), region(want_final))

    pick(browser, "final", "normal")
    normal = wait_for_picture(browser, differs_from=final)
    c_normal = correlation(region(normal), region(want_normal))
    c_cross = correlation(region(normal), region(want_final))
    diff = float(np.abs(region(normal) - region(final)).mean())
    save(tmp_path, final=final, normal=normal)
    print(f"\nviewer: {w}x{h} canvas; final vs render r = {c_final:.3f}; normal vs normal render r = {c_normal:.3f}, "
          f"vs final render r = {c_cross:.3f}; mean |normal - final| = {diff:.1f} / 255")
    assert c_final > 0.8, f"the picture is not the scene (r = {c_final:.3f}; {tmp_path})"
    assert diff > 10.0, "switching to the normal map did not change the picture"
    assert c_normal > 0.8 and c_normal > c_cross + 0.1, f"not the normal map (r = {c_normal:.3f}, {c_cross:.3f})"


@needs_browser
def test_browser_relights_with_an_exr(run, viewer, browser, tmp_path):
    from warpgs.data_tools.exr import write_exr

    exr = tmp_path / "red.exr"
    write_exr(str(exr), np.tile(np.array([1.0, 0.05, 0.05], np.float32), (16, 32, 1)))
    before = screenshot(browser)
    pick(browser, "normal", "final")
    before = wait_for_picture(browser, differs_from=before)
    h, w = before.shape[:2]
    path = next(e for e in browser.find_elements(By.TAG_NAME, "input")
                if e.get_attribute("type") == "text" and not e.get_attribute("value") and e.is_displayed())  # fmt: skip
    path.send_keys(str(exr))
    time.sleep(0.5)
    next(e for e in browser.find_elements(By.TAG_NAME, "button") if e.text == "Relight").click()
    relit = wait_for_picture(browser, differs_from=before)
    want = expected(run, "final", (w, h), envmap=str(exr))
    c_relit = correlation(region(relit), region(want))
    redder = float((region(relit)[..., 0] - region(relit)[..., 1:].mean(-1)).mean()
                   - (region(before)[..., 0] - region(before)[..., 1:].mean(-1)).mean())  # fmt: skip
    print(f"\nviewer: relit by a red EXR: r = {c_relit:.3f} against the relit render, red minus green/blue "
          f"+{redder:.1f} / 255")
    save(tmp_path, relit=relit)
    assert c_relit > 0.8 and redder > 5.0


def test_viser_camera_is_the_look_at_camera():
    eye, target, up = np.array([3.0, -2.0, 1.5]), np.array([0.2, 0.1, -0.3]), np.array([0.0, 0.0, 1.0])
    w, h, fov_y = 320, 200, 0.8
    want = Camera.look_at(eye, target, up, 2.0 * np.arctan(np.tan(0.5 * fov_y) * w / h), w, h)
    R = np.linalg.inv(want.viewmat)[:3, :3]  # camera to world, OpenCV axes: what viser's wxyz encodes
    wq = np.sqrt(max(1e-12, 1.0 + np.trace(R))) / 2.0
    wxyz = np.array([wq, R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) * np.array([1] + [0.25 / wq] * 3)
    got = viser_camera(eye, wxyz, fov_y, w, h)
    np.testing.assert_allclose(got.viewmat, want.viewmat, atol=1e-9)
    np.testing.assert_allclose(got.K, want.K, atol=1e-9)


def test_display_image_maps():
    alpha = np.array([[1.0, 1.0], [1.0, 0.0]], np.float32)
    maps = {"normal": np.array([[[0, 0, 2.0], [0, -1, 0]], [[1, 0, 0], [0, 0, 0]]], np.float32), "alpha": alpha,
            "depth": np.array([[1.0, 2.0], [3.0, 9.0]], np.float32), "strength": alpha * 0.5}
    n = display_image(maps, "normal")
    assert n.dtype == np.uint8 and n.shape == (2, 2, 3)
    np.testing.assert_array_equal(n[0, 0], [128, 128, 255])
    np.testing.assert_array_equal(n[0, 1], [128, 0, 128])
    d = display_image(maps, "depth")[..., 0]
    assert d[0, 0] > d[0, 1] > d[1, 0] and d[1, 1] == 0  # near is bright, uncovered is black
    np.testing.assert_array_equal(display_image(maps, "strength")[0, 0], [128, 128, 128])


@pytest.mark.parametrize("case", ["no_run", "bad_output", "bad_up", "bad_ply", "no_reflection_map"])
def test_view_bad_input_is_one_line_exit_2(tmp_path, run, case):
    if case == "no_run":
        p, what = warpgs("view", tmp_path / "nope"), "nope"
    elif case == "bad_output":
        p, what = warpgs("view", run, "--output", "shiny"), "--output must be one of final, base"
    elif case == "bad_up":
        p, what = warpgs("view", run, "--up", "0,0"), "--up must be three numbers"
    elif case == "bad_ply":
        (tmp_path / "x.ply").write_text("ply\nformat ascii 1.0\nend_header\n")
        p, what = warpgs("view", tmp_path / "x.ply"), "x.ply"
    else:
        from warpgs.data_tools.ply import write_ply
        from warpgs.scene_io import load_run

        ply = tmp_path / "diffuse.ply"
        write_ply(str(ply), load_run(str(run), "cpu").gaussians.to_numpy())  # no env map: colour only
        p, what = warpgs("view", ply, "--output", "normal"), "no 'normal' map"
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("warpgs: error:")]
    assert len(lines) == 1 and what in lines[0], p.stderr
    assert "Traceback" not in p.stderr
