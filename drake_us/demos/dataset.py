"""The demonstration data set: one HDF5 file, one group per demonstration.

See docs/dataset.md.

Layout::

    /                        attrs: format="drake_us.demos", version=1
    /v13_d2/                 attrs: volunteer=13, demo=2, rate_hz=10.0, source="synthetic"
        images   uint8   [T,224,224]  chunked (1,224,224), gzip
        quat     float64 [T,4]        q_SP (w, x, y, z), relative to the vertical start pose
        wrench   float64 [T,6]        (fx, fy, fz, tx, ty, tz) in the sensor frame T, N and N·m
        time     float64 [T]          seconds, strictly increasing
        truth/   optional, synthetic data only; every dataset has leading dimension T.
                 Learning never reads it (``DemoDataset.load(..., truth=False)`` is the default).

``DatasetWriter`` never leaves a half-written file at the target path: it writes to a temporary
file beside it and renames it over the target only when everything was written and closed. It
holds an exclusive lock of the target (``fcntl.flock`` on a sidecar ``.NAME.lock``) from before it
reads the existing file until after the rename, so concurrent appends are serialised instead of
one silently losing the other's demonstration; a SIGTERM unwinds it like an exception (no
temporary file stays).
``DemoDataset`` reads lazily and validates what it reads; every problem is a ``DatasetError`` whose
message names the file, the demonstration, the field and the index.
"""

from __future__ import annotations

import atexit
import fcntl
import glob
import hashlib
import os
import re
import shutil
import signal
import tempfile
import threading
import time
import weakref
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from drake_us.checks import MAX_RATE_HZ, check_range, check_wrench
from drake_us.cohort import NUM_VOLUNTEERS

FORMAT = "drake_us.demos"
VERSION = 1
IMAGE_SHAPE = (224, 224)
QUAT_TOL = 1e-3
FIELDS = ("images", "quat", "wrench", "time")

DemoKey = tuple[int, int]


class DatasetError(ValueError):
    """A data-set file or demonstration is malformed; the message says where."""


def group_name(volunteer: int, demo: int) -> str:
    """HDF5 group name of a demonstration: ``v13_d2``."""
    return f"v{volunteer:02d}_d{demo}"


def _where(path: str | os.PathLike | None, key: DemoKey | None, fld: str | None = None,
           index: int | None = None) -> str:
    parts = [str(path) if path is not None else "<memory>"]
    if key is not None:
        parts.append(f"demo {group_name(*key)}")
    if fld is not None:
        parts.append(f"field '{fld}'")
    if index is not None:
        parts.append(f"index {index}")
    return ", ".join(parts)


@dataclass
class Demo:
    """One demonstration, all arrays in memory.

    Attributes:
        volunteer: 1..24.
        demo: 1-based demonstration index for that volunteer.
        images: uint8 [T,224,224], row 0 at the probe face.
        quat: float64 [T,4], q_SP (w, x, y, z) relative to the vertical start pose.
        wrench: float64 [T,6], (fx, fy, fz, tx, ty, tz) in T, N and N·m.
        time: float64 [T], seconds, strictly increasing.
        rate_hz: nominal recording rate.
        source: where it came from ("synthetic", "import", ...).
        truth: optional ground truth for scoring (synthetic data), each array with leading dim T.
    """

    volunteer: int
    demo: int
    images: NDArray[np.uint8]
    quat: NDArray[np.float64]
    wrench: NDArray[np.float64]
    time: NDArray[np.float64]
    rate_hz: float = 10.0
    source: str = "synthetic"
    truth: dict[str, np.ndarray] | None = None
    attrs: dict[str, object] = field(default_factory=dict)

    @property
    def key(self) -> DemoKey:
        return (self.volunteer, self.demo)

    def __len__(self) -> int:
        return int(self.time.shape[0])

    def validate(self, path: str | os.PathLike | None = None) -> Demo:
        """Checks every field; returns self or raises DatasetError naming what and where."""
        key = (self.volunteer, self.demo)
        _check_key(self.volunteer, self.demo, _where(path, None))
        check_arrays(self.images, self.quat, self.wrench, self.time, path=path, key=key)
        check_rate(self.rate_hz, _where(path, key, "rate_hz"))
        for name, arr in (self.truth or {}).items():
            a = np.asarray(arr)
            if a.ndim == 0 or a.shape[0] != len(self.time):
                raise DatasetError(
                    f"{_where(path, key, 'truth/' + name)}: leading dimension {a.shape} "
                    f"does not match T={len(self.time)}"
                )
        return self


