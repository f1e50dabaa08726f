"""argparse value types shared by the sub-commands."""

from __future__ import annotations

import argparse


def int_list(s: str) -> tuple[int, ...]:
    """``"1,5,13"`` -> (1, 5, 13); at least one value."""
    try:
        vals = tuple(int(x) for x in s.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated integers, got {s!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one value")
    return vals


def float_list(s: str) -> tuple[float, ...]:
    """``"1,2.5"`` -> (1.0, 2.5); at least one value."""
    try:
        vals = tuple(float(x) for x in s.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {s!r}") from None
    if not vals:
        raise argparse.ArgumentTypeError("expected at least one value")
    return vals
