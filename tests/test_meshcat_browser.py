"""Meshcat in a real browser: headless Chromium opens the saved HTML and the live server, and
each screenshot shows the view the station set (the camera on the probe and the scanner monitor),
the monitor carrying this run's ultrasound image (grey speckle, matching the station's last image,
depth down) and the arm drawn large.

Needs the ``chromium`` browser (Debian: ``apt-get install chromium``; ``.ci/run`` installs it);
without it these tests are skipped, and say so.
"""

import base64
import json
import os
import select
import shutil
import subprocess
import time

import cv2
import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from drake_us.anatomy import make_patient
from drake_us.station.press import build_press_diagram
from drake_us.station.scenario import load_scenario
from drake_us.station.visualization import (
    make_meshcat,
    monitor_pixel_to_M,
    probe_start_position,
    save_recording,
    view_layout,
)

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
pytestmark = pytest.mark.skipif(
    CHROMIUM is None,
    reason="headless browser test: chromium is not installed (Debian: apt-get install chromium)",
)

WIDTH, HEIGHT = 1280, 720
#: Meshcat's default camera: a three.js PerspectiveCamera with a 75° vertical field of view.
FOV_DEG = 75.0
SIM_S = 1.5
#: Every wait on the browser ends by then (s): a hung browser fails the test, it does not hang it.
TIMEOUT_S = 180.0
#: True once the page's Meshcat scene holds the monitor's screen mesh (sent by the live server
#: over its web socket after the page loads; decoded from the saved file when it loads).
SCENE_READY_JS = """(() => { try {
  return "<object>" in viewer.scene_tree.children.drake.children.ultrasound
                             .children.monitor.children.screen.children;
} catch (e) { return false; } })()"""
TWO_FRAMES_JS = "new Promise(r => requestAnimationFrame(() => requestAnimationFrame(() => r(1))))"


class HeadlessChromium:
    """Headless Chromium driven over the DevTools protocol on a pipe (its fds 3 and 4).

    Real-time waits on the page itself (``--screenshot`` with ``--virtual-time-budget`` hangs at
    random on the live page: virtual time does not advance while its web socket is open).
    """

    def __init__(self, profile) -> None:
        to_browser_r, to_browser_w = os.pipe()
        from_browser_r, from_browser_w = os.pipe()
        high = [os.dup(fd) for fd in (to_browser_r, from_browser_w)]  # fds above 4

        def child() -> None:
            os.dup2(high[0], 3)
            os.dup2(high[1], 4)

        self._proc = subprocess.Popen(
            [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
             "--no-first-run", "--disable-background-networking", "--disable-component-update",
             "--disable-sync", f"--user-data-dir={profile}", f"--window-size={WIDTH},{HEIGHT}",
             "--remote-debugging-pipe", "about:blank"],
            pass_fds=(3, 4), preexec_fn=child,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )
        for fd in (to_browser_r, from_browser_w, *high):
            os.close(fd)
        self._out = os.fdopen(to_browser_w, "wb", buffering=0)
        self._in = from_browser_r
        self._buffer = b""
        self._id = 0
        self._deadline = time.monotonic() + TIMEOUT_S
        self._session = None

    def _message(self) -> dict:
        while b"\0" not in self._buffer:
            left = self._deadline - time.monotonic()
            if left <= 0 or not select.select([self._in], [], [], left)[0]:
                raise AssertionError(f"chromium did not answer within {TIMEOUT_S:.0f} s")
            chunk = os.read(self._in, 1 << 20)
            if not chunk:
                raise AssertionError(f"chromium exited (rc {self._proc.poll()})")
            self._buffer += chunk
        message, self._buffer = self._buffer.split(b"\0", 1)
        return json.loads(message)

    def _call(self, method: str, session: str | None = None, **params) -> dict:
        self._id += 1
        request = {"id": self._id, "method": method, "params": params}
        if session:
            request["sessionId"] = session
        self._out.write(json.dumps(request).encode() + b"\0")
        while True:
            reply = self._message()
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise AssertionError(f"chromium {method}: {reply['error']}")
                return reply["result"]

    def evaluate(self, expression: str, await_promise: bool = False):
        result = self._call("Runtime.evaluate", self._session, expression=expression,
                            returnByValue=True, awaitPromise=await_promise)
        if "exceptionDetails" in result:
            raise AssertionError(f"page script failed: {result['exceptionDetails']}")
        return result["result"].get("value")

    def screenshot(self, url: str, ready_js: str) -> np.ndarray:
        """Opens ``url`` in a new tab, waits until ``ready_js`` is true and two frames are drawn,
        and returns the page's screenshot (BGR, HEIGHT × WIDTH)."""
        target = self._call("Target.createTarget", url="about:blank")["targetId"]
        self._session = self._call("Target.attachToTarget", targetId=target,
                                   flatten=True)["sessionId"]
        self._call("Emulation.setDeviceMetricsOverride", self._session, width=WIDTH,
                   height=HEIGHT, deviceScaleFactor=1, mobile=False)
        self._call("Page.navigate", self._session, url=url)
        while not self.evaluate(ready_js):
            if time.monotonic() > self._deadline:
                raise AssertionError(f"{url}: the scene did not arrive within {TIMEOUT_S:.0f} s")
            time.sleep(0.25)
        self.evaluate(TWO_FRAMES_JS, await_promise=True)
        data = self._call("Page.captureScreenshot", self._session, format="png")["data"]
        self._call("Target.closeTarget", targetId=target)
        image = cv2.imdecode(np.frombuffer(base64.b64decode(data), np.uint8), cv2.IMREAD_COLOR)
        assert image is not None and image.shape == (HEIGHT, WIDTH, 3), "bad screenshot"
        return image

    def close(self) -> None:
        try:
            self._call("Browser.close")
        except AssertionError:
            pass
        try:
            self._proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._out.close()
        os.close(self._in)


