#!/usr/bin/env python
"""Mock hardware: the simulated scan station as a separate process speaking the real protocols.

    .venv/bin/python sims/mock_hardware.py --scenario systems/hardware.yaml

Serves, on loopback, at the addresses of the scenario's ``hardware:`` section: the arm as Drake's
LCM iiwa driver (``lcmt_iiwa_command`` in, ``lcmt_iiwa_status`` out on ``udpm://…?ttl=0``), the
F/T sensor as an ATI Net F/T (RDT over UDP) and the scanner's video output as MJPEG over HTTP
(``drake_us.station.mock``). It runs the simulation at real time until ``--duration``
or SIGINT/SIGTERM. Fault injection: SIGUSR1 (or ``--pause-ft-after S``) silences the F/T
sensor, SIGUSR2 (or ``--pause-video-after S``) the video; ``--stop-arm-after S`` ends the process
(the arm status stops). Network faults (docs/reliability.md): ``--netft-loss``,
``--netft-duplicate``, ``--netft-reorder`` (probabilities per Net F/T record, seeded by the
scenario's ``random_seed``), ``--netft-stall-at S`` (the sensor hangs for ``--netft-stall-s``,
0.2 s), ``--video-stall-at S`` (the MJPEG stream stops for ``--video-stall-s``, 0.5 s),
``--junk-lcm-every S`` (malformed messages on the arm's status and command channels). The
scenario's patient faults (``faults:``) act on the simulated patient. Prints one
``mock_hardware: ready`` line when serving. Bad arguments print one line, exit code 2.
"""

from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from pathlib import Path

os.environ.setdefault("DRAKE_ALLOW_NETWORK", "lcm:meshcat")

from pydrake.lcm import DrakeLcm  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402

