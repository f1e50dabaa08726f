"""ATI Net F/T (and Ethernet Axia) UDP realtime protocol, "RDT": codec, stream parser, client, mock.

Protocol (ATI Net F/T / Ethernet Axia manuals, "UDP Interface Using RDT"), all fields big-endian:

- The host sends an 8-byte **request** to UDP port 49152 of the sensor::

      uint16 command_header = 0x1234
      uint16 command        (0x0000 stop, 0x0002 start high-speed realtime, 0x0003 start buffered,
                             0x0042 set software bias)
      uint32 sample_count   (0 = stream until told to stop)

- The sensor answers to the sender's address and port with 36-byte **records**::

      uint32 rdt_sequence   (1, 2, ... within one stream; restarts with each start request;
                             wraps from 2**32 - 1 to 0)
      uint32 ft_sequence    (the sensor's internal sample counter)
      uint32 status         (0 healthy; bit 31 set = an error condition)
      int32  Fx, Fy, Fz, Tx, Ty, Tz   (counts)

  Force in N is ``counts / counts_per_force`` and torque in N·m ``counts / counts_per_torque``; both
  factors come from the sensor's configuration (``cfgcpf``/``cfgcpt`` in its ``netftapi2.xml``,
  with the force/torque units configured as N and N·m). In buffered mode a datagram holds several
  records.

Everything that touches the network (``RdtStreamParser``, ``NetFtClient``, ``MockNetFtServer``)
rejects and counts malformed input and never raises on it. The frame and sign of the sensor's own
reading are mapped into the project's sensor frame T by a ``SensorMounting`` (see ``mounting``).
"""

from __future__ import annotations

import enum
import math
import platform
import socket
import struct
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from drake_us.hardware.mounting import SensorMounting, WrenchSample
from drake_us.hardware.network import local_address_towards

FloatArray = NDArray[np.float64]

RDT_HEADER = 0x1234
#: The sensor's default UDP port for RDT.
RDT_PORT = 49152
#: Bit 31 of the status word: the sensor reports an error condition (saturation, broken gauge, ...).
STATUS_ERROR_BIT = 0x80000000

_REQUEST = struct.Struct(">HHI")
_RECORD = struct.Struct(">III6i")
REQUEST_SIZE = _REQUEST.size  # 8
RECORD_SIZE = _RECORD.size  # 36
_SEQ_MOD = 1 << 32
_INT32_MAX = (1 << 31) - 1


class RdtCommand(enum.IntEnum):
    """RDT request commands."""

    STOP = 0x0000
    START_REALTIME = 0x0002
    START_BUFFERED = 0x0003
    SET_SOFTWARE_BIAS = 0x0042