def check_rate(rate_hz: object, where: str) -> float:
    """A demonstration's nominal rate (Hz): finite, in (0, ``MAX_RATE_HZ``]."""
    return check_range(rate_hz, where, 0.0, MAX_RATE_HZ, unit="Hz", lo_open=True,
                       error=DatasetError)


def _check_key(volunteer: object, demo: object, where: str) -> None:
    if isinstance(volunteer, bool) or not isinstance(volunteer, (int, np.integer)):
        raise DatasetError(f"{where}: volunteer id {volunteer!r} is not an integer")
    if not 1 <= int(volunteer) <= NUM_VOLUNTEERS:
        raise DatasetError(f"{where}: volunteer id {volunteer} is outside 1..{NUM_VOLUNTEERS}")
    if isinstance(demo, bool) or not isinstance(demo, (int, np.integer)) or int(demo) < 1:
        raise DatasetError(f"{where}: demo index {demo!r} must be an integer >= 1")


def _first_bad(mask: np.ndarray) -> int:
    """Index along axis 0 of the first row where ``mask`` is True anywhere."""
    rows = mask.reshape(mask.shape[0], -1).any(axis=1)
    return int(np.argmax(rows))


def check_arrays(images: np.ndarray | None, quat: np.ndarray, wrench: np.ndarray, time: np.ndarray,
                 *, path: str | os.PathLike | None = None, key: DemoKey | None = None,
                 offset: int = 0) -> None:
    """Validates one demonstration's arrays (or a slice of them starting at frame ``offset``).

    ``images`` may be None when only the other fields were read.
    """
    images, quat, wrench, time = (None if images is None else np.asarray(images),
                                  np.asarray(quat), np.asarray(wrench), np.asarray(time))
    T = time.shape[0] if time.ndim >= 1 else -1
    specs = (
        ("images", images, (T, *IMAGE_SHAPE)),
        ("quat", quat, (T, 4)),
        ("wrench", wrench, (T, 6)),
        ("time", time, (T,)),
    )
    for name, arr, shape in specs:
        if arr is not None and arr.shape != shape:
            raise DatasetError(f"{_where(path, key, name)}: shape {arr.shape}, expected {shape}")
    if T < 1:
        raise DatasetError(f"{_where(path, key, 'time')}: demonstration has no frames")
    if images is not None and images.dtype != np.uint8:
        raise DatasetError(f"{_where(path, key, 'images')}: dtype {images.dtype}, expected uint8")
    for name, arr in (("quat", quat), ("wrench", wrench)):
        if not np.issubdtype(arr.dtype, np.floating):
            raise DatasetError(f"{_where(path, key, name)}: dtype {arr.dtype}, expected float")
    if time.dtype != np.float64:
        raise DatasetError(f"{_where(path, key, 'time')}: dtype {time.dtype}, expected float64")
    for name, arr in (("quat", quat), ("wrench", wrench), ("time", time)):
        bad = ~np.isfinite(arr)
        if bad.any():
            i = _first_bad(bad)
            raise DatasetError(
                f"{_where(path, key, name, offset + i)}: non-finite value {arr[i]!r}"
            )
    check_wrench(wrench, _where(path, key, "wrench"), index_offset=offset, error=DatasetError)
    norm_err = np.abs(np.linalg.norm(quat, axis=1) - 1.0)
    if (norm_err > QUAT_TOL).any():
        i = int(np.argmax(norm_err > QUAT_TOL))
        raise DatasetError(
            f"{_where(path, key, 'quat', offset + i)}: not a unit quaternion "
            f"(norm {np.linalg.norm(quat[i]):.6f}, tolerance {QUAT_TOL})"
        )
    if T > 1:
        dt = np.diff(time)
        if (dt <= 0).any():
            i = int(np.argmax(dt <= 0)) + 1
            raise DatasetError(
                f"{_where(path, key, 'time', offset + i)}: time {time[i]!r} does not increase "
                f"(previous {time[i - 1]!r})"
            )


# --------------------------------------------------------------------------- writing


#: How long (s) a writer waits for another process's writer of the same file to finish.
LOCK_TIMEOUT_S = 600.0
# ``tempfile.mkstemp`` names: prefix, 8 characters of this alphabet, suffix.
_TMP_CHARS = "[a-z0-9_]{8}"


def lock_path(path: str | os.PathLike) -> Path:
    """The sidecar lock file of a data-set path: ``dir/.NAME.lock`` (exists only while locked)."""
    p = Path(path)
    return p.with_name(f".{p.name}.lock")