from drake_us.checks import check_range, user_error_message  # noqa: E402
from drake_us.hardware.config import load_calibration  # noqa: E402
from drake_us.hardware.gravity import FtCalibration  # noqa: E402
from drake_us.hardware.netft import NetworkFaults  # noqa: E402
from drake_us.station import load_scenario, seed_station_context  # noqa: E402
from drake_us.station.mock import BuildMockHardware, MockHardwareError  # noqa: E402


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mock_hardware.py", description=__doc__.split("\n")[0])
    p.add_argument("--scenario", default="hardware",
                   help="scenario YAML file or the name of a shipped one (default: hardware)")
    p.add_argument("--scenario_text", default="{}", help="YAML snippet merged over the scenario")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override one scenario field (repeatable)")
    p.add_argument("--calibration", default=None,
                   help="the mock sensor's bias and probe inertia (ft-calibrate JSON); default: "
                        "the scenario's hardware.ft.calibration_path")
    p.add_argument("--duration", type=float, default=math.inf,
                   help="simulated seconds to run, > 0 (default: until interrupted)")
    p.add_argument("--pause-ft-after", type=float, default=math.inf, metavar="S",
                   help="silence the Net F/T after S simulated seconds")
    p.add_argument("--pause-video-after", type=float, default=math.inf, metavar="S",
                   help="stop the video after S simulated seconds")
    p.add_argument("--stop-arm-after", type=float, default=math.inf, metavar="S",
                   help="stop the process (and the arm status) after S simulated seconds")
    p.add_argument("--netft-loss", type=float, default=0.0, metavar="P",
                   help="probability a Net F/T record is lost (e.g. 0.1)")
    p.add_argument("--netft-duplicate", type=float, default=0.0, metavar="P",
                   help="probability a Net F/T record is sent twice")
    p.add_argument("--netft-reorder", type=float, default=0.0, metavar="P",
                   help="probability a Net F/T record arrives after the next one")
    p.add_argument("--netft-stall-at", type=float, default=math.inf, metavar="S",
                   help="the Net F/T hangs at S simulated seconds for --netft-stall-s")
    p.add_argument("--netft-stall-s", type=float, default=0.2, metavar="D",
                   help="length of the Net F/T stall (0.2 s)")
    p.add_argument("--video-stall-at", type=float, default=math.inf, metavar="S",
                   help="the MJPEG stream stops at S simulated seconds for --video-stall-s")
    p.add_argument("--video-stall-s", type=float, default=0.5, metavar="D",
                   help="length of the video stall (0.5 s)")
    p.add_argument("--junk-lcm-every", type=float, default=math.inf, metavar="S",
                   help="publish malformed messages on the arm's LCM channels every S seconds")
    p.add_argument("--ft-in-process", action="store_true",
                   help="stream the Net F/T from a thread of this process, not a child process")
    p.add_argument("--quiet", action="store_true", help="no periodic status lines")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)

    prog = "mock_hardware.py"
    try:
        check_range(args.duration, "--duration", 0.0, unit="s", lo_open=True, allow_inf=True,
                    error=MockHardwareError)
        for flag in ("pause_ft_after", "pause_video_after", "stop_arm_after"):
            check_range(getattr(args, flag), f"--{flag.replace('_', '-')}", 0.0, unit="s",
                        allow_inf=True, error=MockHardwareError)
        scenario = load_scenario(args.scenario, scenario_text=args.scenario_text,
                                 overrides=args.overrides)
        if scenario.hardware is None:
            raise MockHardwareError(f"--scenario {args.scenario}: no 'hardware:' section")
        cal = (FtCalibration.load(args.calibration) if args.calibration
               else load_calibration(scenario.hardware.ft, Path.cwd()))
        scenario.meshcat.enabled = False
        for flag in ("netft_stall_s", "video_stall_s"):
            check_range(getattr(args, flag), f"--{flag.replace('_', '-')}", 0.0, unit="s",
                        error=MockHardwareError)
        for flag in ("netft_loss", "netft_duplicate", "netft_reorder"):
            check_range(getattr(args, flag), f"--{flag.replace('_', '-')}", 0.0, 1.0,
                        error=MockHardwareError)
        check_range(args.junk_lcm_every, "--junk-lcm-every", 0.0, unit="s", lo_open=True,
                    allow_inf=True, error=MockHardwareError)
        network = NetworkFaults(loss=args.netft_loss, duplicate=args.netft_duplicate,
                                reorder=args.netft_reorder, seed=scenario.random_seed)
        mock = BuildMockHardware(scenario, calibration=cal, ft_process=not args.ft_in_process,
                                 network=network)
    except Exception as e:
        msg = user_error_message(e)  # the project's, OS and decode errors: one line
        if msg is None:
            raise
        print(f"{prog}: error: {msg}", file=sys.stderr)
        return 2


    flags = {"stop": False, "pause_ft": False, "pause_video": False}

    def on_signal(signum, _frame) -> None:
        if signum == signal.SIGUSR1:
            flags["pause_ft"] = True
        elif signum == signal.SIGUSR2:
            flags["pause_video"] = True
        else:
            flags["stop"] = True

    for s in (signal.SIGINT, signal.SIGTERM, signal.SIGUSR1, signal.SIGUSR2):
        signal.signal(s, on_signal)
    try:
        sim = Simulator(mock.diagram)
        seed_station_context(mock.diagram, sim.get_mutable_context(), scenario.random_seed)
        sim.set_target_realtime_rate(1.0)
        sim.Initialize()
        mock.netft.start()
        mock.mjpeg.start()
        host, port = mock.netft.address
        print(f"mock_hardware: ready; arm LCM {mock.lcm_url} "
              f"({scenario.hardware.arm.command_channel} in, "
              f"{scenario.hardware.arm.status_channel} out), Net F/T udp://{host}:{port}, "
              f"video {mock.mjpeg.url}", flush=True)
        station = mock.station
        wall0, last = time.monotonic(), -math.inf
        t = 0.0
        end = min(args.duration, args.stop_arm_after)
        junk_bus = DrakeLcm(mock.lcm_url) if math.isfinite(args.junk_lcm_every) else None
        next_junk = args.junk_lcm_every
        video_resume = math.inf
        while not flags["stop"] and t < end:
            t = min(t + 0.05, end)
            sim.AdvanceTo(t)
            if t >= args.netft_stall_at and not flags.get("fs"):
                mock.netft.server.stall(args.netft_stall_s)
                flags["fs"] = True
                print(f"mock_hardware: t={t:.2f} s: F/T stalls for {args.netft_stall_s} s",
                      flush=True)
            if t >= args.video_stall_at and not flags.get("vs"):
                mock.mjpeg.server.pause()
                flags["vs"], video_resume = True, t + args.video_stall_s
                print(f"mock_hardware: t={t:.2f} s: video stalls for {args.video_stall_s} s",
                      flush=True)
            if t >= video_resume and not flags.get("vp"):
                mock.mjpeg.server.resume()
                video_resume = math.inf
            if junk_bus is not None and t >= next_junk:
                for channel in (scenario.hardware.arm.status_channel,
                                scenario.hardware.arm.command_channel):
                    junk_bus.Publish(channel=channel, buffer=b"\x01junk" * 3)
                next_junk += args.junk_lcm_every
            if (flags["pause_ft"] or t >= args.pause_ft_after) and not flags.get("fp"):
                mock.netft.server.pause()
                flags["fp"] = True
                print(f"mock_hardware: t={t:.2f} s: F/T paused", flush=True)
            if (flags["pause_video"] or t >= args.pause_video_after) and not flags.get("vp"):
                mock.mjpeg.server.pause()
                flags["vp"] = True
                print(f"mock_hardware: t={t:.2f} s: video paused", flush=True)
            wall = time.monotonic() - wall0
            if not args.quiet and wall - last >= 5.0:
                ctx = station.GetMyContextFromRoot(sim.get_context())
                fz = float(station.GetOutputPort("ft.wrench_T").Eval(ctx)[2])
                print(f"mock_hardware: t={t:.1f} s  wall {wall:.1f} s  fz {fz:.2f} N", flush=True)
                last = wall
    finally:
        mock.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