class RdtPacketError(ValueError):
    """A datagram is not a valid RDT request/record. ``reason`` is a short counter name."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------- codec


@dataclass(frozen=True)
class RdtRequest:
    """An RDT request: ``command`` (an ``RdtCommand`` value), ``sample_count`` (0 = unlimited)."""

    command: int
    sample_count: int = 0


@dataclass(frozen=True)
class RdtRecord:
    """One RDT record: sequence numbers, status word and the six raw counts (Fx..Tz)."""

    rdt_sequence: int
    ft_sequence: int
    status: int
    counts: tuple[int, int, int, int, int, int]


def build_request(command: int, sample_count: int = 0) -> bytes:
    """The 8-byte request datagram. Raises ``ValueError`` on an unknown command or bad count."""
    try:
        cmd = RdtCommand(int(command))
    except ValueError:
        raise ValueError(
            f"RDT request: unknown command 0x{int(command):04x}; known: "
            + ", ".join(f"0x{c.value:04x} {c.name}" for c in RdtCommand)
        ) from None
    if not 0 <= int(sample_count) < _SEQ_MOD:
        raise ValueError(f"RDT request: sample_count {sample_count} outside uint32")
    return _REQUEST.pack(RDT_HEADER, cmd.value, int(sample_count))


def decode_request(data: bytes) -> RdtRequest:
    """Parses a request datagram; raises ``RdtPacketError`` (reason short/long/header/command)."""
    if len(data) < REQUEST_SIZE:
        raise RdtPacketError("short", f"RDT request: {len(data)} bytes, expected {REQUEST_SIZE}")
    if len(data) > REQUEST_SIZE:
        raise RdtPacketError("long", f"RDT request: {len(data)} bytes, expected {REQUEST_SIZE}")
    header, command, count = _REQUEST.unpack(data)
    if header != RDT_HEADER:
        raise RdtPacketError("header", f"RDT request: header 0x{header:04x}, expected 0x1234")
    if command not in RdtCommand._value2member_map_:
        raise RdtPacketError("command", f"RDT request: unknown command 0x{command:04x}")
    return RdtRequest(command, count)


def encode_record(record: RdtRecord) -> bytes:
    """The 36-byte record datagram (counts must fit int32: ``CountsScale.to_counts`` saturates)."""
    return _RECORD.pack(
        record.rdt_sequence % _SEQ_MOD,
        record.ft_sequence % _SEQ_MOD,
        record.status % _SEQ_MOD,
        *record.counts,
    )


def decode_records(data: bytes, max_records: int = 1) -> list[RdtRecord]:
    """Parses a datagram of ``k`` records, ``1 <= k <= max_records``; raises ``RdtPacketError``.

    An 8-byte datagram starting with 0x1234 (a request, e.g. our own echoed back) is reason
    ``format``; lengths that are not a multiple of 36 are ``short`` (below 36) or ``long``.
    """
    n = len(data)
    if n == REQUEST_SIZE and data[:2] == b"\x12\x34":
        raise RdtPacketError("format", "RDT record: got an 8-byte request, not a record")
    if n < RECORD_SIZE:
        raise RdtPacketError("short", f"RDT record: {n} bytes, expected {RECORD_SIZE}")
    if n % RECORD_SIZE or n // RECORD_SIZE > max_records:
        raise RdtPacketError(
            "long",
            f"RDT record: {n} bytes, expected {RECORD_SIZE} x (1..{max_records}) records",
        )
    out = []
    for off in range(0, n, RECORD_SIZE):
        seq, ftseq, status, *counts = _RECORD.unpack_from(data, off)
        out.append(RdtRecord(seq, ftseq, status, tuple(counts)))
    return out


@dataclass(frozen=True)
class CountsScale:
    """Counts-per-unit of the sensor's configuration: ``counts_per_force`` (1/N) and
    ``counts_per_torque`` (1/(N·m)). ATI Net F/T default for N / N·m units: 1,000,000 each."""

    counts_per_force: float = 1_000_000.0
    counts_per_torque: float = 1_000_000.0

    def __post_init__(self) -> None:
        for name in ("counts_per_force", "counts_per_torque"):
            v = float(getattr(self, name))
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"CountsScale.{name} must be a positive finite number, got {v}")

    @property
    def divisors(self) -> FloatArray:
        f, t = float(self.counts_per_force), float(self.counts_per_torque)
        return np.array([f, f, f, t, t, t])

    def to_wrench(self, counts: ArrayLike) -> FloatArray:
        """Counts ``(..., 6)`` to (fx, fy, fz, tx, ty, tz) in N and N·m (sensor's own frame)."""
        return np.asarray(counts, dtype=np.float64) / self.divisors

    def to_counts(self, wrench: ArrayLike) -> tuple[int, int, int, int, int, int]:
        """Wrench (6,) in N, N·m to int32 counts, rounded and saturated at the int32 range."""
        w = np.asarray(wrench, dtype=np.float64).reshape(6)
        c = np.clip(np.rint(np.nan_to_num(w) * self.divisors), -_INT32_MAX - 1, _INT32_MAX)
        return tuple(int(x) for x in c)  # type: ignore[return-value]


def parse_netft_config_xml(text: str) -> CountsScale:
    """``CountsScale`` from the sensor's ``netftapi2.xml`` (tags ``cfgcpf`` and ``cfgcpt``)."""
    import xml.etree.ElementTree as ET

    try:
        root = ET.fromstring(text)
    except ET.ParseError as e:
        raise ValueError(f"netftapi2.xml: not XML ({e})") from None
    vals = {}
    for tag in ("cfgcpf", "cfgcpt"):
        node = root.find(f".//{tag}")
        if node is None or node.text is None:
            raise ValueError(f"netftapi2.xml: missing <{tag}>")
        try:
            vals[tag] = float(node.text.strip())
        except ValueError:
            raise ValueError(f"netftapi2.xml: <{tag}> is not a number: {node.text!r}") from None
    return CountsScale(vals["cfgcpf"], vals["cfgcpt"])


# --------------------------------------------------------------------------- stream parser

_COUNTERS = (
    "accepted",  # records accepted
    "short",  # datagrams shorter than a record
    "long",  # datagrams longer than allowed / not a multiple of 36
    "format",  # a request (0x1234 header) where a record was expected
    "status_error",  # records with the status error bit set
    "gap",  # records rejected because sequence numbers were skipped before them
    "lost",  # total number of skipped sequence numbers
    "duplicate",  # records repeating the last accepted sequence number
    "out_of_order",  # records older than the last accepted one
    "restart",  # streams re-synchronised (after a start request or a sensor restart)
    "foreign",  # datagrams from an address other than the sensor's (client only)
    "socket_error",  # OSErrors from the socket (client only)
    "reconnect",  # start requests re-sent because the stream went quiet (client only)
)


@dataclass
class RdtCounters:
    """Running counts of accepted and rejected input, by reason (see ``_COUNTERS``)."""

    counts: dict[str, int] = field(default_factory=lambda: dict.fromkeys(_COUNTERS, 0))

    def __getattr__(self, name: str) -> int:
        counts = self.__dict__.get("counts", {})
        if name in counts:
            return counts[name]
        raise AttributeError(name)

    def add(self, name: str, n: int = 1) -> None:
        self.counts[name] = self.counts.get(name, 0) + n

    @property
    def rejected(self) -> int:
        return sum(
            self.counts[k]
            for k in ("short", "long", "format", "status_error", "gap", "duplicate", "out_of_order")
        )

    def as_dict(self) -> dict[str, int]:
        return dict(self.counts)


class RdtStreamParser:
    """Stateful RDT record validation: lengths, status and sequence numbers. Never raises.

    Sequence rules (modulo 2**32, so the wrap is handled): the next record must have
    ``rdt_sequence == last + 1``. A **duplicate** or an **out-of-order** (older) record is rejected
    and does not move the baseline. With ``reject_gaps`` (the default) a record after skipped
    numbers is rejected (``gap``, and ``lost`` counts the missing numbers) but becomes the new
    baseline, so the stream continues with the next record; a lossy link then costs one extra sample
    per gap instead of trusting a record whose origin is unclear. The first record after ``reset()``
    (called when a start request is sent) is accepted as the start of a stream; so is a record with
    ``rdt_sequence == 1`` behind the baseline (the sensor restarted its stream), and after
    ``resync_after`` consecutive older records the parser adopts the new numbering (the sensor
    rebooted mid-stream).
    """

    def __init__(
        self,
        *,
        max_records: int = 1,
        reject_gaps: bool = True,
        reject_status_mask: int = STATUS_ERROR_BIT,
        resync_after: int = 8,
    ):
        if max_records < 1:
            raise ValueError(f"RdtStreamParser: max_records must be >= 1, got {max_records}")
        self.max_records = int(max_records)
        self.reject_gaps = bool(reject_gaps)
        self.reject_status_mask = int(reject_status_mask)
        self.resync_after = int(resync_after)
        self.counters = RdtCounters()
        self._last: int | None = None
        self._behind = 0

    def reset(self) -> None:
        """Forget the sequence baseline (a new stream is expected)."""
        self._last = None
        self._behind = 0

    @property
    def last_sequence(self) -> int | None:
        return self._last

    def feed(self, data: bytes) -> list[RdtRecord]:
        """Validates one datagram; returns its accepted records (possibly none)."""
        try:
            records = decode_records(bytes(data), self.max_records)
        except RdtPacketError as e:
            self.counters.add(e.reason)
            return []
        except Exception:  # noqa: BLE001 - network input must never crash the caller
            self.counters.add("format")
            return []
        return [r for r in records if self._check(r)]

    def _check(self, r: RdtRecord) -> bool:
        c = self.counters
        if r.status & self.reject_status_mask:
            c.add("status_error")
            return False
        if self._last is None:
            if c.accepted or c.rejected:
                c.add("restart")
            self._accept(r)
            return True
        d = (r.rdt_sequence - self._last) % _SEQ_MOD
        if d == 1:
            self._accept(r)
            return True
        if d == 0:
            c.add("duplicate")
            return False
        if d < _SEQ_MOD // 2:  # ahead: numbers were skipped
            c.add("lost", d - 1)
            self._accept(r, count=False)
            if self.reject_gaps:
                c.add("gap")
                return False
            c.add("accepted")
            return True
        # behind the baseline
        self._behind += 1
        if r.rdt_sequence == 1 or self._behind >= self.resync_after:
            c.add("restart")
            self._accept(r)
            return True
        c.add("out_of_order")
        return False

    def _accept(self, r: RdtRecord, count: bool = True) -> None:
        self._last = r.rdt_sequence
        self._behind = 0
        if count:
            self.counters.add("accepted")


# --------------------------------------------------------------------------- client

# Python's socket module does not export SO_TIMESTAMPNS; 35 is its value on Linux x86-64/arm64.
_SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", None) or (
    35 if sys.platform.startswith("linux") and platform.machine() in ("x86_64", "aarch64") else None
)
_TS_STRUCT = struct.Struct("@qq")  # struct timespec on 64-bit Linux


