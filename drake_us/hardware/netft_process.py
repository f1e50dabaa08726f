"""A Net-F/T-compatible mock server in its own process, fed with the newest wrench.

The in-process ``MockNetFtServer`` streams from a Python thread, which shares the interpreter
lock with whatever else the process runs: next to a simulation on a loaded machine its records
come in bursts with gaps of tens of milliseconds, which a real Net F/T (its own hardware) never
shows. ``ProcessNetFtServer`` runs the same ``MockNetFtServer`` in a child process (``spawn``)
and takes the wrench from shared memory, so its 1 kHz stream keeps time whatever the parent does.

Interface as ``MockNetFtServer`` where the mock station uses it: ``start()``, ``stop()``,
``pause()``, ``resume()``, ``stall(seconds)``, ``address``, the ``network`` faults of the link, plus
``update(wrench)`` (N, N·m, the sensor's own axes).
"""

from __future__ import annotations

import multiprocessing as mp
import time

import numpy as np

from drake_us.hardware.netft import CountsScale, MockNetFtServer, NetworkFaults


def _serve(scale, host, port, rate_hz, wrench, paused, stop, address_queue, network=None,
           stall=None) -> None:
    import os
    import signal


    # The parent owns this process's lifetime: a Ctrl-C or a TERM sent to the process group
    # must not kill it first; it ends on ``stop`` or when the parent is gone.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    parent = os.getppid()

    def current(t: float) -> np.ndarray:
        # Lock-free: a read torn between two updates mixes two consecutive samples, harmless
        # here, and no lock can be left held by a process that died.
        return np.array(wrench[:], dtype=np.float64)

    try:
        server = MockNetFtServer(current, CountsScale(*scale), host=host, port=port,
                                 rate_hz=rate_hz, network=network)
    except OSError as e:
        address_queue.put(("error", str(e)))
        return
    address_queue.put(("ok", server.address))
    server.start()
    is_paused = False
    while not stop.wait(0.005) and os.getppid() == parent:
        want = bool(paused.value)
        if want != is_paused:
            (server.pause if want else server.resume)()
            is_paused = want
        if stall is not None and stall.value > 0:
            server.stall(float(stall.value))
            stall.value = 0.0
    server.stop()


class ProcessNetFtServer:
    """``MockNetFtServer`` in a child process. Binds on construction (raises ``OSError`` like
    the in-process server when the port is taken); ``start`` is a no-op kept for the interface."""

    def __init__(self, scale=None, *, host: str = "127.0.0.1", port: int = 0,
                 rate_hz: float = 1000.0, timeout_s: float = 60.0,
                 network: NetworkFaults | None = None) -> None:

        scale = scale or CountsScale()
        ctx = mp.get_context("spawn")
        self._wrench = ctx.Array("d", 6, lock=False)
        self._paused = ctx.Value("b", 0, lock=False)
        self._stall = ctx.Value("d", 0.0, lock=False)
        self._stop = ctx.Event()
        q = ctx.Queue()
        self._proc = ctx.Process(
            target=_serve, name="ProcessNetFtServer", daemon=True,
            args=((scale.counts_per_force, scale.counts_per_torque), host, int(port),
                  float(rate_hz), self._wrench, self._paused, self._stop, q, network,
                  self._stall),
        )
        self._proc.start()
        end = time.monotonic() + timeout_s
        while True:
            try:
                status, value = q.get(timeout=0.5)
                break
            except Exception:  # queue.Empty
                if not self._proc.is_alive() or time.monotonic() > end:
                    self.stop()
                    raise OSError(f"ProcessNetFtServer: the server process did not start on "
                                  f"{host}:{port}") from None
        if status != "ok":
            self.stop()
            raise OSError(f"ProcessNetFtServer {host}:{port}: {value}")
        self._address = tuple(value)

    @property
    def address(self) -> tuple[str, int]:
        return self._address

    def update(self, wrench) -> None:
        self._wrench[:] = np.asarray(wrench, dtype=np.float64).reshape(6).tolist()

    def start(self) -> ProcessNetFtServer:
        return self

    def pause(self) -> None:
        self._paused.value = 1

    def resume(self) -> None:
        self._paused.value = 0

    def stall(self, seconds: float) -> None:
        """Silent for ``seconds`` (s), then streaming on by itself (``MockNetFtServer.stall``)."""
        self._stall.value = float(seconds)

    def stop(self) -> None:
        self._stop.set()
        if self._proc.is_alive():
            self._proc.join(timeout=3.0)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(timeout=3.0)
