"""``fip-bridge bench server`` end to end: a real server process, real UDP sensors from
another process, real WebSocket clients; the JSON carries the per-stage breakdown, and a
client that never reads (tiny receive window, positions subscribed) does not cost the other
client its frames. The latency numbers themselves are the benchmark's to report
(docs/benchmarks.md), not this test's to time."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from fip_bridge.server.profile import STAGES


@pytest.mark.slow
def test_bench_server_reports_stages_and_survives_a_stalled_client(ckpt):
    r = subprocess.run([sys.executable, "-m", "fip_bridge.cli", "bench", "server", "--json",
                        "--checkpoint", str(ckpt), "--runner", "fast", "--performers", "2",
                        "--max-performers", "0", "--seconds", "2", "--stalled-client",
                        "--stalled-rounds", "2"],
                       capture_output=True, text=True, timeout=240)
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout)
    (row,) = out["latency"]
    # (rates and latencies are loose: the machine is shared; the benchmark reports them)
    assert row["performers"] == 2 and row["frames"] > 60 and row["fps_per_performer"] > 15
    st = row["stages"]
    assert st["frames"] > 30 and set(STAGES) <= set(st)   # profiled frames: loose under load too
    assert st["model"]["median_ms"] > 0 and st["total"]["median_ms"] >= st["model"]["median_ms"]
    assert 0 < row["server_ms_median"] and 0 < row["e2e_ms_median"]
    # every datagram the sender sent is accounted for: 2 performers, one packet each a frame
    assert row["datagrams_sent"] >= 2 * 60 * 2 and row["datagrams_sent"] % 2 == 0
    if sys.platform.startswith("linux"):   # read from /proc/net/udp: none lost at this load
        assert row["kernel_dropped"] == 0
    (stall,) = out["stalled_client"]
    with_stalled = stall["with"]
    assert with_stalled["stalled_client"] is True
    # the reading client still gets its frames at the rate it got them alone
    assert with_stalled["fps_per_performer"] > 0.8 * row["fps_per_performer"]
    assert isinstance(stall["e2e_p99_delta_ms"], float) and len(stall["pairs"]) == 2
    # two pairs, each against its own baseline: the reported delta is their median
    assert stall["e2e_p99_delta_ms"] == round(sum(p["e2e_p99_delta_ms"] for p in stall["pairs"]) / 2, 3)
    assert out["targets"]["stalled_client_p99_delta_ms"] == 0.5


def test_a_server_that_drops_its_input_is_not_sustained():
    """Capacity counts a row only if the server kept up with its sensors: 60 fps from stale
    samples while the kernel drops datagrams is not 60 Hz."""
    from fip_bridge.server.bench import sustained_row
    row = {"fps_per_performer": 59.9, "datagrams_sent": 9600, "kernel_dropped": 0}
    assert sustained_row(row)
    assert sustained_row({**row, "kernel_dropped": 96})            # 1 %: kept up
    assert not sustained_row({**row, "kernel_dropped": 97})
    assert not sustained_row({**row, "fps_per_performer": 56.9})
    assert sustained_row({**row, "kernel_dropped": None})          # not Linux: fps alone
