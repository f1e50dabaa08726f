"""Network faults of the mock hardware (docs/reliability.md): Net F/T record loss, duplicates and
reordering on the link, a sensor stall, and the mock's command-line options for them."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from drake_us.hardware.netft import MockNetFtServer, NetFtClient, NetworkFaults

REPO = Path(__file__).resolve().parents[1]
MOCK = REPO / "sims" / "mock_hardware.py"
WRENCH = np.array([1.0, -2.0, 8.0, 0.1, 0.2, -0.3])


def _stream(client, seconds):
    """Polls for ``seconds`` (s); returns the samples' (stale, sequence) and the last sample."""
    seen, s = [], None
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        s = client.poll()
        if s is not None:
            seen.append((s.stale, s.sequence))
        time.sleep(0.002)
    return seen, s


def test_lossy_duplicating_reordering_link_is_counted_and_the_reading_stays_right():
    net = NetworkFaults(loss=0.1, duplicate=0.05, reorder=0.05, seed=3)
    with MockNetFtServer(lambda t: WRENCH, rate_hz=500, network=net) as srv:
        with NetFtClient(*srv.address, stale_after_s=2.0) as client:  # load-proof freshness
            _, s = _stream(client, 1.0)
            n = srv.network_counts
            c = client.counters
            assert srv.records_sent > 100
            assert 0.04 < n["lost"] / srv.records_sent < 0.2  # 10 % drawn
            assert n["duplicated"] > 0 and n["reordered"] > 0
            # The parser drops what it cannot trust and counts it: gaps (losses and the records
            # overtaken by a reordered one), duplicates, out-of-order records.
            assert c.lost >= n["lost"] and c.gap > 0
            assert c.duplicate > 0 and c.out_of_order > 0
            assert c.accepted > 0.6 * srv.records_sent
            assert s is not None and not s.stale
            np.testing.assert_allclose(s.wrench_T, WRENCH, atol=1e-5)


def test_a_stall_makes_the_reading_stale_and_it_recovers_by_itself():
    with MockNetFtServer(lambda t: WRENCH, rate_hz=500) as srv:
        client = NetFtClient(*srv.address, stale_after_s=0.05, restart_after_s=5.0).start()
        try:
            _stream(client, 0.3)
            srv.stall(0.2)
            seen, s = _stream(client, 0.8)
            assert any(stale for stale, _ in seen)  # went stale during the 200 ms stall
            assert s is not None and not s.stale   # and streams on by itself
            assert client.counters.reconnect == 0  # no restart request was needed
        finally:
            client.close()
    with pytest.raises(ValueError, match="probability"):
        NetworkFaults(loss=1.5)


@pytest.mark.parametrize("flag,message", [("--netft-loss=1.5", "--netft-loss"),
                                          ("--junk-lcm-every=0", "--junk-lcm-every")])
def test_mock_rejects_bad_network_fault_options(flag, message):
    r = subprocess.run([sys.executable, str(MOCK), flag], capture_output=True, text=True,
                       timeout=120, cwd=REPO)
    assert r.returncode == 2 and message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
