"""``drake-us ft-calibrate``: fit F/T bias, probe mass and centre of mass from static poses.

Input: a CSV with a header row naming at least ``qw,qx,qy,qz,fx,fy,fz,tx,ty,tz`` — the sensor
orientation ``q_WT`` (scalar first; W has gravity along -z) and the raw reading in T (N, N·m,
after the sensor mounting map), one row per sample, probe in the air, several static poses.
Output: the calibration JSON read by ``drake_us.hardware.gravity.FtCalibration.load``.
"""

from __future__ import annotations

import argparse
import csv
import math
from pathlib import Path

import numpy as np

from drake_us.checks import GRAVITY_RANGE_MPS2, check_range, check_wrench
from drake_us.cli import CliError
from drake_us.hardware.gravity import CalibrationError, fit_calibration

COLUMNS = ("qw", "qx", "qy", "qz", "fx", "fy", "fz", "tx", "ty", "tz")


def read_pose_csv(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(q_WT (N, 4), raw_T (N, 6)) from the CSV; ``CliError`` naming file and row on bad input."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise CliError(f"{path}: no such file") from None
    except UnicodeDecodeError as e:
        raise CliError(f"{path}: not a text CSV file (byte {e.start} is not UTF-8)") from None
    if "\0" in text:
        raise CliError(f"{path}: not a text CSV file (contains NUL bytes)")
    lines = (row for row in text.splitlines() if row.strip()
             and not row.lstrip().startswith("#"))
    reader = csv.DictReader(lines)
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in COLUMNS if c not in header]
    if missing:
        raise CliError(
            f"{path}: missing column(s) {', '.join(missing)}; need {','.join(COLUMNS)}"
        )
    reader.fieldnames = header
    rows = []
    for i, row in enumerate(reader, start=1):
        try:
            vals = [float(row[c]) for c in COLUMNS]
        except (TypeError, ValueError):
            raise CliError(f"{path}: data row {i}: non-numeric or missing value") from None
        if not all(math.isfinite(v) for v in vals):
            raise CliError(f"{path}: data row {i}: non-finite value")
        check_wrench(vals[4:], f"{path}: data row {i}", error=CliError)
        rows.append(vals)
    if not rows:
        raise CliError(f"{path}: no data rows")
    a = np.array(rows)
    return a[:, :4], a[:, 4:]


def run(args: argparse.Namespace) -> int:

    check_range(args.gravity, "--gravity", *GRAVITY_RANGE_MPS2, unit="m/s^2", error=CliError)
    check_range(args.min_spread, "--min-spread", 0.0, 1.0, lo_open=True, error=CliError)
    out = Path(args.output)
    if out.is_dir():
        raise CliError(f"-o {out}: is a directory")
    q, w = read_pose_csv(Path(args.poses))
    try:
        cal = fit_calibration(
            q, w, gravity=args.gravity, min_spread=args.min_spread, where=str(args.poses)
        )
    except CalibrationError as e:
        raise CliError(str(e)) from None
    if not out.parent.is_dir():
        raise CliError(f"{out}: directory {out.parent} does not exist")
    cal.save(out)
    fit = cal.fit
    print(
        f"mass {cal.mass_kg:.4f} kg, com_T ({', '.join(f'{c * 1000:.1f}' for c in cal.com_T)}) mm, "
        f"bias F ({', '.join(f'{b:.3f}' for b in cal.bias[:3])}) N, "
        f"bias tau ({', '.join(f'{b:.4f}' for b in cal.bias[3:])}) N m; "
        f"residual RMS {fit['residual_rms_force_N']:.3f} N / "
        f"{fit['residual_rms_torque_Nm']:.4f} N m "
        f"over {fit['n_samples']} samples -> {out}"
    )
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "ft-calibrate",
        help="fit F/T sensor bias and probe mass/centre of mass from static poses",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("poses", help="CSV with columns " + ",".join(COLUMNS))
    p.add_argument("-o", "--output", required=True, help="calibration JSON to write")
    p.add_argument("--gravity", type=float, default=9.80665,
                   help=f"m/s^2, {GRAVITY_RANGE_MPS2[0]}..{GRAVITY_RANGE_MPS2[1]} "
                        "(default 9.80665)")
    p.add_argument(
        "--min-spread", type=float, default=0.1,
        help="least gravity-direction spread accepted, in (0, 1] (default 0.1, about +-10 deg "
             "tilts); an ill-conditioned fit is refused whatever it is",
    )
    p.set_defaults(func=run)
