"""The ``drake-us`` command line.

Each module in this package that defines ``register(subparsers)`` adds one sub-command
(``dataset``, ``train``, ``evaluate``, ...); ``register`` adds an ``argparse`` sub-parser and sets
``func`` on it to a callable taking the parsed namespace and returning an exit code.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import signal
import sys
import threading

from drake_us.checks import describe_error, user_error_message


class CliError(Exception):
    """A user error: printed as one line on stderr, exit code 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="drake-us", description="Learned robotic ultrasound on Drake."
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        if hasattr(module, "register"):
            module.register(sub)
    return parser


def _on_sigterm(signum, _frame) -> None:
    # A TERM (kill, a batch scheduler, systemd) unwinds like an exception: every ``finally`` and
    # ``with`` runs, so atomic writers remove their temporary files and nothing is half-written.
    raise SystemExit(128 + signum)


def main(argv: list[str] | None = None) -> int:
    """Runs one command. Every user-facing failure is one line on stderr and exit code 2:
    ``CliError``, the project's own errors (``DatasetError``, ``ScenarioError``, ...), operating-
    system errors (``PermissionError``, ``IsADirectoryError``, ...) and undecodable text, through
    ``drake_us.checks.user_error_message`` -- this is the one place that does it. Anything else is
    a bug and keeps its traceback."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        return int(args.func(args) or 0)
    except CliError as e:
        print(f"drake-us {args.command}: error: {describe_error(e)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"drake-us {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as e:
        msg = user_error_message(e)
        if msg is None:
            raise
        print(f"drake-us {args.command}: error: {msg}", file=sys.stderr)
        return 2
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


if __name__ == "__main__":
    sys.exit(main())
