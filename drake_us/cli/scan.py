"""``drake-us scan``: the closed-loop scan (same options as ``sims/run_scan.py``)."""

from drake_us.cli import CliError
from drake_us.scan.run import ScanError, add_arguments, run_args


def register(subparsers) -> None:
    p = subparsers.add_parser("scan", help="closed-loop scan of one volunteer (sims/run_scan.py)")
    add_arguments(p)

    def func(args):
        try:
            return run_args(args)
        except ScanError as e:
            raise CliError(" ".join(str(e).split())) from None

    p.set_defaults(func=func)
