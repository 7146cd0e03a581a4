"""Real-time swarm: missed-deadline accounting (bridge/deadlines.py), the shared-process
real-time host (bridge/simulator_link/realtime_host.py) and ``quadsil up --vehicles 2 --realtime``'s
per-vehicle deadline report.

Nothing here asserts that no deadline was missed (that depends on the machine's load, and is
what ``quadsil bench swarm`` measures); the tests check that steps are paced on the wall
clock, accounted, and reported in a well-formed way.
"""

from __future__ import annotations

import json
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import psutil
import pytest
from autopilot_harness import stop_process
from worker_instances import allowed

from quadsil.autopilot.process import port_free
from quadsil.bridge.deadlines import (
    DeadlineMonitor,
    Histogram,
    _bin,
    _upper_edge_s,
    format_summary,
    quantile_s,
    summary,
    window,
)
from quadsil.bridge.simulator_link.hil_peer import (
    HilPeer,
    constant_policy,
)
from quadsil.bridge.simulator_link.hil_server import (
    ClockMode,
    HilConfig,
    HilServer,
)
from quadsil.bridge.simulator_link.realtime_host import RealtimeHost, run_autopilots
from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe

P = 0.004


def test_monitor_counts_late_and_unanswered_steps():
    m = DeadlineMonitor(P)
    t0 = 100.0
    m.sent(4000, t0)
    m.answered(4000, t0 + 0.001)  # on time
    m.sent(8000, t0 + P)
    m.answered(8000, t0 + P + 0.006)  # 2 ms after its deadline
    m.sent(12000, t0 + 2 * P)
    m.sent(16000, t0 + 3 * P)
    m.answered(16000, t0 + 3 * P + 0.002)  # completes 12000 too (late) and 16000 (on time)
    m.skipped(5)
    s = summary(m.to_json())
    assert (s["steps"], s["missed"], s["dropped"], s["unanswered"]) == (9, 7, 5, 0)
    assert s["late_max_ms"] == pytest.approx(2.0)
    assert 1.0 <= s["response_p50_ms"] <= 2.05
    for k in range(300):  # never answered: given up after MAX_PENDING steps, counted missed
        m.sent(20000 + 4000 * k, t0 + (4 + k) * P)
    s2 = summary(m.to_json())
    assert s2["unanswered"] == s2["missed"] - 7 == 300 - 250
    w = summary(window(m.to_json(), m.to_json()))
    assert w["steps"] == 0 and "no steps" in format_summary("v", w)


def test_histogram_keeps_the_bins_hit_in_ascending_order():
    h = Histogram()
    samples = [0.0031, 0.0002, 0.5, 0.0031, -1.0, 12.0, 0.0002, 0.0002]
    for x in samples:
        h.add(x)
    want: dict[int, int] = {}
    for x in samples:
        want[_bin(x)] = want.get(_bin(x), 0) + 1
    js = h.to_json()
    assert js["bins"] == {str(i): want[i] for i in sorted(want)}
    assert list(js["bins"]) == [str(i) for i in sorted(want)]
    assert js["n"] == len(samples) and js["max_s"] == 12.0
    assert quantile_s(js, 0.5) == pytest.approx(_upper_edge_s(_bin(0.0002)))
    assert quantile_s(js, 0.75) == pytest.approx(_upper_edge_s(_bin(0.0031)))


class _HostedAutopilot:
    """What :func:`run_autopilots` uses of an autopilot, over a real socket pair: a poll
    that reads the simulator's bytes as one HIL_SENSOR, an answer (``handle``) and the
    endpoint's poll (``after_answer``), each written to ``calls``."""

    def __init__(self, k: int, calls: list, stop: threading.Event) -> None:
        self.k, self.calls, self.stop = k, calls, stop
        self.sock, self.simulator = socket.socketpair()
        self.hil = self
        self.connected = True
        self.defer_after_answer = False
        self.after_answer_due = False

    def try_connect(self) -> None:
        pass

    def poll(self, _timeout_s: float) -> list:
        self.sock.recv(100)
        return [type("Sensor", (), {"mtype": "HIL_SENSOR"})()]

    def handle(self, _m) -> None:
        self.calls.append(("answer", self.k))
        self.after_answer_due = self.defer_after_answer

    def after_answer(self) -> None:
        self.after_answer_due = False
        self.calls.append(("endpoint", self.k))
        if sum(c[0] == "endpoint" for c in self.calls) == 2:
            self.stop.set()

    def _poll_endpoint(self) -> None:
        self.calls.append(("idle", self.k))


def test_autopilot_host_answers_every_waiting_step_before_any_endpoint():
    calls: list = []
    stop = threading.Event()
    aps = [_HostedAutopilot(k, calls, stop) for k in range(2)]
    try:
        for ap in aps:  # both steps' sensors wait before the host looks
            ap.simulator.send(b"sensors")
        th = threading.Thread(target=run_autopilots, args=(aps, stop), daemon=True)
        th.start()
        th.join(10.0)
        assert not th.is_alive()
    finally:
        for ap in aps:
            ap.sock.close()
            ap.simulator.close()
    assert calls == [("answer", 0), ("answer", 1), ("endpoint", 0), ("endpoint", 1)]


