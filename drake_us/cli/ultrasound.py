"""``drake-us ultrasound``: look at the simulator.

``drake-us ultrasound sheets --out DIR`` writes PNG contact sheets (nominal view of all 24
volunteers, with and without label maps; one volunteer under a force x tilt sweep).
``drake-us ultrasound render --volunteer N --force F --out FILE.png`` renders one frame.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from drake_us.anatomy import make_patient
from drake_us.checks import (
    MAX_PROBE_FORCE_N,
    MAX_SKIN_OFFSET_M,
    MAX_TILT_DEG,
    check_range,
)
from drake_us.cli import CliError
from drake_us.cohort import CohortError, check_volunteer_id
from drake_us.geometry import quat_from_axis_angle, quat_multiply
from drake_us.ultrasound import ProbeError, ProbeSpec, UltrasoundSimulator, kidney_fraction
from drake_us.ultrasound.sheets import nominal_sheet, sweep_sheet


def register(subparsers) -> None:
    parser = subparsers.add_parser("ultrasound", help="simulated ultrasound images")
    sub = parser.add_subparsers(dest="ultrasound_command", metavar="ACTION")
    sheets = sub.add_parser("sheets", help="write PNG contact sheets")
    sheets.add_argument("--out", required=True, type=Path, help="output directory")
    sheets.add_argument("--volunteer", type=int, default=13,
                        help="volunteer of the force/tilt sweep (default 13)")
    sheets.add_argument("--depth-cm", type=float, default=16.0, help="imaging depth")
    sheets.set_defaults(func=_sheets)
    render = sub.add_parser("render", help="render one frame to a PNG")
    render.add_argument("--volunteer", type=int, required=True)
    render.add_argument("--force", type=float, default=8.0,
                        help=f"contact force, N (0..{MAX_PROBE_FORCE_N:g})")
    render.add_argument("--tilt-deg", type=float, default=0.0,
                        help="in-plane tilt about the probe's elevation axis, degrees "
                             f"(±{MAX_TILT_DEG:g})")
    render.add_argument("--rock-deg", type=float, default=0.0,
                        help=f"out-of-plane tilt about the array axis, degrees (±{MAX_TILT_DEG:g})")
    render.add_argument("--x-mm", type=float, default=0.0,
                        help=f"cranial offset on the skin, mm (±{MAX_SKIN_OFFSET_M * 1e3:g})")
    render.add_argument("--depth-cm", type=float, default=16.0, help="imaging depth")
    render.add_argument("--out", required=True, type=Path,
                        help="output image (.png; any type OpenCV writes)")
    render.set_defaults(func=_render)
    parser.set_defaults(func=lambda args: parser.print_help() or 2)


def _probe(depth_cm: float):

    try:
        return ProbeSpec(depth_m=depth_cm / 100.0)
    except ProbeError as e:
        raise CliError(str(e)) from None


def _volunteer(vid: int) -> int:

    try:
        return check_volunteer_id(vid, "--volunteer")
    except CohortError as e:
        raise CliError(str(e)) from None


def _sheets(args: argparse.Namespace) -> int:

    vid = _volunteer(args.volunteer)
    probe = _probe(args.depth_cm)
    out: Path = args.out
    if out.exists() and not out.is_dir():
        raise CliError(f"--out {out} exists and is not a directory")
    written = [
        nominal_sheet(out / "nominal_all_volunteers.png", probe),
        nominal_sheet(out / "nominal_all_volunteers_labels.png", probe, with_labels=True),
        sweep_sheet(out / f"sweep_force_tilt_volunteer{vid:02d}.png", vid, probe),
    ]
    for p in written:
        print(p)
    return 0


def _render(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np


    vid = _volunteer(args.volunteer)
    force = check_range(args.force, "--force", 0.0, MAX_PROBE_FORCE_N, unit="N", error=CliError)
    for flag, v in (("--tilt-deg", args.tilt_deg), ("--rock-deg", args.rock_deg)):
        check_range(v, flag, -MAX_TILT_DEG, MAX_TILT_DEG, unit="deg", error=CliError)
    lim_mm = MAX_SKIN_OFFSET_M * 1e3
    check_range(args.x_mm, "--x-mm", -lim_mm, lim_mm, unit="mm", error=CliError)
    out: Path = args.out
    if out.is_dir():
        raise CliError(f"--out {out}: is a directory")
    if not cv2.haveImageWriter(str(out)):
        raise CliError(f"--out {out}: no image writer for {out.suffix or '(no extension)'!r}; "
                       "use .png")
    sim = UltrasoundSimulator(make_patient(vid), _probe(args.depth_cm))
    q = quat_multiply(quat_from_axis_angle([0, 1, 0], math.radians(args.tilt_deg)),
                      quat_from_axis_angle([1, 0, 0], math.radians(args.rock_deg)))
    img, lab = sim.render(q, np.array([args.x_mm / 1000.0, 0.0, 0.0]), force)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), img):
        raise CliError(f"--out {out}: could not be written")
    print(f"{out}: kidney fraction {kidney_fraction(lab):.3f}")
    return 0