def _enable_kernel_timestamps(sock: socket.socket) -> bool:
    """Asks the kernel to stamp each datagram with its arrival (wall) time; False if unsupported."""
    if _SO_TIMESTAMPNS is None:
        return False
    try:
        sock.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    except OSError:
        return False
    return True


def _receive(sock: socket.socket, kernel_ts: bool) -> tuple[bytes, tuple, float | None]:
    """(data, sender, arrival wall time or None) of one pending datagram; raises BlockingIOError."""
    if not kernel_ts:
        data, addr = sock.recvfrom(4096)
        return data, addr, None
    data, ancdata, _flags, addr = sock.recvmsg(4096, socket.CMSG_SPACE(_TS_STRUCT.size))
    for level, kind, payload in ancdata:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(payload) >= 16:
            sec, nsec = _TS_STRUCT.unpack_from(payload)
            return data, addr, sec + nsec * 1e-9
    return data, addr, None



class NetFtClient:
    """Non-blocking RDT client: start the stream, drain the socket, keep the newest record.

    ``poll()`` never blocks and never raises on network trouble. A reading older than
    ``stale_after_s`` (host monotonic time) is flagged stale; when no record has arrived for
    ``restart_after_s`` the start request is sent again (a sensor that was power-cycled or a cable
    that was re-plugged resumes streaming without operator action). Use as a context manager or
    call ``start()``/``close()``.

    Args:
      host, port: the sensor's address (RDT port 49152 by default).
      scale: counts-per-force/torque of the sensor's configuration.
      mounting: maps the sensor's own reading into the project's sensor frame T.
      local_address: (ip, port) to bind; port 0 picks a free one. The ip is the interface wired
        to the sensor; None (the default): the address of the interface the kernel routes to
        ``host``, port 0. The wildcard 0.0.0.0 is refused: the client never listens on every
        interface.
      clock: monotonic time source in seconds (injectable for tests).
    """

    def __init__(
        self,
        host: str,
        port: int = RDT_PORT,
        scale: CountsScale | None = None,
        *,
        mounting: SensorMounting | None = None,
        stale_after_s: float = 0.05,
        restart_after_s: float = 0.25,
        local_address: tuple[str, int] | None = None,
        parser: RdtStreamParser | None = None,
        clock: Callable[[], float] = time.monotonic,
        max_datagrams_per_poll: int = 100_000,
    ):
        if stale_after_s <= 0 or restart_after_s <= 0:
            raise ValueError("NetFtClient: stale_after_s and restart_after_s must be > 0")
        if local_address is not None and local_address[0] in ("", "0.0.0.0"):
            raise ValueError("NetFtClient: local_address must name one interface (the one wired "
                             f"to the sensor), not the wildcard {local_address[0]!r}")
        self.host = host
        self.port = int(port)
        self.scale = scale or CountsScale()
        self.mounting = mounting or SensorMounting()
        self.stale_after_s = float(stale_after_s)
        self.restart_after_s = float(restart_after_s)
        self.local_address = local_address
        self.parser = parser or RdtStreamParser()
        self.clock = clock
        self.max_datagrams_per_poll = int(max_datagrams_per_poll)
        self._sock: socket.socket | None = None
        self._kernel_ts = False
        self._peer_ip: str | None = None
        self._latest: WrenchSample | None = None
        self._last_request_time = -np.inf

    @property
    def counters(self) -> RdtCounters:
        return self.parser.counters

    @property
    def is_open(self) -> bool:
        return self._sock is not None

    def start(self) -> NetFtClient:
        """Opens the socket and sends the start-realtime request; ``OSError`` on a bad host,
        ``NetworkError`` when no interface routes to it."""
        if self._sock is None:
            self._peer_ip = socket.gethostbyname(self.host)
            if self.local_address is None:
                self.local_address = (local_address_towards(self._peer_ip, self.port), 0)
            sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            sock.setblocking(False)
            sock.bind(self.local_address)
            self._kernel_ts = _enable_kernel_timestamps(sock)
            self._sock = sock
        self._request(RdtCommand.START_REALTIME)
        return self

    def close(self) -> None:
        """Sends stop (best effort) and closes the socket."""
        if self._sock is not None:
            self._request(RdtCommand.STOP)
            self._sock.close()
            self._sock = None

    def __enter__(self) -> NetFtClient:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.close()

    def set_software_bias(self) -> None:
        """Asks the sensor to zero its current reading (sensor-side software bias)."""
        self._request(RdtCommand.SET_SOFTWARE_BIAS)

    def _request(self, command: RdtCommand) -> None:
        if self._sock is None:
            return
        if command in (RdtCommand.START_REALTIME, RdtCommand.START_BUFFERED):
            self.parser.reset()
            self._last_request_time = self.clock()
        try:
            self._sock.sendto(build_request(command), (self._peer_ip, self.port))
        except OSError:
            self.counters.add("socket_error")

    def poll(self, now: float | None = None) -> WrenchSample | None:
        """Drains pending datagrams; returns the newest sample (``stale`` set if it is old), or
        ``None`` before the first record. Re-sends the start request when the stream is quiet."""
        if self._sock is None:
            return None
        newest: RdtRecord | None = None
        newest_wall: float | None = None
        for _ in range(self.max_datagrams_per_poll):
            try:
                data, addr, wall = _receive(self._sock, self._kernel_ts)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:
                self.counters.add("socket_error")
                break
            if addr[0] != self._peer_ip or addr[1] != self.port:
                self.counters.add("foreign")
                continue
            accepted = self.parser.feed(data)
            if accepted:
                newest, newest_wall = accepted[-1], wall
        t = self.clock() if now is None else float(now)
        if newest is not None:
            raw = self.scale.to_wrench(newest.counts)
            # Arrival time on the host clock: the kernel's receive stamp where available, so a
            # record that sat in the socket buffer is not mistaken for a fresh one.
            age = 0.0 if newest_wall is None else max(0.0, time.time() - newest_wall)
            self._latest = WrenchSample(
                wrench_T=self.mounting.to_T(raw),
                host_time=t - age,
                sequence=newest.rdt_sequence,
                status=newest.status,
                stale=False,
            )
        last_rx = self._latest.host_time if self._latest is not None else -np.inf
        if t - max(last_rx, self._last_request_time) > self.restart_after_s:
            self.counters.add("reconnect")
            self._request(RdtCommand.START_REALTIME)
        if self._latest is None:
            return None
        stale = (t - self._latest.host_time) > self.stale_after_s
        if stale != self._latest.stale:
            self._latest = self._latest.with_stale(stale)
        return self._latest


