"""Writing a scan run's outputs: time series (HDF5), plots (PNG), metrics (JSON).

``timeseries.h5`` layout (SI units; quaternions (w, x, y, z); wrenches (fx fy fz tx ty tz) in T,
applied by the probe to the patient):

* group ``control`` (control rate, 100 Hz): ``time`` [N] s; ``q`` / ``q_command`` [N, 7] joint
  positions measured / commanded (rad); ``quat`` [N, 4] measured probe orientation q_SP and
  ``position`` [N, 3] probe-face position in S (m); ``target_quat`` [N, 4] q_SP* and
  ``target_fz`` [N] fz* as given to the MPC; ``wrench`` / ``wrench_true`` [N, 6] F/T reading
  with / without the sensor model; ``wrench_target`` [N, 6] the policy's wrench;
  ``policy_quat`` [N, 4]; ``stable``, ``log_likelihood``, ``component``, ``phase``, ``fault``
  [N]; ``diagnostics`` [N, D] with the column names in its ``columns`` attribute.
* group ``frames`` (image rate): ``time``, ``phase``, ``kidney_fraction``, ``stable`` [M].
* root attributes: ``volunteer``, ``scenario`` (YAML), ``model``, ``metrics`` (JSON).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from drake_us.control import Phase
from drake_us.scan.metrics import geodesic_deg


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_metrics(path: str | Path, metrics: dict) -> Path:
    """``metrics.json`` (NaN/inf written as null)."""
    p = Path(path)
    p.write_text(json.dumps(_jsonable(metrics), indent=2, sort_keys=True) + "\n")
    return p


def write_timeseries(path: str | Path, control: dict, frames: dict, attrs: dict,
                     diagnostics_columns: tuple[str, ...]) -> Path:
    """The HDF5 file described in the module docstring."""
    import h5py

    p = Path(path)
    with h5py.File(p, "w") as f:
        g = f.create_group("control")
        pose = np.asarray(control["pose"])
        items = {
            "time": control["time"], "q": control["q"], "q_command": control["q_command"],
            "quat": pose[:, :4], "position": pose[:, 4:], "target_quat": control["target_quat"],
            "target_fz": control["target_fz"], "wrench": control["wrench"],
            "wrench_true": control["wrench_true"], "wrench_target": control["policy_wrench"],
            "policy_quat": control["policy_quat"], "stable": control["stable"],
            "log_likelihood": control["log_likelihood"], "component": control["component"],
            "phase": control["phase"], "fault": control["fault"],
            "diagnostics": control["diagnostics"],
        }
        for k, v in items.items():
            g.create_dataset(k, data=np.asarray(v, dtype=np.float64), compression="gzip")
        g["diagnostics"].attrs["columns"] = json.dumps(list(diagnostics_columns))
        fg = f.create_group("frames")
        for k, v in frames.items():
            fg.create_dataset(k, data=np.asarray(v))
        for k, v in attrs.items():
            f.attrs[k] = v if isinstance(v, (int, float, str)) else json.dumps(_jsonable(v))
    return p


def _shade_phases(ax, t, phase) -> None:
    colours = {Phase.APPROACH: "#dddddd", Phase.ALIGN: "#cfe8ff", Phase.SCAN: "#ffffff",
               Phase.RETRACT: "#ffe4c4", Phase.HOLD: "#ffc0c0", Phase.DONE: "#eeeeee"}
    ph = np.asarray(phase).round().astype(int)
    if not len(t):
        return
    start = 0
    for i in range(1, len(ph) + 1):
        if i == len(ph) or ph[i] != ph[start]:
            p = Phase(ph[start]) if ph[start] in Phase._value2member_map_ else None
            if p is not None and p != Phase.SCAN:
                ax.axvspan(t[start], t[min(i, len(t) - 1)], color=colours[p], lw=0, zorder=0)
            start = i


def _rotvec_deg(q: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = np.asarray(q, dtype=np.float64)
    return np.degrees(Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_rotvec())


def plot_tracking(out_dir: str | Path, control: dict, force_limit: float) -> list[Path]:
    """``force.png`` (fz measured, true, MPC target, policy target, limit) and
    ``orientation.png`` (rotation vector of q_SP and q_SP* in degrees, tracking error)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt


    out = Path(out_dir)
    t = np.asarray(control["time"])
    ph = control["phase"]
    fig, ax = plt.subplots(figsize=(10, 4))
    _shade_phases(ax, t, ph)
    ax.plot(t, control["wrench"][:, 2], lw=0.6, color="0.6", label="fz measured")
    ax.plot(t, control["wrench_true"][:, 2], lw=1.0, color="C0", label="fz true")
    ax.plot(t, control["target_fz"], lw=1.0, color="C1", label="fz* (MPC target)")
    ax.plot(t, control["policy_wrench"][:, 2], lw=0.8, ls=":", color="C2", label="policy fz")
    ax.axhline(force_limit, color="r", lw=0.8, ls="--", label="limit")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("normal force (N)")
    ax.set_title("Force tracking (shaded: approach / align / retract / hold)")
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    pf = out / "force.png"
    fig.savefig(pf, dpi=110)
    plt.close(fig)

    q = np.asarray(control["pose"])[:, :4]
    qt = np.asarray(control["target_quat"])
    rv, rvt = _rotvec_deg(q), _rotvec_deg(qt)
    err = geodesic_deg(q, qt)
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    _shade_phases(a1, t, ph)
    for i, name in enumerate("xyz"):
        a1.plot(t, rv[:, i], color=f"C{i}", lw=1.0, label=f"q_SP {name}")
        a1.plot(t, rvt[:, i], color=f"C{i}", lw=0.8, ls="--", label=f"q_SP* {name}")
    a1.set_ylabel("rotation vector (deg)")
    a1.legend(loc="upper right", fontsize=7, ncol=3)
    a1.set_title("Orientation tracking (probe in scan frame S)")
    _shade_phases(a2, t, ph)
    a2.plot(t, err, color="k", lw=0.8)
    a2.set_ylabel("error (deg)")
    a2.set_xlabel("time (s)")
    fig.tight_layout()
    po = out / "orientation.png"
    fig.savefig(po, dpi=110)
    plt.close(fig)
    return [pf, po]