class _TargetLock:
    """Exclusive ``fcntl.flock`` of ``lock_path(target)``, waiting up to ``timeout_s``.

    The lock file is removed on release (before unlocking); a waiter that then obtains the lock
    on the removed file notices that the path no longer names it and tries again, so two holders
    can never coexist."""

    def __init__(self, target: Path, timeout_s: float):
        self.path = lock_path(target)
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise DatasetError(f"{target}: cannot create the lock file {self.path}: "
                                   f"{e.strerror}") from None
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                if time.monotonic() >= deadline:
                    raise DatasetError(
                        f"{target}: another process is writing this file (lock {self.path} held "
                        f"for more than {timeout_s:g} s); try again when it has finished"
                    ) from None
                time.sleep(0.05)
                continue
            try:
                st, now = os.fstat(fd), os.stat(self.path)
                same = (st.st_dev, st.st_ino) == (now.st_dev, now.st_ino)
            except FileNotFoundError:
                same = False
            if same:
                self._fd: int | None = fd
                return
            os.close(fd)

    def release(self) -> None:
        if self._fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)
        finally:
            os.close(self._fd)  # closing the descriptor releases the lock
            self._fd = None


#: Writers not yet closed or aborted; a SIGTERM or the interpreter's exit aborts them.
_OPEN_WRITERS: weakref.WeakSet[DatasetWriter] = weakref.WeakSet()


def _abort_open_writers() -> None:
    for w in list(_OPEN_WRITERS):
        try:
            w.abort()
        except Exception:  # noqa: BLE001 - best effort on the way out
            pass


def _raise_on_sigterm(signum, _frame) -> None:
    # Abort first: a writer used without ``with`` has no ``__exit__`` to do it.
    _abort_open_writers()
    raise SystemExit(128 + signum)


atexit.register(_abort_open_writers)