def project(points_W, camera_W, target_W) -> np.ndarray:
    """Pixel coordinates (N, 2: x right, y down) of world points in the screenshot, for a camera
    at ``camera_W`` looking at ``target_W`` with world +z up (three.js's lookAt and projection)."""
    f = (target_W - camera_W) / np.linalg.norm(target_W - camera_W)
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    d = np.atleast_2d(points_W) - camera_W
    depth = d @ f
    assert np.all(depth > 0), "a point behind the camera"
    t = np.tan(np.radians(FOV_DEG) / 2)
    x_ndc = (d @ r) / (depth * t * WIDTH / HEIGHT)
    y_ndc = (d @ u) / (depth * t)
    return np.stack([(x_ndc + 1) / 2 * WIDTH, (1 - y_ndc) / 2 * HEIGHT], axis=-1)


@pytest.fixture(scope="module")
def shot(tmp_path_factory):
    """A short pressing run of the ci station with Meshcat recorded; screenshots of the live
    server and of the saved HTML."""
    tmp = tmp_path_factory.mktemp("meshcat_browser")
    html = tmp / "meshcat.html"
    scenario = load_scenario("ci", overrides=["meshcat.enabled=true",
                                              f"meshcat.html_path={html}"])
    meshcat = make_meshcat(scenario.meshcat)
    diagram, station, _ = build_press_diagram(scenario, 10.0, patient=make_patient(13),
                                              meshcat=meshcat)
    sim = Simulator(diagram)
    sim.AdvanceTo(SIM_S)
    context = sim.get_context()
    diagram.ForcedPublish(context)  # the monitor then shows exactly the image read below
    image = station.GetOutputPort("ultrasound.image").Eval(
        station.GetMyContextFromRoot(context)).data[:, :, 0].copy()
    assert meshcat.web_url().startswith("http://localhost:")
    browser = HeadlessChromium(tmp / "profile")
    try:
        live = browser.screenshot(meshcat.web_url(), SCENE_READY_JS)
        save_recording(meshcat, html)
        saved = browser.screenshot(html.as_uri(), SCENE_READY_JS)
    finally:
        browser.close()
    cv2.imwrite(str(tmp / "live.png"), live)
    cv2.imwrite(str(tmp / "html.png"), saved)
    plant = station.GetSubsystemByName("plant")
    p_WP0 = probe_start_position(plant, plant.GetFrameByName("probe_face"))
    camera, target, X_WM = view_layout(p_WP0, scenario.meshcat)
    return dict(live=live, html=saved, image=image, camera=camera, target=target, X_WM=X_WM,
                p_WP0=p_WP0, width=scenario.meshcat.monitor_width_m)


