"""Meshcat for the scan station: arm, probe, patient, contact forces, a triad for the commanded
probe pose, the current ultrasound image drawn in its true place (the imaging plane under the
probe: P's x–z plane, lateral along +x_P, depth along +z_P from the face) and, large enough to
read, on a scanner monitor: the same image drawn flat (``meshcat.monitor_width_m`` a side; depth
down, lateral +x_P to the right), fixed beside the patient and facing the camera; lifted off (below
``meshcat.monitor_min_force_N``) the monitor keeps the last image taken pressing.

The camera opens on the probe and the monitor (``meshcat.camera_on_probe``): it is placed when the
station is built, from the probe face's start position (the plant's default pose), with
``Meshcat.SetCameraPose``; the camera's pose and target are part of the scene that
``StaticHtml()`` saves, so the recorded file opens on the same view.

Meshcat is always bound to localhost. Headless runs record the animation and save
``Meshcat.StaticHtml()`` (self-contained; opens offline) with ``save_recording``. The recording
animates poses (arm, probe, image plane, triad); the image's pixels in the saved file are those of
the last frame drawn (Meshcat records transforms, not mesh colours): on the plane the last image
(blank after the retract), on the monitor the last image taken pressing.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.geometry import (
    Box,
    Cylinder,
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Rgba,
    Role,
)
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams
from pydrake.systems.framework import LeafSystem
from pydrake.systems.sensors import ImageGrey8U

from drake_us.geometry import to_drake_transform

IMAGE_PATH = "ultrasound/image_plane"
TRIAD_PATH = "ultrasound/commanded_probe"
MONITOR_PATH = "ultrasound/monitor"
#: The monitor's screen (the image mesh) under MONITOR_PATH; its bezel is MONITOR_PATH/bezel.
MONITOR_SCREEN_PATH = f"{MONITOR_PATH}/screen"


def make_meshcat(config=None) -> Meshcat:
    """A Meshcat bound to localhost (port from ``config.port`` if given)."""
    port = getattr(config, "port", None) if config is not None else None
    params = MeshcatParams(host="localhost")
    if port is not None:
        params.port = int(port)
    return Meshcat(params)


def save_recording(meshcat: Meshcat, html_path: str | Path) -> Path:
    """Stops and publishes the recording, then writes the standalone HTML file."""
    meshcat.StopRecording()
    meshcat.PublishRecording()
    path = Path(html_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(meshcat.StaticHtml())
    return path


def image_grid_mesh(n: int, pixel_to_P) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (3, (n+1)²) in P and faces (3, 2n²) of the image plane, from the probe's pixel map.

    ``pixel_to_P(rows, cols) -> (..., 3)`` maps (fractional) pixel centres to P (m); vertex
    (r, c) of the grid sits at pixel coordinates spanning the whole 224×224 image.
    """
    g = np.linspace(-0.5, 223.5, n + 1)
    r, c = np.meshgrid(g, g, indexing="ij")
    V = np.asarray(pixel_to_P(r.ravel(), c.ravel()), dtype=np.float64).T
    idx = np.arange((n + 1) * (n + 1)).reshape(n + 1, n + 1)
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    cc, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
    F = np.concatenate([np.stack([a, b, d]), np.stack([a, d, cc])], axis=1)
    return V, F.astype(np.int32)


def flat_pixel_to_P(width_m: float = 0.16, depth_m: float = 0.16):
    """A pixel map for renderers without one: the image spans width × depth below the face."""

    def pixel_to_P(rows, cols):
        x = (np.asarray(cols) + 0.5) / 224.0 * width_m - 0.5 * width_m
        z = (np.asarray(rows) + 0.5) / 224.0 * depth_m
        return np.stack([x, np.zeros_like(x), z], axis=-1)

    return pixel_to_P


def image_vertex_colours(image: np.ndarray, n: int) -> np.ndarray:
    """(3, (n+1)²) grey RGB in [0, 1] sampled from a 224×224 uint8 image at the grid vertices."""
    small = cv2.resize(np.asarray(image, dtype=np.uint8), (n + 1, n + 1),
                       interpolation=cv2.INTER_AREA)
    g = small.astype(np.float64).ravel() / 255.0
    return np.stack([g, g, g])


class UltrasoundImageView(LeafSystem):
    """Draws the ultrasound image on the imaging plane under the probe (publishes at image rate).

    Inputs: ``image`` (ImageGrey8U), ``body_poses`` (plant). The plane hangs from P.
    """

    def __init__(self, meshcat: Meshcat, plant, frame_P, pixel_to_P, grid: int,
                 period_s: float) -> None:
        super().__init__()
        self._meshcat = meshcat
        self._n = int(grid)
        self._V, self._F = image_grid_mesh(self._n, pixel_to_P)
        self._body = int(frame_P.body().index())
        self._X_BP = frame_P.GetFixedPoseInBodyFrame()
        self._image = self.DeclareAbstractInputPort("image", _image_model())
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context) -> None:
        img = np.asarray(self._image.Eval(context).data)[:, :, 0]
        colours = image_vertex_colours(img, self._n)
        self._meshcat.SetTriangleColorMesh(IMAGE_PATH, self._V, self._F, colours)
        X_WP = self._poses.Eval(context)[self._body].multiply(self._X_BP)
        self._meshcat.SetTransform(IMAGE_PATH, X_WP, context.get_time())