class DatasetWriter:
    """Writes demonstrations to an HDF5 file atomically.

    ``mode="w"`` creates a new file (an existing target needs ``overwrite=True``); ``mode="a"``
    appends to a copy of an existing file. Either way the target path is only replaced, by an
    atomic rename, when ``close()`` succeeds; on an exception inside ``with`` the temporary file is
    removed and the target is left exactly as it was.

    The writer holds an exclusive lock of the target for its whole life: a second writer of the
    same path (another process appending) waits for it, up to ``lock_timeout_s``, then fails
    with a ``DatasetError``; so two appends both land in the file. Holding the lock, it removes
    temporary files that dead writers of this target left (killed with SIGKILL). While it is open
    in the main thread, SIGTERM (if not otherwise handled) raises ``SystemExit`` so the temporary
    file is removed.

        with DatasetWriter("data/benchmark.h5") as w:
            w.add(demo)
    """

    def __init__(self, path: str | os.PathLike, mode: str = "w", overwrite: bool = False,
                 attrs: Mapping[str, object] | None = None, compression_level: int = 4,
                 lock_timeout_s: float = LOCK_TIMEOUT_S):
        import h5py

        self.path = Path(path)
        if mode not in ("w", "a"):
            raise ValueError(f"DatasetWriter mode must be 'w' or 'a', got {mode!r}")
        if self.path.is_dir():
            raise DatasetError(f"{self.path}: is a directory, not a data-set file")
        blocker = next((p for p in self.path.parents if p.exists() and not p.is_dir()), None)
        if blocker is not None:
            raise DatasetError(f"{self.path}: {blocker} is not a directory")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise DatasetError(f"{self.path}: cannot create the directory {self.path.parent}: "
                               f"{e.strerror}") from None
        if not os.access(self.path.parent, os.W_OK | os.X_OK):
            raise DatasetError(f"{self.path}: the directory {self.path.parent} is not writable")
        self._closed = True
        self._sigterm_previous = None
        self._lock = _TargetLock(self.path, lock_timeout_s)
        try:
            # Checked holding the lock: another writer may have changed the target meanwhile.
            if mode == "w" and self.path.exists() and not overwrite:
                raise DatasetError(f"{self.path}: exists; pass overwrite=True to replace it")
            if mode == "a" and self.path.exists():
                DemoDataset(self.path).close()  # refuse to append to a broken file
            self._remove_dead_temporaries()
            self._catch_sigterm()
            try:
                fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".tmp",
                                           dir=self.path.parent)
            except OSError as e:
                raise DatasetError(f"{self.path}: cannot write in {self.path.parent}: "
                                   f"{e.strerror}") from None
            os.close(fd)
            self._tmp = Path(tmp)
            self._level = compression_level
            try:
                if mode == "a" and self.path.exists():
                    shutil.copyfile(self.path, self._tmp)
                    self._h5 = h5py.File(self._tmp, "r+")
                else:
                    self._h5 = h5py.File(self._tmp, "w")
                    self._h5.attrs["format"] = FORMAT
                    self._h5.attrs["version"] = VERSION
                for k, v in (attrs or {}).items():
                    self._h5.attrs[k] = v
            except BaseException:
                self._tmp.unlink(missing_ok=True)
                raise
        except BaseException:
            self._release()
            raise
        self._closed = False
        _OPEN_WRITERS.add(self)

    def _remove_dead_temporaries(self) -> None:
        pattern = re.compile(rf"\.{re.escape(self.path.name)}\.{_TMP_CHARS}\.tmp")
        for p in self.path.parent.glob(f".{glob.escape(self.path.name)}.*.tmp"):
            if pattern.fullmatch(p.name):
                p.unlink(missing_ok=True)

    def _catch_sigterm(self) -> None:
        if threading.current_thread() is not threading.main_thread():
            return
        if signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            signal.signal(signal.SIGTERM, _raise_on_sigterm)
            self._sigterm_previous = signal.SIG_DFL

    def _release(self) -> None:
        if self._sigterm_previous is not None:
            if signal.getsignal(signal.SIGTERM) is _raise_on_sigterm:
                signal.signal(signal.SIGTERM, self._sigterm_previous)
            self._sigterm_previous = None
        self._lock.release()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def keys(self) -> list[DemoKey]:
        return sorted(_parse_group_name(n) for n in self._h5.keys() if _is_demo_group(n))

    def add(self, demo: Demo) -> None:
        """Validates and writes one demonstration; DatasetError if invalid or already present."""
        demo.validate(self.path)
        name = group_name(demo.volunteer, demo.demo)
        if name in self._h5:
            raise DatasetError(f"{_where(self.path, demo.key)}: already in the file")
        g = self._h5.create_group(name)
        g.attrs["volunteer"] = int(demo.volunteer)
        g.attrs["demo"] = int(demo.demo)
        g.attrs["rate_hz"] = float(demo.rate_hz)
        g.attrs["source"] = str(demo.source)
        for k, v in demo.attrs.items():
            g.attrs[k] = v
        g.create_dataset("images", data=demo.images, chunks=(1, *IMAGE_SHAPE), track_times=False,
                         compression="gzip", compression_opts=self._level, shuffle=False)
        # track_times=False: identical content gives identical bytes (stable data-set hashes).
        for name in ("quat", "wrench", "time"):
            g.create_dataset(name, data=np.asarray(getattr(demo, name), dtype=np.float64),
                             track_times=False)
        if demo.truth:
            t = g.create_group("truth")
            for k, v in demo.truth.items():
                t.create_dataset(k, data=np.asarray(v), compression="gzip", track_times=False)

    def close(self) -> Path:
        """Flushes, closes and renames the temporary file over the target. Returns the path."""
        if self._closed:
            return self.path
        try:
            self._h5.flush()
            self._h5.close()
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(self._tmp, 0o666 & ~umask)  # mkstemp made it 0600; give it normal rights
            os.replace(self._tmp, self.path)
        except BaseException:
            self._tmp.unlink(missing_ok=True)
            raise
        finally:
            self._closed = True
            _OPEN_WRITERS.discard(self)
            self._release()
        return self.path

    def abort(self) -> None:
        """Discards everything written; the target path is untouched."""
        if self._closed:
            return
        try:
            self._h5.close()
        finally:
            self._tmp.unlink(missing_ok=True)
            self._closed = True
            _OPEN_WRITERS.discard(self)
            self._release()


def write_dataset(path: str | os.PathLike, demos: Iterable[Demo], overwrite: bool = False,
                  attrs: Mapping[str, object] | None = None) -> Path:
    """Writes all ``demos`` to a new file at ``path`` atomically."""
    with DatasetWriter(path, overwrite=overwrite, attrs=attrs) as w:
        for d in demos:
            w.add(d)
    return Path(path)


# --------------------------------------------------------------------------- reading


def _is_demo_group(name: str) -> bool:
    try:
        _parse_group_name(name)
        return True
    except ValueError:
        return False


def _parse_group_name(name: str) -> DemoKey:
    if not (name.startswith("v") and "_d" in name):
        raise ValueError(name)
    v, d = name[1:].split("_d", 1)
    return int(v), int(d)


