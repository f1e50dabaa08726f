"""``drake-us dataset``: inspect and check demonstration files (docs/dataset.md)."""

from __future__ import annotations

import argparse
from collections import defaultdict

import numpy as np

from drake_us.cli import CliError
from drake_us.cohort import CohortError, check_volunteer_id
from drake_us.demos.dataset import DatasetError, DemoDataset
from drake_us.demos.generate import START_PLACEMENTS, GenerationConfig, generate_dataset
from drake_us.demos.importer import RecordingError, import_recording, parse_crop
from drake_us.demos.plots import plot_demo


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset",
                       help="inspect, check, generate and import demonstration data sets")
    dsub = p.add_subparsers(dest="dataset_command", metavar="ACTION", required=True)

    info = dsub.add_parser("info", help="per-volunteer counts, durations and force ranges")
    info.add_argument("file", nargs="?", default="data/benchmark.h5")
    info.set_defaults(func=cmd_info)

    val = dsub.add_parser("validate", help="check every value of every demonstration")
    val.add_argument("file")
    val.set_defaults(func=cmd_validate)

    gen = dsub.add_parser("generate", help="simulate the benchmark data set (cached)")
    gen.add_argument("--out", default="data/benchmark.h5")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--volunteers", default="1-24", help="ids, e.g. 1-24 or 1,5,13")
    gen.add_argument("--demos", type=int, default=5, help="demonstrations per volunteer")
    gen.add_argument("--duration", type=float, default=None,
                     help="fixed demonstration length in s (default: the protocol's 40-80 s)")
    gen.add_argument("--placements", choices=START_PLACEMENTS, default="nominal",
                     help="where each demonstration starts: nominal (vertical on the scan site, "
                          "the paper's protocol; default) or random (a placement drawn like the "
                          "examination benchmark's: yaw +-60 deg, tilt/rock +-12 deg, contact "
                          "point within 20 mm)")
    gen.add_argument("--fan-centre-s", type=float, default=0.0,
                     help="s of the sonographer's fan-centring scan before it sweeps (fan +-12 "
                          "deg through the kidney, settle on its largest plane; the closed-loop "
                          "expert's is 5); default 0: none, the benchmark's sonographer")
    gen.add_argument("--workers", type=int, default=None, help="processes (default: 2)")
    gen.add_argument("--force", action="store_true",
                     help="regenerate even if cached, replacing an existing data set at --out "
                          "(a file that is not a data set is never replaced)")
    gen.set_defaults(func=cmd_generate)

    plot = dsub.add_parser("plot", help="PNG of one demonstration: traces and sample frames")
    plot.add_argument("file")
    plot.add_argument("--demo", default=None, help="volunteer,demo (default: the first)")
    plot.add_argument("--out", default=None, help="PNG path (default: next to the file)")
    plot.set_defaults(func=cmd_plot)

    imp = dsub.add_parser("import", help="append a real recording (screen video + text log)")
    imp.add_argument("--video", required=True, help="screen-capture video of the scanner")
    imp.add_argument("--log", required=True,
                     help="text log: mark time qw qx qy qz Fx Fy Fz Tx Ty Tz per line")
    imp.add_argument("--crop", required=True, help="image rectangle in the video: x,y,w,h (px)")
    imp.add_argument("--volunteer", required=True, type=int)
    imp.add_argument("--demo", required=True, type=int)
    imp.add_argument("--out", required=True, help="HDF5 file to append to (created if missing)")
    imp.add_argument("--offset", type=float, default=0.0,
                     help="video time (s) of the first log sample (default 0)")
    imp.add_argument("--rate", type=float, default=10.0, help="nominal log rate in Hz")
    imp.set_defaults(func=cmd_import)


def _open(path: str):

    try:
        return DemoDataset(path)
    except DatasetError as e:
        raise CliError(str(e)) from None


def summarize(ds) -> list[dict[str, float]]:
    """Per-volunteer rows: demos, frames, duration min/max (s), fz min/max (N), |f| max (N)."""
    acc: dict[int, dict[str, list[float]]] = defaultdict(lambda: defaultdict(list))
    for key in ds.keys():
        d = ds.load(key, images=False)
        a = acc[key[0]]
        a["frames"].append(len(d))
        a["duration"].append(float(d.time[-1] - d.time[0]) if len(d) > 1 else 0.0)
        a["fz"].extend([float(d.wrench[:, 2].min()), float(d.wrench[:, 2].max())])
        a["fnorm"].append(float(np.linalg.norm(d.wrench[:, :3], axis=1).max()))
    rows = []
    for v in sorted(acc):
        a = acc[v]
        rows.append({
            "volunteer": v, "demos": len(a["frames"]), "frames": int(sum(a["frames"])),
            "dur_min": min(a["duration"]), "dur_max": max(a["duration"]),
            "fz_min": min(a["fz"]), "fz_max": max(a["fz"]), "fnorm_max": max(a["fnorm"]),
        })
    return rows