def monitor_pixel_to_M(width_m: float):
    """The monitor's pixel map: pixel (row, col) to its frame M (m), the image ``width_m`` a side.

    M: x to the viewer's right (image columns, lateral), y up (rows run down: depth), z out of the
    screen towards the viewer; the origin is the image's centre.
    """

    def pixel_to_M(rows, cols):
        x = ((np.asarray(cols) + 0.5) / 224.0 - 0.5) * width_m
        y = (0.5 - (np.asarray(rows) + 0.5) / 224.0) * width_m
        return np.stack([x, y, np.zeros_like(x)], axis=-1)

    return pixel_to_M


def facing_rotation(toward_W) -> RotationMatrix:
    """R_WM of a screen whose z (its normal) points along ``toward_W`` and whose y is as close to
    world up (+z) as it can be (world +y when ``toward_W`` is vertical)."""
    z = np.asarray(toward_W, dtype=np.float64)
    norm = np.linalg.norm(z)
    if not (np.isfinite(norm) and norm > 0):
        raise ValueError(f"facing_rotation: direction must be a non-zero finite 3-vector, got {z}")
    z = z / norm
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.99 else np.array([0.0, 1.0, 0.0])
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    return RotationMatrix(np.column_stack([x, np.cross(z, x), z]))


def view_layout(p_WP0, config) -> tuple[np.ndarray, np.ndarray, RigidTransform | None]:
    """Camera position, camera target and the monitor's pose X_WM (None without a monitor), all
    in world (m), for the probe face's start position ``p_WP0`` and a ``MeshcatConfig``.

    The monitor's centre is ``p_WP0 + monitor_offset_m``; the target is midway between the probe
    face and the monitor (the probe face without a monitor); the camera is at
    ``target + camera_offset_m``; the monitor faces the camera.
    """
    p = np.asarray(p_WP0, dtype=np.float64)
    X_WM = None
    target = p
    if config.monitor:
        centre = p + np.asarray(config.monitor_offset_m, dtype=np.float64)
        target = 0.5 * (p + centre)
    camera = target + np.asarray(config.camera_offset_m, dtype=np.float64)
    if config.monitor:
        X_WM = RigidTransform(facing_rotation(camera - centre), centre)
    return camera, target, X_WM


class UltrasoundMonitor(LeafSystem):
    """Draws the ultrasound image flat on a scanner monitor at the fixed pose X_WM (publishes at
    image rate). Inputs: ``image`` (ImageGrey8U), ``contact`` (3: the probe's normal force (N)
    first, as the ultrasound probe's ``contact`` port). The monitor (screen and a dark bezel) is
    placed in Meshcat when the system is made.

    The screen follows the image while the probe presses at least ``min_force_N``; below it
    (lifting off, retracted) it keeps the last such image, like a scanner's freeze (the first
    image is drawn in any case). So the saved HTML, which keeps the last colours drawn, shows the
    scan's last image and not the dim or blank ones of the retract.
    """

    def __init__(self, meshcat: Meshcat, X_WM: RigidTransform, width_m: float, grid: int,
                 period_s: float, min_force_N: float = 2.0) -> None:
        super().__init__()
        self._meshcat = meshcat
        self._min_force = float(min_force_N)
        self._n = int(grid)
        self._V, self._F = image_grid_mesh(self._n, monitor_pixel_to_M(width_m))
        border = 0.04 * width_m
        meshcat.SetTransform(MONITOR_PATH, X_WM)
        meshcat.SetObject(f"{MONITOR_PATH}/bezel",
                          Box(width_m + 2 * border, width_m + 2 * border, border),
                          Rgba(0.08, 0.08, 0.09, 1.0))
        meshcat.SetTransform(f"{MONITOR_PATH}/bezel", RigidTransform([0.0, 0.0, -0.6 * border]))
        self._image = self.DeclareAbstractInputPort("image", _image_model())
        self._contact = self.DeclareVectorInputPort("contact", 3)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)
        self.DeclareForcedPublishEvent(self._publish)

    def _publish(self, context) -> None:
        pressing = float(self._contact.Eval(context)[0]) >= self._min_force
        if not pressing and self._meshcat.HasPath(MONITOR_SCREEN_PATH):
            return  # frozen on the last image taken pressing
        img = np.asarray(self._image.Eval(context).data)[:, :, 0]
        self._meshcat.SetTriangleColorMesh(MONITOR_SCREEN_PATH, self._V, self._F,
                                           image_vertex_colours(img, self._n))


def probe_start_position(plant, frame_P) -> np.ndarray:
    """p_WP (m) of the probe face in the plant's default configuration (the station's start)."""
    context = plant.CreateDefaultContext()
    return plant.CalcRelativeTransform(context, plant.world_frame(), frame_P).translation()


def _image_model():

    return AbstractValue.Make(ImageGrey8U(224, 224))