def monitor_in_screenshot(shot, png) -> np.ndarray:
    """The monitor's image area of the screenshot, warped back to 224 × 224 (BGR)."""
    to_M = monitor_pixel_to_M(shot["width"])
    corners_M = to_M(np.array([-0.5, -0.5, 223.5, 223.5]), np.array([-0.5, 223.5, 223.5, -0.5]))
    corners_W = np.array([shot["X_WM"].multiply(c) for c in corners_M])
    src = project(corners_W, shot["camera"], shot["target"]).astype(np.float32)
    for x, y in src:
        assert 0 <= x < WIDTH and 0 <= y < HEIGHT, f"monitor corner off screen at ({x}, {y})"
    dst = np.float32([[0, 0], [224, 0], [224, 224], [0, 224]])
    return cv2.warpPerspective(png, cv2.getPerspectiveTransform(src, dst), (224, 224))


@pytest.mark.parametrize("source", ["html", "live"])
def test_monitor_shows_this_runs_ultrasound_image(shot, source):
    # the inner part of the image area: no bezel at the edges
    screen = monitor_in_screenshot(shot, shot[source])[20:-20, 20:-20]
    spread = screen.max(axis=2).astype(int) - screen.min(axis=2)
    assert np.median(spread) <= 12, "the monitor's pixels are not grey"
    grey = cv2.cvtColor(screen, cv2.COLOR_BGR2GRAY)
    assert len(np.unique(grey)) >= 64, "too few grey levels for an ultrasound image"
    assert grey.std() >= 20, f"no speckle: grey std {grey.std():.1f}"
    # Same picture as the station's last image, depth down and lateral to the right: it matches
    # the image far better than the image mirrored left-right or flipped upside down.
    ref = shot["image"][20:-20, 20:-20]
    small = (28, 28)

    def corr(a, b):
        a = cv2.resize(a.astype(np.float32), small, interpolation=cv2.INTER_AREA).ravel()
        b = cv2.resize(b.astype(np.float32), small, interpolation=cv2.INTER_AREA).ravel()
        return float(np.corrcoef(a, b)[0, 1])

    c = corr(grey, ref)
    assert c >= 0.8, f"the monitor does not show the station's image (correlation {c:.2f})"
    assert c >= corr(grey, ref[:, ::-1]) + 0.2, "the monitor's image is mirrored left-right"
    assert c >= corr(grey, ref[::-1]) + 0.2, "the monitor's image is upside down"


@pytest.mark.parametrize("source", ["html", "live"])
def test_view_opens_on_the_probe_with_the_arm_drawn_large(shot, source):
    hsv = cv2.cvtColor(shot[source], cv2.COLOR_BGR2HSV)
    orange = (hsv[..., 0] >= 5) & (hsv[..., 0] <= 22) & (hsv[..., 1] > 120) & (hsv[..., 2] > 60)
    # The iiwa's orange links: ~1.5 % of the screen with the camera on the probe; Meshcat's
    # default view of the whole room draws them on ~0.4 %.
    assert orange.mean() >= 0.008, f"arm small or not drawn: {orange.mean():.2%} of the pixels"
    ys, xs = np.nonzero(orange)
    probe = project(shot["p_WP0"], shot["camera"], shot["target"])[0]
    assert 0.25 * WIDTH < probe[0] < 0.75 * WIDTH and 0.25 * HEIGHT < probe[1] < 0.75 * HEIGHT
    # the arm's links are drawn above the probe, within a quarter screen of it sideways
    assert abs(np.median(xs) - probe[0]) < 0.25 * WIDTH and np.median(ys) < probe[1]