def cmd_info(args: argparse.Namespace) -> int:

    with _open(args.file) as ds:
        try:
            rows = summarize(ds)
        except DatasetError as e:
            raise CliError(str(e)) from None
        src = {str(ds.info(k)["source"]) for k in ds.keys()}
    print(f"{args.file}: {len(rows)} volunteers, {sum(r['demos'] for r in rows)} demonstrations, "
          f"{sum(r['frames'] for r in rows)} frames; source: {', '.join(sorted(src)) or '-'}")
    print(f"{'vol':>3} {'demos':>5} {'frames':>7} {'dur [s]':>13} {'fz [N]':>15} "
          f"{'max|f| [N]':>10}")
    for r in rows:
        print(f"{r['volunteer']:>3} {r['demos']:>5} {r['frames']:>7} "
              f"{r['dur_min']:>6.1f}-{r['dur_max']:<6.1f} {r['fz_min']:>7.2f}-{r['fz_max']:<7.2f} "
              f"{r['fnorm_max']:>10.2f}")
    return 0


def cmd_validate(args: argparse.Namespace) -> int:

    with _open(args.file) as ds:
        try:
            ds.validate()
        except DatasetError as e:
            raise CliError(str(e)) from None
        n = sum(ds.num_frames(k) for k in ds.keys())
        print(f"{args.file}: OK, {len(ds)} demonstrations, {n} frames")
    return 0


def cmd_import(args: argparse.Namespace) -> int:

    try:
        check_volunteer_id(args.volunteer, "--volunteer")
        d = import_recording(args.video, args.log, parse_crop(args.crop), args.volunteer,
                             args.demo, args.out, offset_s=args.offset, rate_hz=args.rate,
                             progress=True)
    except (RecordingError, DatasetError, CohortError) as e:
        raise CliError(str(e)) from None
    print(f"{args.out}: appended volunteer {d.volunteer} demo {d.demo}: {len(d)} frames, "
          f"{d.time[-1]:.1f} s")
    return 0


def parse_ids(text: str) -> tuple[int, ...]:
    """'1-24' or '1,5,13' or '1-3,7' -> ids."""

    ids: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                a, b = (int(x) for x in part.split("-", 1))
                if b < a:
                    raise CliError(f"--volunteers {text!r}: range {part.strip()} is reversed "
                                   f"(write {b}-{a})")
                ids.extend(range(a, b + 1))
            else:
                ids.append(int(part))
        out = tuple(check_volunteer_id(i, "--volunteers") for i in ids)
    except ValueError as e:
        if isinstance(e, CohortError):
            raise CliError(str(e)) from None
        raise CliError(f"--volunteers {text!r}: expected ids like 1-24 or 1,5,13") from None
    if len(set(out)) != len(out):
        raise CliError(f"--volunteers {text!r}: names a volunteer twice")
    return out


def cmd_generate(args: argparse.Namespace) -> int:
    import time


    try:
        cfg = GenerationConfig(seed=args.seed, volunteers=parse_ids(args.volunteers),
                               demos=args.demos, duration_s=args.duration,
                               start_placements=args.placements,
                               fan_centre_s=args.fan_centre_s)
    except ValueError as e:
        raise CliError(str(e)) from None
    if args.workers is not None and args.workers < 1:
        raise CliError(f"--workers must be >= 1, got {args.workers}")
    t0 = time.perf_counter()
    path, generated = generate_dataset(args.out, cfg, workers=args.workers, force=args.force,
                                       progress=True)
    if not generated:
        print(f"{path}: up to date (same configuration); --force regenerates")
        return 0
    with _open(str(path)) as ds:
        n = sum(ds.num_frames(k) for k in ds.keys())
        print(f"{path}: {len(ds)} demonstrations, {n} frames in {time.perf_counter() - t0:.1f} s")
    return 0


def check_figure_path(out, flag: str) -> None:
    """A figure path matplotlib can write: a known extension, not a directory."""
    from matplotlib.backend_bases import FigureCanvasBase

    if out.is_dir():
        raise CliError(f"{flag} {out}: is a directory")
    kinds = FigureCanvasBase.get_supported_filetypes()
    ext = out.suffix.lower().lstrip(".")
    if ext not in kinds:
        raise CliError(f"{flag} {out}: unknown image type {out.suffix or '(no extension)'!r}; "
                       f"use one of {', '.join('.' + k for k in sorted(kinds))}")


def cmd_plot(args: argparse.Namespace) -> int:
    from pathlib import Path


    with _open(args.file) as ds:
        if args.demo:
            try:
                key = tuple(int(x) for x in args.demo.split(","))
            except ValueError:
                raise CliError(f"--demo {args.demo!r}: expected volunteer,demo") from None
        elif len(ds):
            key = ds.keys()[0]
        else:
            raise CliError(f"{args.file}: holds no demonstrations")
        if key not in ds:
            raise CliError(f"{args.file}: no demonstration {args.demo}")
        out = Path(args.out or Path(args.file).with_name(
            f"{Path(args.file).stem}_v{key[0]:02d}_d{key[1]}.png"))
        check_figure_path(out, "--out")
        plot_demo(ds.load(key, truth=True), out)
    print(f"wrote {out}")
    return 0
