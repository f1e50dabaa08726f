"""Meshcat layout numerics (no browser): the monitor faces the camera, the camera looks at the
probe and the monitor, the monitor's pixel map, and the scenario's checks of the new fields.
The browser's view of all this: tests/test_meshcat_browser.py."""

import numpy as np
import pytest
from pydrake.math import RigidTransform
from pydrake.systems.sensors import ImageGrey8U

from drake_us.station.scenario import MeshcatConfig, ScenarioError, load_scenario
from drake_us.station.visualization import (
    MONITOR_SCREEN_PATH,
    UltrasoundMonitor,
    facing_rotation,
    make_meshcat,
    monitor_pixel_to_M,
    view_layout,
)


@pytest.mark.parametrize("toward", [[1, 0, 0], [0.9, -0.3, 0.4], [0, 0, 1], [0, 0, -2]])
def test_facing_rotation_points_z_along_the_direction_with_y_up(toward):
    R = facing_rotation(toward).matrix()
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R[:, 2], np.asarray(toward) / np.linalg.norm(toward), atol=1e-12)
    if abs(R[2, 2]) < 0.99:
        assert R[2, 0] == pytest.approx(0.0, abs=1e-12)  # screen x horizontal
        assert R[2, 1] > 0  # screen y upwards


def test_facing_rotation_rejects_a_zero_direction():
    with pytest.raises(ValueError, match="non-zero finite"):
        facing_rotation([0, 0, 0])


def test_view_layout_centres_the_view_between_probe_and_monitor():
    config = MeshcatConfig()
    p = np.array([0.58, 0.0, 0.13])
    camera, target, X_WM = view_layout(p, config)
    centre = X_WM.translation()
    np.testing.assert_allclose(centre, p + config.monitor_offset_m)
    np.testing.assert_allclose(target, 0.5 * (p + centre))
    np.testing.assert_allclose(camera, target + config.camera_offset_m)
    # the screen's normal points at the camera
    to_camera = (camera - centre) / np.linalg.norm(camera - centre)
    np.testing.assert_allclose(X_WM.rotation().matrix()[:, 2], to_camera, atol=1e-12)
    config.monitor = False
    camera, target, X_WM = view_layout(p, config)
    assert X_WM is None
    np.testing.assert_allclose(target, p)


def test_monitor_pixel_map_spans_the_screen_depth_down_lateral_right():
    to_M = monitor_pixel_to_M(0.36)
    corners = to_M(np.array([-0.5, -0.5, 223.5]), np.array([-0.5, 223.5, -0.5]))
    np.testing.assert_allclose(corners[0], [-0.18, 0.18, 0.0])  # top left
    np.testing.assert_allclose(corners[1], [0.18, 0.18, 0.0])  # top right: columns go right
    np.testing.assert_allclose(corners[2], [-0.18, -0.18, 0.0])  # bottom left: rows go down


@pytest.mark.parametrize("override, key", [
    ("meshcat.monitor_width_m=0", "meshcat.monitor_width_m"),
    ("meshcat.monitor_grid=1", "meshcat.monitor_grid"),
    ("meshcat.camera_offset_m=[1, 2]", "meshcat.camera_offset_m"),
    ("meshcat.camera_offset_m=[0, 0, 0.01]", "meshcat.camera_offset_m"),
    ("meshcat.monitor_offset_m=[0, .nan, 0]", "meshcat.monitor_offset_m"),
    ("meshcat.monitor_min_force_N=-1", "meshcat.monitor_min_force_N"),
])
def test_bad_meshcat_layout_values_are_named(override, key):
    with pytest.raises(ScenarioError, match=key):
        load_scenario("ci", overrides=[override])


def test_monitor_follows_the_image_in_contact_and_freezes_off_the_skin():
    meshcat = make_meshcat()
    monitor = UltrasoundMonitor(meshcat, RigidTransform([0.6, 0.4, 0.3]), 0.36, 16, 0.1)
    context = monitor.CreateDefaultContext()
    rng = np.random.default_rng(0)

    def show(force_N):
        img = ImageGrey8U(224, 224)
        img.mutable_data[:, :, 0] = rng.integers(0, 256, (224, 224), dtype=np.uint8)
        monitor.GetInputPort("image").FixValue(context, img)
        monitor.GetInputPort("contact").FixValue(context, [force_N, 0.0, 0.0])
        monitor.ForcedPublish(context)
        return meshcat.StaticHtml()

    first = show(0.0)  # nothing drawn yet: the first image is drawn, pressing or not
    assert meshcat.HasPath(MONITOR_SCREEN_PATH)
    pressing = show(5.0)
    assert pressing != first
    assert show(0.0) == pressing  # lifted off: frozen
    assert show(1.5) == pressing  # below min_force_N (2 N): still frozen
    assert show(2.0) != pressing