class DemoDataset:
    """Lazy, validating reader of a demonstration file.

        with DemoDataset("data/benchmark.h5") as ds:
            for key in ds.keys():          # [(1, 1), (1, 2), ...]
                demo = ds.load(key)        # validated Demo, truth not read

    Opening checks the file is a readable HDF5 file of this format and that every demonstration
    group has its fields with consistent shapes and dtypes (cheap: metadata only). Values (finite,
    unit quaternions, increasing time) are checked when a demonstration is loaded, or for all of
    them by ``validate()``.
    """

    def __init__(self, path: str | os.PathLike):
        import h5py

        self.path = Path(path)
        if self.path.is_dir():
            raise DatasetError(f"{self.path}: is a directory, not a data-set file")
        if not self.path.is_file():
            raise DatasetError(f"{self.path}: no such data-set file")
        try:
            self._h5 = h5py.File(self.path, "r")
        except (OSError, ValueError) as e:
            raise DatasetError(
                f"{self.path}: not a readable HDF5 file (truncated or corrupted?): {e}"
            ) from None
        try:
            fmt = self._h5.attrs.get("format")
            if isinstance(fmt, bytes):
                fmt = fmt.decode()
            if fmt != FORMAT:
                raise DatasetError(f"{self.path}: attribute format={fmt!r}, expected {FORMAT!r}")
            ver = int(self._h5.attrs.get("version", -1))
            if ver != VERSION:
                raise DatasetError(
                    f"{self.path}: format version {ver}, this reader reads {VERSION}")
            self._keys: list[DemoKey] = []
            for name in self._h5.keys():
                if not _is_demo_group(name):
                    raise DatasetError(f"{self.path}: unexpected top-level entry {name!r}")
                key = _parse_group_name(name)
                self._check_group(key)
                self._keys.append(key)
            self._keys.sort()
        except BaseException:
            self._h5.close()
            raise

    # context manager / lifetime
    def __enter__(self) -> DemoDataset:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._h5.close()

    def __len__(self) -> int:
        return len(self._keys)

    def __contains__(self, key: object) -> bool:
        return key in self._keys

    def __iter__(self) -> Iterator[DemoKey]:
        return iter(self._keys)

    def keys(self) -> list[DemoKey]:
        return list(self._keys)

    @property
    def attrs(self) -> dict[str, object]:
        return dict(self._h5.attrs)

    def _group(self, key: DemoKey):
        if key not in self._keys:
            raise DatasetError(f"{_where(self.path, key)}: no such demonstration in the file")
        return self._h5[group_name(*key)]

    def _check_group(self, key: DemoKey) -> None:
        import h5py

        name = group_name(*key)
        obj = self._h5[name]
        if not isinstance(obj, h5py.Group):
            raise DatasetError(f"{_where(self.path, key)}: is not a group")
        _check_key(key[0], key[1], _where(self.path, key))
        for attr in ("volunteer", "demo", "rate_hz", "source"):
            if attr not in obj.attrs:
                raise DatasetError(f"{_where(self.path, key, attr)}: missing attribute")
        check_rate(obj.attrs["rate_hz"], _where(self.path, key, "rate_hz"))
        if (int(obj.attrs["volunteer"]), int(obj.attrs["demo"])) != key:
            raise DatasetError(
                f"{_where(self.path, key)}: attributes volunteer={obj.attrs['volunteer']} "
                f"demo={obj.attrs['demo']} disagree with the group name"
            )
        for fld in FIELDS:
            if fld not in obj:
                raise DatasetError(f"{_where(self.path, key, fld)}: missing field")
            if not isinstance(obj[fld], h5py.Dataset):
                raise DatasetError(f"{_where(self.path, key, fld)}: is not a dataset")
        T = obj["time"].shape[0] if obj["time"].ndim == 1 else -1
        expect = {"images": ((T, *IMAGE_SHAPE), np.uint8), "quat": ((T, 4), None),
                  "wrench": ((T, 6), None), "time": ((T,), np.float64)}
        for fld, (shape, dtype) in expect.items():
            ds = obj[fld]
            if ds.shape != shape:
                raise DatasetError(
                    f"{_where(self.path, key, fld)}: shape {ds.shape}, expected {shape}"
                )
            if dtype is not None and ds.dtype != dtype:
                raise DatasetError(f"{_where(self.path, key, fld)}: dtype {ds.dtype}, "
                                   f"expected {np.dtype(dtype)}")
            if dtype is None and not np.issubdtype(ds.dtype, np.floating):
                raise DatasetError(f"{_where(self.path, key, fld)}: dtype {ds.dtype}, "
                                   "expected float")

    def num_frames(self, key: DemoKey) -> int:
        return int(self._group(key)["time"].shape[0])

    def info(self, key: DemoKey) -> dict[str, object]:
        """Group attributes of one demonstration (volunteer, demo, rate_hz, source, ...)."""
        return {k: (v.decode() if isinstance(v, bytes) else v)
                for k, v in self._group(key).attrs.items()}

    def _read(self, key: DemoKey, fld: str, sl: slice = slice(None)) -> np.ndarray:
        try:
            return self._group(key)[fld][sl]
        except (OSError, RuntimeError, ValueError) as e:
            raise DatasetError(
                f"{_where(self.path, key, fld)}: cannot be read (corrupted?): {e}"
            ) from None

    def load(self, key: DemoKey, images: bool = True, truth: bool = False) -> Demo:
        """Reads and validates one demonstration. ``images=False`` skips the image array (an
        empty [T,224,224] placeholder is not built; ``Demo.images`` is then a zero-length array)."""
        g = self._group(key)
        quat = self._read(key, "quat").astype(np.float64)
        wrench = self._read(key, "wrench").astype(np.float64)
        time = self._read(key, "time")
        imgs = self._read(key, "images") if images else None
        check_arrays(imgs, quat, wrench, time, path=self.path, key=key)
        tr = None
        if truth and "truth" in g:
            tr = {}
            for k in g["truth"]:
                arr = self._read(key, f"truth/{k}")
                if arr.ndim == 0 or arr.shape[0] != len(time):
                    raise DatasetError(f"{_where(self.path, key, 'truth/' + k)}: leading "
                                       f"dimension {arr.shape} does not match T={len(time)}")
                tr[k] = arr
        info = self.info(key)
        extra = {k: v for k, v in info.items()
                 if k not in ("volunteer", "demo", "rate_hz", "source")}
        return Demo(
            volunteer=key[0], demo=key[1],
            images=imgs if imgs is not None else np.zeros((0, *IMAGE_SHAPE), np.uint8),
            quat=quat, wrench=wrench, time=time, rate_hz=float(info["rate_hz"]),
            source=str(info["source"]), truth=tr, attrs=extra,
        )

    def read_images(self, key: DemoKey, start: int = 0, stop: int | None = None
                    ) -> NDArray[np.uint8]:
        """Images ``[start:stop]`` of one demonstration, uint8 [n,224,224]."""
        return self._read(key, "images", slice(start, stop))

    def validate(self) -> None:
        """Loads and checks every demonstration (values included); DatasetError on the first bad."""
        for key in self._keys:
            self.load(key, images=True, truth=True)

    def load_arrays(self, keys: Iterable[DemoKey] | None = None, images: bool = True
                    ) -> dict[str, np.ndarray]:
        """Concatenates demonstrations frame-wise.

        Returns a dict with ``images`` uint8 [N,224,224] (if requested), ``quat`` [N,4],
        ``wrench`` [N,6], ``time`` [N], and ``volunteer``, ``demo``, ``frame`` int arrays [N]
        saying where each frame came from.
        """
        keys = self._keys if keys is None else list(keys)
        parts: dict[str, list[np.ndarray]] = {k: [] for k in
                                               ("quat", "wrench", "time", "volunteer", "demo",
                                                "frame")}
        if images:
            parts["images"] = []
        for key in keys:
            d = self.load(key, images=images)
            n = len(d)
            parts["quat"].append(d.quat)
            parts["wrench"].append(d.wrench)
            parts["time"].append(d.time)
            parts["volunteer"].append(np.full(n, key[0], np.int64))
            parts["demo"].append(np.full(n, key[1], np.int64))
            parts["frame"].append(np.arange(n, dtype=np.int64))
            if images:
                parts["images"].append(d.images)
        out = {}
        for k, v in parts.items():
            if v:
                out[k] = np.concatenate(v)
            else:
                shape = {"images": (0, *IMAGE_SHAPE), "quat": (0, 4), "wrench": (0, 6)}
                out[k] = np.zeros(shape.get(k, (0,)), np.uint8 if k == "images" else np.float64)
        return out


def file_sha256(path: str | os.PathLike, chunk: int = 1 << 22) -> str:
    """Hex SHA-256 of a file's bytes (data-set identity for model metadata)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()
