"""``quadsil bench wake`` (benchmarks/wake.py): the bounce measures a real exchange with a
forked process, every datagram answered, the answering side's work included in its CPU; the
work it times is the offboard node's (its answer is a SET_ATTITUDE_TARGET frame)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.benchmarks.wake import bounce, node_sample_work


def test_the_work_is_the_nodes_answer_to_the_sample():
    frame, work = node_sample_work()
    (msg,) = mavlink2.MAVLink(None).parse_buffer(work(frame))
    assert msg.get_type() == "SET_ATTITUDE_TARGET" and msg.time_boot_ms == 15_004
    assert 0.0 <= msg.thrust <= 1.0 and abs(sum(v * v for v in msg.q) - 1.0) < 1e-6


def test_bounce_counts_the_answering_sides_work():
    frame, _ = node_sample_work()
    spins = []

    def busy(data: bytes) -> bytes:  # about 300 us of CPU per answer
        n = 0
        for _ in range(20_000):
            n += 1
        spins.append(n)
        return data

    bare = bounce(frame, 200, None)
    loaded = bounce(frame, 200, busy)
    assert spins == []  # the work ran in the forked process, not here
    for figures in (bare, loaded):
        assert all(v > 0.0 for v in figures.values())
    assert loaded["woken_cpu_us"] > bare["woken_cpu_us"] + 100.0
    assert loaded["round_trip_us"] > bare["round_trip_us"] + 100.0


def test_the_command_writes_its_figures(tmp_path):
    out = tmp_path / "wake.json"
    subprocess.run([sys.executable, "-m", "quadsil", "bench", "wake", "--bounces", "300",
                    "--json", str(out)], check=True, capture_output=True, timeout=120,
                   env={**os.environ, "PYTHONUNBUFFERED": "1"})
    data = json.loads(out.read_text())
    assert data["bounces"] == 300
    assert data["work_hot_us"] > 0.0 and data["bare"]["round_trip_us"] > 0.0
    assert 0.0 < data["no_sleep_us"] < data["bare"]["round_trip_us"]
    assert data["woken_over_hot"] == data["work_woken_us"] / data["work_hot_us"]