def _answering_peer(port: int) -> None:
    peer = HilPeer(port, constant_policy([0.0] * 4, False))
    try:
        peer.connect(timeout_s=10.0)
        peer.run_lean(max_answers=10**9, timeout_s=5.0)  # until the host closes the link
    except OSError:
        pass
    finally:
        peer.close()


def test_realtime_host_paces_two_vehicles_on_the_wall_clock():
    af = flight_airframe("iris")
    servers = [HilServer(FlightVehicle(FlightVehicleConfig(airframe=af, seed=i)),
                         HilConfig(port=0, mode=ClockMode.REALTIME, report_interval_s=0.2))
               for i in range(2)]  # fmt: skip
    reports: list[tuple[float, int, int]] = []  # (wall, server, steps reported)
    for k, s in enumerate(servers):
        s.bind()
        s.on_deadline_report = lambda st, k=k: reports.append((time.monotonic(), k, st["steps"]))
    host = RealtimeHost(servers)
    th = threading.Thread(target=host.run, daemon=True)
    peers = [threading.Thread(target=_answering_peer, args=(s.port,), daemon=True)
             for s in servers]  # fmt: skip
    t0 = time.monotonic()
    th.start()
    for p in peers:
        p.start()
    try:
        deadline = time.monotonic() + 30.0
        while min(s.stats.steps for s in servers) < 250 and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        host.stop()
        th.join(10)
        elapsed = time.monotonic() - t0
        for p in peers:
            p.join(10)
    assert not th.is_alive()
    assert min(s.stats.steps for s in servers) >= 250
    for s in servers:  # absolute deadlines: never ahead of the wall clock (a loaded machine
        assert s.stats.steps <= elapsed / P + 2  # may fall behind; the deadlines say so)
    for s in servers:
        st = s.deadlines.to_json()
        assert st["steps"] > 0 and 0 <= st["missed"] <= st["steps"]
        assert s.stats.answers > 0
    # every 0.2 s each, half an interval apart: never two reports in one step of the host
    for k in (0, 1):
        times = [w for w, j, _ in reports if j == k]
        assert len(times) >= 2
        assert all(0.15 < b - a < 0.3 for a, b in zip(times, times[1:]))
    gaps = [abs(a - b) for a, j, _ in reports for b, i, _ in reports if j == 0 and i == 1]
    assert min(gaps) > 0.04


def _free_first(n: int, start: int = 40) -> int:
    for first in range(start, 100 - n):
        if all(allowed(i) and port_free(4560 + i, socket.SOCK_STREAM)
               and port_free(18570 + i, socket.SOCK_DGRAM)
               and port_free(14580 + i, socket.SOCK_DGRAM) for i in range(first, first + n)):
            return first
    raise RuntimeError("no free instances")


LINE = re.compile(r"vehicle (\d+): (\d+) steps, (\d+) missed \(([\d.]+) %\), response p50 "
                  r"([\d.]+) / p99 ([\d.]+) / max ([\d.]+) ms")


def test_up_two_vehicles_realtime_reports_deadlines(tmp_path):
    first = _free_first(2)
    ddir = tmp_path / "deadlines"
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadsil", "up", "--vehicles", "2", "--realtime", "--no-zenoh",
         "--first-instance", str(first), "--report-interval", "2", "--deadline-dir", str(ddir),
         "--params-dir", str(tmp_path / "params")],
        cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    children: list[psutil.Process] = []
    try:
        files = [ddir / f"vehicle-{i}.json" for i in (first, first + 1)]
        deadline = time.monotonic() + 90.0
        while time.monotonic() < deadline and proc.poll() is None:
            stats = [json.loads(f.read_text()) if f.exists() else None for f in files]
            if all(s is not None and s["steps"] >= 500 for s in stats):
                break
            time.sleep(0.2)
        assert proc.poll() is None, "quadsil up stopped early"
        children = psutil.Process(proc.pid).children()
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=30)
    finally:
        stop_process(proc)
        _, alive = psutil.wait_procs(children, timeout=10.0)
        for p in alive:
            p.kill()
    assert not alive, f"quadsil up left processes behind: {alive}"
    assert "real time" in out
    final = out.split("deadlines since start", 1)[1]
    lines = {int(m.group(1)): m for m in LINE.finditer(final)}
    assert set(lines) == {first, first + 1}, final
    for i, f in zip((first, first + 1), files):
        st = json.loads(f.read_text())
        assert st["schema"] == "quadsil.deadlines/1" and st["period_s"] == pytest.approx(P)
        assert st["steps"] >= 500 and 0 <= st["missed"] <= st["steps"]
        assert st["response"]["n"] <= st["steps"]
        m = lines[i]
        assert int(m.group(2)) == st["steps"] and int(m.group(3)) == st["missed"]
        assert 0.0 <= float(m.group(4)) <= 100.0
        assert float(m.group(5)) <= float(m.group(6)) <= float(m.group(7)) + 0.05
    assert "deadlines over the last 2 s" in out  # the periodic report came at least once
