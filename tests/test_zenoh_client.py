"""The client library: telemetry iterators (sync, asyncio) and fly() paced on telemetry time.

The "vehicle" here is a loop publishing telemetry on a simulated clock with a transport-only
mission handler (the offboard node is the real one; see test_zenoh_fly.py)."""

from __future__ import annotations

import asyncio
import threading
import time

import pytest
from zenoh_harness import wait_until

from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.client import (
    MissionError,
    Vehicle,
)
from quadsil.bridge.zenoh.mission_service import (
    MissionServer,
    MissionState,
)
from quadsil.bridge.zenoh.session import (
    free_tcp_port,
    loopback_endpoint,
    open_session,
)
from quadsil.bridge.zenoh.telemetry import TelemetryPublisher

STEP_S = 0.004


class ClockedHandler:
    """Runs a mission for its duration of simulated time, then completes (or fails)."""

    def __init__(self) -> None:
        self.t = 0.0
        self.state = MissionState.IDLE
        self.mission = None
        self.end_t = 0.0
        self.fail = False

    def start(self, name, params):
        if self.state is MissionState.RUNNING:
            raise ValueError("already running")
        self.state, self.mission = MissionState.RUNNING, name
        self.end_t = self.t + float(params.get("duration_s", 3.0))
        self.fail = bool(params.get("fail", False))

    def stop(self):
        self.state = MissionState.IDLE

    def status(self):
        return {"state": self.state, "mission": self.mission, "t": self.t}

    def external_reference(self, sample):
        pass

    def step(self, t):
        self.t = t
        if self.state is MissionState.RUNNING and t >= self.end_t:
            self.state = MissionState.FAILED if self.fail else MissionState.COMPLETED


@pytest.fixture
def sim():
    """A simulated vehicle 'v0' stepping at 250 Hz of simulated time, 20x real time."""
    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    handler = ClockedHandler()
    server = MissionServer(session, "v0", handler)
    pub = TelemetryPublisher(session, "v0", {"status": 10, "state": 50})
    stop = threading.Event()

    def loop():
        k, wall0 = 0, time.monotonic()
        while not stop.is_set():
            k += 1
            t = k * STEP_S
            handler.step(t)
            pub.publish(ts.Topic.STATE, t, lambda t=t: {"pos_enu_m": [0.0, 0.0, t]})
            pub.publish(ts.Topic.STATUS, t, lambda: {"armed": True, "mode": "OFFBOARD"})
            lag = wall0 + t / 20.0 - time.monotonic()
            if lag > 0:
                time.sleep(lag)

    th = threading.Thread(target=loop, daemon=True)
    th.start()
    try:
        yield endpoint, handler
    finally:
        stop.set()
        th.join(5.0)
        pub.close()
        server.close()
        session.close()


def test_sync_telemetry_iterator(sim):
    endpoint, _ = sim
    with Vehicle("v0", connect=endpoint) as v:
        msgs = list(v.telemetry("state", timeout_s=10.0, limit=25))
    ts_ = [m["t"] for m in msgs]
    assert len(msgs) == 25 and ts_ == sorted(ts_)
    assert all(m["schema"] == ts.SCHEMA_VERSION for m in msgs)
    assert all(m["pos_enu_m"][2] == m["t"] for m in msgs)
    with Vehicle("v0", connect=endpoint) as v, pytest.raises(TimeoutError):
        next(iter(v.telemetry("truth", timeout_s=0.3)))  # not published here


def test_async_telemetry_iterator_and_afly(sim):
    endpoint, _ = sim

    async def main():
        async with Vehicle("v0", connect=endpoint) as v:
            got = [m async for m in v.atelemetry(ts.Topic.STATUS, timeout_s=10.0, limit=5)]
            final = await v.afly("circle", duration_s=2.0)
            return got, final

    got, final = asyncio.run(main())
    assert [m["mode"] for m in got] == ["OFFBOARD"] * 5
    assert final["state"] == "completed" and final["mission"] == "circle"


def test_fly_waits_on_simulated_time(sim):
    endpoint, handler = sim
    with Vehicle("v0", connect=endpoint) as v:
        wait_until(lambda: handler.t > 0.1, 10.0, "the simulated clock")
        t_start = handler.t
        wall0 = time.monotonic()
        final = v.fly("eight", duration_s=4.0, poll_sim_s=0.2)
        wall = time.monotonic() - wall0
        assert final["state"] == "completed"
        # completed within one poll of the end, in simulated time
        assert t_start + 4.0 <= final["t"] <= t_start + 4.0 + 0.2 + 0.5
        assert wall < 4.0  # 20x real time: a wall-clock wait would take 4 s
        with pytest.raises(MissionError, match="failed"):
            v.fly("square", duration_s=1.0, fail=True)
        with pytest.raises(TimeoutError, match="simulated seconds"):
            v.fly("spiral", duration_s=100.0, timeout_sim_s=1.0)
