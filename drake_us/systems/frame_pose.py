"""A LeafSystem: the pose of one body-fixed frame in another as (w, x, y, z, px, py, pz)."""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_us.geometry import GeometryError


def pose_vector(X_AB: RigidTransform) -> np.ndarray:
    """(7,) canonical quaternion (w, x, y, z) then translation (m) of a RigidTransform
    (``drake_us.geometry.from_drake_transform``'s values, in one array)."""
    return np.array(_pose_list(X_AB))


def _pose_list(X_AB: RigidTransform) -> list[float]:
    """``pose_vector`` as a list: ``quat_canonical``'s sign rule on Drake's quaternion (the
    first component with |v| > 1e-15 made positive, then w ≥ 0), in Python floats."""
    q = X_AB.rotation().ToQuaternion().wxyz().tolist()
    if not math.isfinite(q[0] + q[1] + q[2] + q[3]):
        raise GeometryError("quaternion: contains NaN or inf")
    for v in q:
        if abs(v) > 1e-15:
            if v < 0:
                q = [-c for c in q]
            q[0] = abs(q[0])
            break
    return q + X_AB.translation().tolist()


class RelativeFramePose(LeafSystem):
    """Pose of frame G (fixed on body B) in frame F (fixed on body A), from the plant's body poses.

    Input port ``body_poses``: the plant's ``body_poses`` output.
    Output port ``pose``: (7,) quaternion (w, x, y, z) with w >= 0, then position (m) of G's origin
    in F, expressed in F.
    """

    def __init__(self, plant, frame_F, frame_G) -> None:
        super().__init__()
        self._a = int(frame_F.body().index())
        self._b = int(frame_G.body().index())
        self._X_AF = frame_F.GetFixedPoseInBodyFrame()
        self._X_BG = frame_G.GetFixedPoseInBodyFrame()
        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        # Depends on the body poses alone (not on time): the loggers' read after a plant step
        # and the controller's at the next tick then share one computation.
        self.DeclareVectorOutputPort(
            "pose", 7, self._calc,
            prerequisites_of_calc={self.input_port_ticket(self._poses.get_index())})

    def calc_X_FG(self, context) -> RigidTransform:
        poses = self._poses.Eval(context)
        X_WF = poses[self._a].multiply(self._X_AF)
        X_WG = poses[self._b].multiply(self._X_BG)
        return X_WF.InvertAndCompose(X_WG)

    def _calc(self, context, output: BasicVector) -> None:
        output.SetFromVector(_pose_list(self.calc_X_FG(context)))
