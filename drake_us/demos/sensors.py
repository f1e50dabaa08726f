"""Sensor models of the paper's probe holder: an ATI Gamma 6-axis F/T sensor and an IMU.

Used by the synthetic sonographer (whole trajectories at once) and by the Drake station's simulated
sensors (one sample at a time with the random state held by the caller, e.g. in a Drake context).

F/T (frame T, N and N·m): reading = quantise(true + bias + white noise), the bias a slow random
walk. Resolutions are the paper's ATI Gamma (Supplementary #2): 1/80 N in x and y, 1/40 N in z;
torque 1/1333 N·m (the SI-65-5 calibration that has those force resolutions).

IMU: the recorded orientation is the true one perturbed by a small random rotation (white noise of
about 0.5° per axis, i.e. ~0.9° total rms), relative to the start pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drake_us.geometry import quat_canonical, quat_from_axis_angle, quat_multiply, quat_normalize


@dataclass(frozen=True)
class FTSensorModel:
    """ATI Gamma-like F/T sensor: resolution (quantisation), white noise, bias random walk.

    Attributes:
        resolution: per axis (fx, fy, fz, tx, ty, tz), N and N·m.
        noise_std: white noise per axis, N and N·m.
        bias_drift_std: bias random-walk intensity per axis, units per sqrt(second).
        initial_bias_std: spread of the bias left after the start-of-demo calibration.
    """

    resolution: tuple[float, ...] = (1 / 80, 1 / 80, 1 / 40, 1 / 1333, 1 / 1333, 1 / 1333)
    noise_std: tuple[float, ...] = (0.02, 0.02, 0.04, 0.0008, 0.0008, 0.0008)
    bias_drift_std: tuple[float, ...] = (0.006, 0.006, 0.012, 0.0002, 0.0002, 0.0002)
    initial_bias_std: tuple[float, ...] = (0.02, 0.02, 0.04, 0.0005, 0.0005, 0.0005)

    def quantise(self, wrench: np.ndarray) -> np.ndarray:
        """Rounds each channel to a multiple of its resolution (0: that channel as is)."""
        res = np.asarray(self.resolution, dtype=np.float64)
        w = np.asarray(wrench)
        if np.all(res > 0):
            return np.round(w / res) * res
        safe = np.where(res > 0, res, 1.0)
        return np.where(res > 0, np.round(w / safe) * safe, w)

    def sample(self, true_wrench: np.ndarray, bias: np.ndarray, n_noise: np.ndarray,
               n_drift: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """One reading with the random numbers given (standard normals, 6 + 6: the caller holds
        the random state, e.g. a Drake context): returns (new bias, quantised reading)."""
        new_bias = np.asarray(bias, dtype=np.float64) + np.asarray(self.bias_drift_std) * np.sqrt(
            dt) * np.asarray(n_drift, dtype=np.float64)
        noisy = np.asarray(true_wrench, dtype=np.float64) + new_bias + np.asarray(
            self.noise_std) * np.asarray(n_noise, dtype=np.float64)
        return new_bias, self.quantise(noisy)

    def initial_bias(self, rng: np.random.Generator) -> np.ndarray:
        return rng.normal(size=6) * np.asarray(self.initial_bias_std)

    def step_bias(self, bias: np.ndarray, dt: float, rng: np.random.Generator) -> np.ndarray:
        """Advances the bias random walk by ``dt`` seconds."""
        return bias + rng.normal(size=6) * np.asarray(self.bias_drift_std) * np.sqrt(dt)

    def measure(self, true_wrench: np.ndarray, bias: np.ndarray, rng: np.random.Generator
                ) -> np.ndarray:
        """One reading given the current bias."""
        noise = rng.normal(size=6) * np.asarray(self.noise_std)
        return self.quantise(np.asarray(true_wrench) + bias + noise)

    def measure_sequence(self, true_wrench: np.ndarray, dt: float, rng: np.random.Generator
                         ) -> np.ndarray:
        """Readings [T,6] of a true wrench trajectory [T,6] sampled every ``dt`` seconds."""
        w = np.asarray(true_wrench, dtype=np.float64)
        steps = rng.normal(size=w.shape) * np.asarray(self.bias_drift_std) * np.sqrt(dt)
        steps[0] = self.initial_bias(rng)
        bias = np.cumsum(steps, axis=0)
        noise = rng.normal(size=w.shape) * np.asarray(self.noise_std)
        return self.quantise(w + bias + noise)


@dataclass(frozen=True)
class ImuModel:
    """Orientation noise of the holder's IMU (ICM-20948 class after fusion).

    Attributes:
        noise_std_deg: white rotation noise per axis, degrees.
    """

    noise_std_deg: float = 0.5

    def measure_sequence(self, q_true: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Noisy canonical unit quaternions [T,4] for true orientations [T,4] (w, x, y, z)."""
        q = quat_normalize(q_true)
        rotvec = rng.normal(size=q.shape[:-1] + (3,)) * np.radians(self.noise_std_deg)
        angle = np.linalg.norm(rotvec, axis=-1)
        axis = np.where(angle[..., None] > 1e-12, rotvec, [1.0, 0.0, 0.0])
        noise = quat_from_axis_angle(axis, angle)
        return quat_canonical(quat_normalize(quat_multiply(q, noise)))
