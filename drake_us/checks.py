"""Range checks for every value that enters the program, and one-line error messages.

Values enter from command lines, scenario files, data-set files, recorder logs, calibration files
and the network. Each of those entry points checks what it reads with the helpers below, against
the physical ranges defined here once (SI units), so a force read from a data set, a log, a
calibration file or a command line meets the same limit. docs/reliability.md lists them.

Every check returns the value (as ``float`` or a float array) or raises ``error`` — the caller's
own error class, ``InputError`` by default — with one line naming ``where`` the value came from,
the accepted range and the value. NaN fails every check (comparisons with NaN are false, so a
check written as ``not lo <= v <= hi`` cannot be switched off by passing NaN).

``describe_error`` turns a library or operating-system error (``PermissionError``,
``IsADirectoryError``, ``UnicodeDecodeError``, ...) into one line naming the file; the command
lines (``drake-us``, ``sims/run_scan.py``, ``sims/mock_hardware.py``) print it instead of a
traceback.

This module imports nothing of the project: every layer may use it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

# --------------------------------------------------------------------------- physical ranges

#: Largest force component (N) a probe's F/T reading may hold. Six-axis sensors sized for hand-held
#: probes saturate well below it (ATI Gamma SI-130-10: 130 N in x, y and 400 N in z); a larger
#: value is a corrupt reading or a unit error, never a contact.
MAX_SENSOR_FORCE_N = 1000.0
#: Largest torque component (N·m) of a probe F/T reading (ATI Gamma SI-130-10: 10 N·m).
MAX_SENSOR_TORQUE_NM = 100.0
#: Largest probe contact force (N) the ultrasound simulator renders: abdominal scanning uses
#: 2-30 N, the controller's force limit is 25 N.
MAX_PROBE_FORCE_N = 50.0
#: Largest probe tilt (degrees) about either probe axis: beyond it the face leaves the skin.
MAX_TILT_DEG = 90.0
#: Largest probe offset (m) along the skin from the scan site: half the simulated torso's length.
MAX_SKIN_OFFSET_M = 0.2
#: Largest recording / sensor / control rate (Hz) accepted anywhere.
MAX_RATE_HZ = 100_000.0
#: Smallest plant time step (s): below it a simulated second costs hours (1e-300 never ends).
MIN_TIME_STEP_S = 1e-4
#: Longest scan phase (s) of one closed-loop run (an hour; the protocol's demos last 40-80 s).
MAX_SCAN_DURATION_S = 3600.0
#: Largest simulator target realtime rate of a run (0 means as fast as possible).
MAX_REALTIME_RATE = 1000.0
#: Gravity magnitude (m/s²) at the Earth's surface: 9.78 (equator) to 9.83 (poles).
GRAVITY_RANGE_MPS2 = (9.7, 9.9)
#: Probe (with holder) mass below the F/T sensor (kg).
MAX_PROBE_MASS_KG = 5.0
#: Probe centre of mass distance from the sensor origin (m).
MAX_COM_DISTANCE_M = 0.5
#: Largest accepted condition number of the F/T calibration's least-squares problem: above it
#: the poses do not determine bias, mass and centre of mass (collinear poses give ~1e17; the
#: recommended ±45° poses 20, ±10° tilts 100).
MAX_CALIBRATION_CONDITION = 1e3
#: Largest accepted residual RMS of an F/T calibration fit (N, N·m): a larger one means the
#: probe touched something or the samples are not static.
MAX_CALIBRATION_RESIDUAL_FORCE_N = 5.0
MAX_CALIBRATION_RESIDUAL_TORQUE_NM = 0.5


class InputError(ValueError):
    """A value outside its accepted range; the message is one line naming what and where."""


def _fmt(x: float) -> str:
    return f"{x:g}"


def _range_text(lo: float, hi: float, lo_open: bool, hi_open: bool, unit: str) -> str:
    u = f" {unit}" if unit else ""
    if math.isinf(hi) and not math.isinf(lo):
        return f"{'>' if lo_open else '>='} {_fmt(lo)}{u}"
    if math.isinf(lo) and not math.isinf(hi):
        return f"{'<' if hi_open else '<='} {_fmt(hi)}{u}"
    if math.isinf(lo) and math.isinf(hi):
        return "finite"
    return f"in {'(' if lo_open else '['}{_fmt(lo)}, {_fmt(hi)}{')' if hi_open else ']'}{u}"


def check_range(
    value: object,
    where: str,
    lo: float = -math.inf,
    hi: float = math.inf,
    *,
    unit: str = "",
    lo_open: bool = False,
    hi_open: bool = False,
    allow_inf: bool = False,
    error: type[Exception] = InputError,
) -> float:
    """``value`` as a float if it is a real number in the range, else ``error`` naming ``where``.

    ``allow_inf`` lets ``+inf`` through when ``hi`` is infinite (e.g. "run until interrupted").
    """
    want = _range_text(lo, hi, lo_open, hi_open, unit)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise error(f"{where} must be a number {want}, got {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not (allow_inf and v > 0 and math.isinf(hi))):
        kind = "a number" if allow_inf and math.isinf(hi) else "a finite number"
        raise error(f"{where} must be {kind} {want}, got {_fmt(v)}")
    ok_lo = v > lo if lo_open else v >= lo
    ok_hi = v < hi if hi_open else v <= hi
    if not (ok_lo and ok_hi):
        raise error(f"{where} must be {want}, got {_fmt(v)}")
    return v


def check_array(
    values: ArrayLike, where: str, max_abs: float | Sequence[float] = math.inf, *,
    names: Sequence[str] | None = None, unit: str | Sequence[str] = "", index_offset: int = 0,
    error: type[Exception] = InputError,
) -> NDArray[np.float64]:
    """A float array whose entries are finite and within ``±max_abs`` (per last-axis column if a
    sequence). The message names the first bad row (``where`` index i, plus ``index_offset`` when
    the array is a slice) and column (``names``)."""
    a = np.asarray(values, dtype=np.float64)
    lim = np.broadcast_to(np.asarray(max_abs, dtype=np.float64), a.shape[-1:] if a.ndim else ())
    bad = ~np.isfinite(a) | (np.abs(a) > lim)
    if not bad.any():
        return a
    idx = np.unravel_index(int(np.argmax(bad)), a.shape)
    v = float(a[idx])
    col = int(idx[-1]) if a.ndim else 0
    label = names[col] if names is not None and a.ndim else None
    units = unit if isinstance(unit, str) else unit[col]
    at = where
    if a.ndim > 1:
        at += (f", index {int(idx[0]) + index_offset}" if a.ndim == 2
               else f", index {tuple(int(i) for i in idx[:-1])}")
    if label:
        at += f", {label}"
    elif a.ndim == 1:
        at += f"[{col}]"
    if not math.isfinite(v):
        raise error(f"{at}: non-finite value {_fmt(v)}")
    m = float(lim[col]) if lim.ndim else float(lim)
    raise error(f"{at}: {_fmt(v)}{' ' + units if units else ''} is beyond the physical range "
                f"±{_fmt(m)}{' ' + units if units else ''}")


WRENCH_NAMES = ("fx", "fy", "fz", "tx", "ty", "tz")
WRENCH_UNITS = ("N", "N", "N", "N m", "N m", "N m")
WRENCH_LIMITS = (MAX_SENSOR_FORCE_N,) * 3 + (MAX_SENSOR_TORQUE_NM,) * 3


def check_wrench(values: ArrayLike, where: str, *, index_offset: int = 0,
                 error: type[Exception] = InputError) -> NDArray[np.float64]:
    """F/T readings ``(..., 6)`` (fx fy fz tx ty tz): finite and within the sensor ranges."""
    a = np.asarray(values, dtype=np.float64)
    if a.ndim == 0 or a.shape[-1] != 6:
        raise error(f"{where}: expected (..., 6) wrenches (fx fy fz tx ty tz), got {a.shape}")
    return check_array(a, where, WRENCH_LIMITS, names=WRENCH_NAMES, unit=WRENCH_UNITS,
                       index_offset=index_offset, error=error)


# --------------------------------------------------------------------------- one-line errors


def one_line(text: str) -> str:
    """``text`` with every run of whitespace (newlines included) replaced by one space."""
    return " ".join(str(text).split())


def describe_error(e: BaseException) -> str:
    """One line for a library or operating-system error, naming the file where it has one.

    ``PermissionError(13, 'Permission denied', 'out/x.h5')`` -> ``out/x.h5: permission denied``;
    ``UnicodeDecodeError`` -> ``not UTF-8 text (invalid start byte at byte 0)``; anything else ->
    its message on one line.
    """
    if isinstance(e, OSError) and e.strerror:
        what = e.strerror[0].lower() + e.strerror[1:]
        if e.filename is not None and e.filename2 is not None:
            return one_line(f"{e.filename} -> {e.filename2}: {what}")
        if e.filename is not None:
            return one_line(f"{e.filename}: {what}")
        return one_line(what)
    if isinstance(e, UnicodeDecodeError):
        return one_line(f"not {e.encoding.upper()} text ({e.reason} at byte {e.start})")
    text = one_line(str(e))
    return text or type(e).__name__


def is_project_error(e: BaseException) -> bool:
    """True for the project's own error classes (``DatasetError``, ``ScenarioError``, ...): value
    and runtime errors defined in ``drake_us``, whose messages are written for users."""
    if not isinstance(e, (ValueError, RuntimeError)):
        return False
    return any(c.__module__.split(".")[0] == "drake_us" for c in type(e).__mro__
               if c not in (ValueError, RuntimeError, Exception, BaseException, object))


#: What a command line turns into one line (with ``describe_error``) instead of a traceback.
USER_ERRORS: tuple[type[BaseException], ...] = (OSError, UnicodeError)


def user_error_message(e: BaseException) -> str | None:
    """The one-line message for an error a command line reports without a traceback (the
    project's own errors, OS errors, undecodable text), or None for anything else (a bug)."""
    if is_project_error(e) or isinstance(e, USER_ERRORS):
        return describe_error(e)
    return None
