"""Simulated 6-axis F/T sensor (ATI Gamma) between the probe holder and the probe.

The true reading is the reaction wrench of the weld ``ft_sensor -> probe`` (the load the sensor
carries), with the probe's own weight removed as the paper's gravity calibration does, expressed in
the sensor frame T about T's origin with the project's sign: the wrench the probe applies to the
patient, pressing gives ``fz > 0``. At rest that equals the contact wrench exactly; while the probe
accelerates it carries the probe's inertial load too, like a real sensor.

Sensor model of the data set (per sample, at ``rate_hz``)::

    bias_k   = bias_{k-1} + bias_drift_std · sqrt(dt) · n2_k
    sample_k = quantize(mean_k + bias_k + noise_std · n1_k, resolution)

where ``mean_k`` is the true wrench averaged over the ``average_samples`` instants
``t_k − (n−1)·dt/n, …, t_k`` (the first sample: ``t_0`` alone), as the Net F/T box filters its
7 kHz internal samples before it reports at the output rate. With ``average_samples = 1`` it is
the instantaneous value at ``t_k``: on a discrete plant stepping faster than the output rate this
aliases any step-rate oscillation of the arm into a constant offset (docs/station.md).

with ``n1, n2`` standard normal 6-vectors from a Drake ``RandomSource`` (so the random state lives
in the context and a seed reproduces a run), and ``quantize`` rounding to the ATI Gamma
resolution (1/80 N x, y; 1/40 N z; 1/1333 N·m).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydrake.systems.framework import BasicVector, LeafSystem

from drake_us.demos.sensors import FTSensorModel
from drake_us.geometry import weight_wrench

FloatArray = NDArray[np.float64]


def gravity_compensated_wrench_T(
    reaction_T: ArrayLike,
    R_WT: ArrayLike,
    mass_kg: float,
    p_TCm_T: ArrayLike,
    gravity_W: ArrayLike,
) -> FloatArray:
    """The wrench (fx fy fz tx ty tz; N, N·m) the probe applies to the patient, in T about T.

    Args:
      reaction_T: (6,) force then torque: the weld's reaction on the probe (child) body at T's
        origin, expressed in T (Drake's ``F_CJc_Jc`` reordered force-first).
      R_WT: (3, 3) orientation of T in W.
      mass_kg: mass of everything below the sensor (probe, clamp, IMU).
      p_TCm_T: (3,) its centre of mass from T's origin, in T (m).
      gravity_W: (3,) gravity acceleration in W (m/s²).

    At rest the probe's balance is ``reaction + weight + contact = 0``; the wrench the probe applies
    to the patient is ``−contact = reaction + weight`` (``drake_us.geometry.weight_wrench``).
    """
    g_T = np.asarray(R_WT, dtype=np.float64).T @ np.asarray(gravity_W, dtype=np.float64)
    return np.asarray(reaction_T, dtype=np.float64) + weight_wrench(g_T, mass_kg, p_TCm_T)


class FtSensor(LeafSystem):
    """ATI-Gamma-like F/T sensor on a weld joint of a MultibodyPlant.

    Input ports:
      body_poses: the plant's ``body_poses`` (abstract, one RigidTransform per body).
      reaction_forces: the plant's ``reaction_forces`` (abstract, one SpatialForce per joint).
      noise: 12 standard normal numbers per sample (6 white noise, 6 bias drift); leave it
        unconnected for a noise-free, drift-free but still quantised sensor.
    Output ports:
      wrench_T: (6,) the sampled reading, N and N·m, in T about T (zero-order hold).
      wrench_T_true: (6,) the noise-free, unquantised wrench at the current time (for scoring).
    State (discrete, three groups): the bias (6) and the held sample (6, the ``wrench_T``
    output), reset to zero (calibrated sensor), and the running average of the current sample
    period (8). ``average_samples`` (n): the update runs every ``1 / (n · rate_hz)`` s and each
    output is the mean of the last n true wrenches (the station sets n so that the sub-samples
    fall on the plant's steps).
    """

    def __init__(
        self,
        plant,
        weld_joint,
        rate_hz: float = 100.0,
        resolution: Sequence[float] = FTSensorModel.resolution,
        noise_std: Sequence[float] = (0.0,) * 6,
        bias_drift_std: Sequence[float] = (0.0,) * 6,
        average_samples: int = 1,
    ) -> None:
        super().__init__()
        if rate_hz <= 0:
            raise ValueError(f"FtSensor: rate_hz must be positive, got {rate_hz}")
        if int(average_samples) != average_samples or average_samples < 1:
            raise ValueError(f"FtSensor: average_samples must be an integer >= 1, got "
                             f"{average_samples}")
        for name, vec in (("resolution", resolution), ("noise_std", noise_std),
                          ("bias_drift_std", bias_drift_std)):
            if len(vec) != 6 or any(not np.isfinite(x) or x < 0 for x in vec):
                raise ValueError(f"FtSensor: {name} must be 6 non-negative numbers, got {vec}")
        child = weld_joint.child_body()
        self._joint_index = int(weld_joint.index())
        self._body_index = int(child.index())
        self._X_CJc = weld_joint.frame_on_child().GetFixedPoseInBodyFrame()
        self._R_CT = np.array(self._X_CJc.rotation().matrix())
        self._mass = float(child.default_mass())
        # CoM of the child body, measured from the joint's child frame (T), in T.
        self._p_TCm = self._X_CJc.inverse().multiply(np.asarray(child.default_com()))
        self._g_W = np.asarray(plant.gravity_field().gravity_vector(), dtype=np.float64)
        self._dt = 1.0 / float(rate_hz)
        self._n = int(average_samples)
        self._acc_reset = np.zeros(8)
        self._drift_step = np.asarray(bias_drift_std, dtype=np.float64) * np.sqrt(self._dt)
        self._noise_std = np.asarray(noise_std, dtype=np.float64)
        self._res = np.asarray(resolution, dtype=np.float64)
        self._res_positive = bool(np.all(self._res > 0))
        self._model = FTSensorModel(resolution=tuple(resolution), noise_std=tuple(noise_std),
                                    bias_drift_std=tuple(bias_drift_std))

        self._poses = self.DeclareAbstractInputPort(
            "body_poses", plant.get_body_poses_output_port().Allocate()
        )
        self._reactions = self.DeclareAbstractInputPort(
            "reaction_forces", plant.get_reaction_forces_output_port().Allocate()
        )
        self._noise = self.DeclareVectorInputPort("noise", 12)
        self._bias = self.DeclareDiscreteState(6)
        self._sample = self.DeclareDiscreteState(6)
        # running sum of the true wrench (6), the number of terms, the sub-sample phase; the
        # phase starts at n - 1 so that the first sample is taken at t = 0
        acc0 = np.zeros(8)
        acc0[7] = self._n - 1
        self._acc = self.DeclareDiscreteState(acc0)
        self.DeclarePeriodicDiscreteUpdateEvent(self._dt / self._n, 0.0, self._update)
        # the held sample is the output: Drake serves it from the state without a callback
        self.DeclareStateOutputPort("wrench_T", self._sample)
        # The true wrench depends on the plant's body poses and reaction forces alone (not on
        # time or the noise): the loggers' read after a plant step and this sensor's update at
        # the next step share one computation through the port's cache.
        self._true_port = self.DeclareVectorOutputPort(
            "wrench_T_true", 6, self._out_true,
            prerequisites_of_calc={self.input_port_ticket(self._poses.get_index()),
                                   self.input_port_ticket(self._reactions.get_index())})

    def true_wrench(self, context) -> FloatArray:
        """The noise-free wrench in T (N, N·m) from the plant's current outputs
        (``gravity_compensated_wrench_T``, written out: it runs at every plant step)."""
        R_WT = self._poses.Eval(context)[self._body_index].rotation().matrix() @ self._R_CT
        F = self._reactions.Eval(context)[self._joint_index]
        f = self._mass * (self._g_W @ R_WT)  # the weight m g in T: R_WT^T g
        c = self._p_TCm
        out = np.empty(6)
        out[:3] = F.translational()
        out[3:] = F.rotational()
        out[0] += f[0]
        out[1] += f[1]
        out[2] += f[2]
        out[3] += c[1] * f[2] - c[2] * f[1]
        out[4] += c[2] * f[0] - c[0] * f[2]
        out[5] += c[0] * f[1] - c[1] * f[0]
        return out

    def _update(self, context, discrete_state) -> None:
        acc = discrete_state.get_mutable_vector(self._acc)
        x = context.get_discrete_state(self._acc).get_value()
        a = np.empty(8)
        a[:6] = x[:6] + self._true_port.Eval(context)
        a[6] = x[6] + 1.0
        a[7] = x[7] + 1.0
        if a[7] < self._n:
            acc.SetFromVector(a)
            return
        bias = np.array(context.get_discrete_state(self._bias).get_value())
        mean = a[:6] / a[6]
        if self._noise.HasValue(context):  # FTSensorModel.sample, inlined (hot path)
            n = self._noise.Eval(context)
            bias += self._drift_step * n[6:]
            mean += bias + self._noise_std * n[:6]
        else:
            mean += bias
        sample = np.round(mean / self._res) * self._res if self._res_positive else \
            self._model.quantise(mean)
        discrete_state.get_mutable_vector(self._bias).SetFromVector(bias)
        discrete_state.get_mutable_vector(self._sample).SetFromVector(sample)
        acc.SetFromVector(self._acc_reset)

    def _out_true(self, context, output: BasicVector) -> None:
        output.SetFromVector(self.true_wrench(context))