class CommandedPoseTriad(LeafSystem):
    """Input ``commanded_pose_S`` (7: w x y z px py pz, the commanded P in S), drawn as a triad.

    With ``meshcat=None`` it only declares the port (so the station's ports do not depend on
    whether Meshcat is on). Unconnected: nothing is drawn.
    """

    def __init__(self, meshcat: Meshcat | None = None, plant=None, frame_S=None,
                 period_s: float = 0.04, length_m: float = 0.06) -> None:
        super().__init__()
        self._meshcat = meshcat
        self._cmd = self.DeclareVectorInputPort("commanded_pose_S", 7)
        if meshcat is None:
            return
        self._body = int(frame_S.body().index())
        self._X_BS = frame_S.GetFixedPoseInBodyFrame()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        radius = 0.003
        axes = {
            "x": (RotationMatrix.MakeYRotation(np.pi / 2), Rgba(1, 0, 0, 1)),
            "y": (RotationMatrix.MakeXRotation(-np.pi / 2), Rgba(0, 1, 0, 1)),
            "z": (RotationMatrix(), Rgba(0, 0, 1, 1)),
        }
        for name, (R, rgba) in axes.items():
            path = f"{TRIAD_PATH}/{name}"
            meshcat.SetObject(path, Cylinder(radius, length_m), rgba)
            meshcat.SetTransform(path, RigidTransform(R, R.multiply([0, 0, length_m / 2])))
        meshcat.SetProperty(TRIAD_PATH, "visible", False)
        self.DeclarePeriodicPublishEvent(period_s, 0.0, self._publish)

    def _publish(self, context) -> None:
        if not self._cmd.HasValue(context):
            return
        x = self._cmd.Eval(context)
        X_SC = to_drake_transform(x[:4], x[4:])
        X_WS = self._poses.Eval(context)[self._body].multiply(self._X_BS)
        t = context.get_time()
        self._meshcat.SetProperty(TRIAD_PATH, "visible", True, t)
        self._meshcat.SetTransform(TRIAD_PATH, X_WS.multiply(X_SC), t)


def add_commanded_pose_sink(builder) -> None:
    """Adds the port-only triad (no Meshcat) and exports ``probe.commanded_pose_S``."""
    triad = builder.AddSystem(CommandedPoseTriad())
    triad.set_name("commanded_pose_triad")
    builder.ExportInput(triad.GetInputPort("commanded_pose_S"), "probe.commanded_pose_S")


def add_station_visualization(builder, plant, scene_graph, meshcat: Meshcat, config, frame_S,
                              frame_P, ultrasound_probe, renderer) -> None:
    """Meshcat visualizer (illustration), contact forces, image plane, scanner monitor, camera on
    the probe (``view_layout``) and commanded-pose triad.

    Exports ``probe.commanded_pose_S``. If ``config.html_path`` is set, recording starts here;
    call ``save_recording(meshcat, config.html_path)`` after the simulation.
    """
    camera, target, X_WM = view_layout(probe_start_position(plant, frame_P), config)
    if config.camera_on_probe:
        meshcat.SetCameraPose(camera, target)
    MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat,
        MeshcatVisualizerParams(role=Role.kIllustration, publish_period=config.publish_period_s),
    )
    if config.show_contact_forces:
        ContactVisualizer.AddToBuilder(
            builder, plant, meshcat,
            ContactVisualizerParams(
                publish_period=config.publish_period_s, newtons_per_meter=200.0
            ),
        )
    if config.show_image:
        probe = getattr(renderer, "probe", None)
        pixel_to_P = getattr(probe, "pixel_to_P", None) or flat_pixel_to_P()
        view = builder.AddSystem(UltrasoundImageView(
            meshcat, plant, frame_P, pixel_to_P, config.image_grid,
            1.0 / ultrasound_probe.rate_hz,
        ))
        view.set_name("ultrasound_image_view")
        builder.Connect(ultrasound_probe.GetOutputPort("image"), view.GetInputPort("image"))
        builder.Connect(plant.get_body_poses_output_port(), view.GetInputPort("body_poses"))
    if config.monitor:
        monitor = builder.AddSystem(UltrasoundMonitor(
            meshcat, X_WM, config.monitor_width_m, config.monitor_grid,
            1.0 / ultrasound_probe.rate_hz, config.monitor_min_force_N,
        ))
        monitor.set_name("ultrasound_monitor")
        builder.Connect(ultrasound_probe.GetOutputPort("image"), monitor.GetInputPort("image"))
        builder.Connect(ultrasound_probe.GetOutputPort("contact"),
                        monitor.GetInputPort("contact"))
    triad = builder.AddSystem(
        CommandedPoseTriad(meshcat, plant, frame_S, config.publish_period_s)
    )
    triad.set_name("commanded_pose_triad")
    builder.Connect(plant.get_body_poses_output_port(), triad.GetInputPort("body_poses"))
    builder.ExportInput(triad.GetInputPort("commanded_pose_S"), "probe.commanded_pose_S")
    if config.html_path:
        meshcat.StartRecording(frames_per_second=1.0 / config.publish_period_s,
                               set_visualizations_while_recording=True)