# --------------------------------------------------------------------------- mock sensor


@dataclass(frozen=True)
class NetworkFaults:
    """Faults of the link between the mock sensor and its client, per record, seeded.

    ``loss``: probability a record is dropped (its sequence number is still used: a gap);
    ``duplicate``: probability it is sent twice; ``reorder``: probability it is held back and
    sent after the next one. Probabilities in [0, 1].
    """

    loss: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "duplicate", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"NetworkFaults: {name} must be a probability in [0, 1], "
                                 f"got {v!r}")

    @property
    def any(self) -> bool:
        return self.loss > 0 or self.duplicate > 0 or self.reorder > 0


class MockNetFtServer:
    """A Net-F/T-compatible UDP server that streams wrenches from a callback (tests, mock hardware).

    It answers RDT requests on ``address`` exactly as the sensor does: start (0x0002/0x0003) streams
    records to the requester at ``rate_hz`` with ``rdt_sequence`` restarting at 1 (``sample_count``
    > 0 stops after that many), stop (0x0000) stops, set-bias (0x0042) makes the current reading
    the zero. Malformed requests are counted in ``bad_requests`` and ignored. ``wrench_fn(t)`` gives
    the wrench (N, N·m, the sensor's own frame) at ``t`` seconds since the server started;
    ``status_fn(t)`` the status word (default 0).

    Fault injection for tests: ``pause()``/``resume()`` (silent, as if unplugged; requests are
    ignored while paused), ``skip(n)`` (the next record jumps ``n`` sequence numbers) and
    ``send_raw(data)`` (an arbitrary datagram to the current client), ``stall(seconds)`` (silent
    for that long, then streaming again on its own, as a sensor that hangs), and ``network``
    (``NetworkFaults``: seeded record loss, duplicates and reordering on the link).
    """

    def __init__(
        self,
        wrench_fn: Callable[[float], ArrayLike],
        scale: CountsScale | None = None,
        *,
        host: str = "127.0.0.1",
        port: int = 0,
        rate_hz: float = 1000.0,
        status_fn: Callable[[float], int] | None = None,
        network: NetworkFaults | None = None,
    ):
        if not rate_hz > 0:
            raise ValueError(f"MockNetFtServer: rate_hz must be > 0, got {rate_hz}")
        self.wrench_fn = wrench_fn
        self.scale = scale or CountsScale()
        self.rate_hz = float(rate_hz)
        self.status_fn = status_fn
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind((host, int(port)))
        self._sock.settimeout(0.0)
        self._lock = threading.Lock()
        self._stop_event = threading.Event()
        self._thread: threading.Thread | None = None
        self._client: tuple[str, int] | None = None
        self._remaining = 0  # records left to send; -1 = unlimited
        self._seq = 0
        self._ft_seq = 0
        self._bias = np.zeros(6, dtype=np.int64)
        self._paused = False
        self._skip = 0
        self.t0 = time.monotonic()
        self.records_sent = 0
        #: The last 1000 valid requests received (oldest first).
        self.requests: deque[RdtRequest] = deque(maxlen=1000)
        self.bad_requests = 0
        self.callback_errors = 0
        self.network = network or NetworkFaults()
        self._net_rng = np.random.default_rng(self.network.seed)
        self._held: bytes | None = None
        self._stall_until = -math.inf
        #: What the link did: records dropped, duplicated, reordered.
        self.network_counts = {"lost": 0, "duplicated": 0, "reordered": 0}

    @property
    def address(self) -> tuple[str, int]:
        return self._sock.getsockname()

    def start(self) -> MockNetFtServer:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="MockNetFtServer", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop_event.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        self._sock.close()

    def __enter__(self) -> MockNetFtServer:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def pause(self, forget_client: bool = False) -> None:
        """Goes silent. ``forget_client`` also ends the stream (a power cycle): streaming resumes
        only after a new start request."""
        with self._lock:
            self._paused = True
            if forget_client:
                self._client, self._remaining = None, 0

    def resume(self) -> None:
        with self._lock:
            self._paused = False

    def stall(self, seconds: float) -> None:
        """Sends nothing for ``seconds`` (s), then streams on by itself (a hung sensor)."""
        if not (math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"MockNetFtServer.stall: seconds must be >= 0, got {seconds}")
        with self._lock:
            self._stall_until = time.monotonic() + float(seconds)

    def skip(self, n: int) -> None:
        with self._lock:
            self._skip += int(n)

    def send_raw(self, data: bytes) -> None:
        with self._lock:
            client = self._client
        if client is not None:
            self._sock.sendto(data, client)

    @property
    def streaming(self) -> bool:
        with self._lock:
            return self._client is not None and self._remaining != 0

    def _handle(self, data: bytes, addr: tuple[str, int], t: float) -> None:
        try:
            req = decode_request(data)
        except RdtPacketError:
            self.bad_requests += 1
            return
        self.requests.append(req)
        with self._lock:
            if req.command in (RdtCommand.START_REALTIME, RdtCommand.START_BUFFERED):
                self._client = addr
                self._remaining = req.sample_count if req.sample_count else -1
                self._seq = 0
            elif req.command == RdtCommand.STOP:
                self._remaining = 0
            elif req.command == RdtCommand.SET_SOFTWARE_BIAS:
                try:
                    reading = self.wrench_fn(t)
                except Exception:  # noqa: BLE001 - a failing callback must not kill the server
                    self.callback_errors += 1
                    return
                self._bias = np.asarray(self.scale.to_counts(reading), dtype=np.int64)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        next_send = time.monotonic()
        while not self._stop_event.is_set():
            now = time.monotonic()
            t = now - self.t0
            while True:  # drain requests
                try:
                    data, addr = self._sock.recvfrom(4096)
                except (BlockingIOError, InterruptedError, TimeoutError):
                    break
                except OSError:
                    if self._stop_event.is_set():
                        return
                    break
                with self._lock:
                    paused = self._paused
                if not paused:
                    self._handle(data, addr, t)
            if now >= next_send:
                # The sensor samples internally whether or not anyone listens.
                self._ft_seq = (self._ft_seq + 1) % _SEQ_MOD
                self._send_record(t)
                next_send += period
                if next_send < now - 10 * period:  # fell far behind: don't burst
                    next_send = now + period
            self._stop_event.wait(max(0.0, min(next_send - time.monotonic(), 0.002)))

    def _send_record(self, t: float) -> None:
        with self._lock:
            if self._paused or self._client is None or self._remaining == 0:
                return
            if time.monotonic() < self._stall_until:
                return
            self._seq = (self._seq + 1 + self._skip) % _SEQ_MOD
            self._skip = 0
            if self._remaining > 0:
                self._remaining -= 1
            client, seq, bias = self._client, self._seq, self._bias
        try:
            counts = np.asarray(self.scale.to_counts(self.wrench_fn(t)), dtype=np.int64) - bias
            counts = np.clip(counts, -_INT32_MAX - 1, _INT32_MAX)
            status = int(self.status_fn(t)) if self.status_fn else 0
            record = RdtRecord(seq, self._ft_seq, status, tuple(int(c) for c in counts))
            packet = encode_record(record)
            for datagram in self._through_link(packet):
                self._sock.sendto(datagram, client)
            self.records_sent += 1
        except OSError:
            pass
        except Exception:  # noqa: BLE001 - a failing callback must not kill the server thread
            self.callback_errors += 1

    def _through_link(self, packet: bytes) -> list[bytes]:
        """The datagrams the link delivers for one record (``network``): none, one, two, or the
        one held back before it."""
        net = self.network
        if not net.any:
            return [packet]
        u = self._net_rng.random(3)
        if u[0] < net.loss:
            self.network_counts["lost"] += 1
            return []
        out = [packet, packet] if u[1] < net.duplicate else [packet]
        if len(out) == 2:
            self.network_counts["duplicated"] += 1
        if self._held is not None:
            out.append(self._held)  # the one held back arrives after this one
            self._held = None
        elif u[2] < net.reorder:
            self.network_counts["reordered"] += 1
            self._held, out = out[0], out[1:]
        return out
