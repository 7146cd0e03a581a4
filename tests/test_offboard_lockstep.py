"""The endpoint's offboard lockstep (autopilot/mavlink/offboard.py): the API link waits, bounded,
for the offboard client's answer to each ODOMETRY, and only when switched on.

The endpoint runs with real sockets; the flight core is the test double
``endpoint_harness.FakeCore``; the test thread polls the endpoint itself (a clock it sets),
and a real UDP client plays the offboard node.
"""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import pytest
from endpoint_harness import Client, FakeCore, pick_instance
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.params import ParamStore
from quadsil.autopilot.mavlink.endpoint import (
    MavlinkEndpoint,
    instance_ports,
)
from quadsil.bridge.mavlink.px4_enums import Px4Mode

M = mavlink2
STEP_USEC = 4000
WAIT_S = 0.4


@pytest.fixture
def rig(tmp_path):
    """(make(lockstep) -> (endpoint, core), client on the API link's remote port)."""
    instance = pick_instance()
    made: list[MavlinkEndpoint] = []
    local, remote = instance_ports(instance)["api"]
    client = Client(target=("127.0.0.1", local), bind_port=remote)

    def make(lockstep: bool) -> tuple[MavlinkEndpoint, FakeCore]:
        core = FakeCore(system_id=instance + 1)
        ep = MavlinkEndpoint(core, ParamStore(instance, tmp_path), instance,
                             offboard_lockstep=lockstep, lockstep_wait_s=WAIT_S)  # fmt: skip
        made.append(ep)
        ep.poll(0)
        ep.set_message_interval(ep.api, M.MAVLINK_MSG_ID_ODOMETRY, STEP_USEC)
        return ep, core

    try:
        yield make, client
    finally:
        client.close()
        for ep in made:
            ep.close()


def _setpoint(client: Client, time_boot_ms: int, sysid: int) -> None:
    client.mav.set_attitude_target_send(time_boot_ms, sysid, 1, 7, [1.0, 0.0, 0.0, 0.0],
                                        0.0, 0.0, 0.0, 0.5)  # fmt: skip


def _poll(ep: MavlinkEndpoint, core: FakeCore, t_usec: int) -> float:
    core.now_usec = t_usec
    t0 = time.monotonic()
    ep.poll(t_usec)
    return time.monotonic() - t0


def _odometry(client: Client, t_usec: int):
    return client.recv("ODOMETRY", lambda m: m.time_usec == t_usec, timeout=3.0)


def test_lockstep_waits_for_the_answer_and_gives_up_bounded(rig):
    make, client = rig
    ep, core = make(lockstep=True)
    sysid = ep.system_id
    t = 1_000_000
    _setpoint(client, 0, sysid)  # a streaming client: the lockstep becomes active
    assert _poll(ep, core, t) < WAIT_S / 2  # nothing awaited yet
    odo = _odometry(client, t)
    # answered before the next poll: no wait, the answer is applied in that poll
    _setpoint(client, odo.time_usec // 1000, sysid)
    assert _poll(ep, core, t + STEP_USEC) < WAIT_S / 2
    assert ep.lockstep_waits == 0 and core.offboard[-1][1] == t + STEP_USEC
    _odometry(client, t + STEP_USEC)
    # the answer comes late, a stale setpoint (the answer to an earlier sample) first: the
    # poll waits for the answer and applies only it (a late answer never steers a later step)
    n = len(core.offboard)
    timer = threading.Timer(0.15, _setpoint, (client, (t + STEP_USEC) // 1000, sysid))
    _setpoint(client, t // 1000, sysid)
    timer.start()
    try:
        dt = _poll(ep, core, t + 2 * STEP_USEC)
    finally:
        timer.join()
    assert 0.12 < dt < WAIT_S, dt
    assert ep.lockstep_waits == 1 and ep.lockstep_timeouts == 0
    assert len(core.offboard) == n + 1 and ep.lockstep_late == 1
    _odometry(client, t + 2 * STEP_USEC)
    # no answer: the wait ends after lockstep_wait_s, once; then no waits while quiet
    dt = _poll(ep, core, t + 3 * STEP_USEC)
    assert WAIT_S * 0.9 < dt < WAIT_S + 1.0, dt
    assert ep.lockstep_timeouts == 1
    for k in range(4, 30):
        assert _poll(ep, core, t + k * STEP_USEC) < WAIT_S / 2
    assert ep.lockstep_timeouts == 1
    # setpoints again: lockstep again
    odo = _odometry(client, t + 29 * STEP_USEC)
    _setpoint(client, odo.time_usec // 1000, sysid)
    assert _poll(ep, core, t + 30 * STEP_USEC) < WAIT_S / 2
    _odometry(client, t + 30 * STEP_USEC)
    dt = _poll(ep, core, t + 31 * STEP_USEC)  # unanswered again: waits again
    assert dt > WAIT_S * 0.9 and ep.lockstep_timeouts == 2


def test_stalled_clock_leaves_the_answer_for_the_next_step(rig):
    """A poll whose clock has not moved since the ODOMETRY went out (a slow simulator: the
    process loop polls the endpoint while no sensor data comes) leaves the answer, and the
    command sent before it, on the socket: the next step's poll applies both, as when the
    simulator is quick. A stall longer than lockstep_wait_s lapses and serves the link."""
    make, client = rig
    ep, core = make(lockstep=True)
    sysid = ep.system_id
    t = 4_000_000
    _setpoint(client, 0, sysid)
    _poll(ep, core, t)
    odo = _odometry(client, t)
    n = len(core.offboard)
    client.mav.command_long_send(sysid, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                 float(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION), 0, 0, 0, 0, 0, 0)
    _setpoint(client, odo.time_usec // 1000, sysid)
    for _ in range(3):  # stall polls: quick, nothing read
        assert _poll(ep, core, t) < WAIT_S / 2
    assert len(core.offboard) == n and ep.lockstep_timeouts == 0
    assert client.recv("AUTOPILOT_VERSION", timeout=0.2) is None
    assert _poll(ep, core, t + STEP_USEC) < WAIT_S / 2  # the next step: both dispatched
    assert len(core.offboard) == n + 1 and core.offboard[-1][1] == t + STEP_USEC
    assert client.recv("AUTOPILOT_VERSION", timeout=3.0) is not None
    assert ep.lockstep_waits == 0
    # a stall longer than lockstep_wait_s: one lapse, then the link is served again
    odo = _odometry(client, t + STEP_USEC)
    deadline = time.monotonic() + WAIT_S + 2.0
    while ep.lockstep_timeouts == 0 and time.monotonic() < deadline:
        _poll(ep, core, t + STEP_USEC)
    assert ep.lockstep_timeouts == 1
    _setpoint(client, odo.time_usec // 1000, sysid)
    end = time.monotonic() + 3.0
    while len(core.offboard) == n + 1 and time.monotonic() < end:
        _poll(ep, core, t + STEP_USEC)
    assert len(core.offboard) == n + 2


def test_lockstep_does_not_wait_when_armed_outside_offboard(rig):
    make, client = rig
    ep, core = make(lockstep=True)
    core.state = replace(core.state, armed=True, custom_mode=int(Px4Mode.AUTO_LAND))
    t = 2_000_000
    _setpoint(client, 0, ep.system_id)
    _poll(ep, core, t)
    _odometry(client, t)
    _setpoint(client, 0, ep.system_id)  # streaming, but not an answer
    assert _poll(ep, core, t + STEP_USEC) < WAIT_S / 2
    assert ep.lockstep_waits == 0
    # in OFFBOARD it does wait
    core.state = replace(core.state, custom_mode=int(Px4Mode.OFFBOARD))
    _poll(ep, core, t + 2 * STEP_USEC)
    _odometry(client, t + 2 * STEP_USEC)
    _setpoint(client, 0, ep.system_id)
    assert _poll(ep, core, t + 3 * STEP_USEC) > WAIT_S * 0.9
    assert ep.lockstep_timeouts == 1


def test_without_the_option_the_endpoint_never_waits(rig):
    make, client = rig
    ep, core = make(lockstep=False)
    t = 3_000_000
    for k in range(10):
        _setpoint(client, 0, ep.system_id)  # a streaming client that never answers
        assert _poll(ep, core, t + k * STEP_USEC) < WAIT_S / 2
    _odometry(client, t + 9 * STEP_USEC)
    assert ep.lockstep_waits == 0 and ep.lockstep_timeouts == 0


@pytest.mark.e2e
def test_node_that_dies_still_trips_the_offboard_loss_failsafe(tmp_path):
    """Vehicle + ``quadsil autopilot --offboard-lockstep`` as processes, the offboard node in
    this process: the node stops answering mid-mission; the autopilot gives up its wait once
    (bounded, logged) and the offboard-loss failsafe trips in autopilot time."""
    import subprocess
    import sys

    from autopilot_harness import free_instance  # this worker's instances

    from quadsil.autopilot.process import port_free
    from quadsil.bridge.offboard.offboard_node import NodeConfig, OffboardNode
    from quadsil.bridge.offboard.status import FlightStatus
    from quadsil.model.reference_layout import Mission

    i = free_instance(5)
    if i is None or not port_free(14540 + i, __import__("socket").SOCK_DGRAM):
        pytest.skip("no free vehicle instance")
    py = [sys.executable, "-m", "quadsil"]
    logs = {n: open(tmp_path / f"{n}.log", "w") for n in ("vehicle", "autopilot")}  # noqa: SIM115
    procs = [
        subprocess.Popen([*py, "vehicle", "--instance", str(i), "--no-log", "--lockstep"],
                         stdout=logs["vehicle"], stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL),
        subprocess.Popen([*py, "autopilot", "--instance", str(i), "--offboard-lockstep"],
                         stdout=logs["autopilot"], stderr=subprocess.STDOUT,
                         stdin=subprocess.DEVNULL),
    ]  # fmt: skip
    client = None
    try:
        node = OffboardNode(NodeConfig(mission=Mission.CIRCLE, instance=i, duration_s=10.0,
                                       connect_timeout_s=60.0),
                            abort_check=lambda: ("node stops" if node.mission_samples > 250
                                                 else None))  # fmt: skip
        result = node.fly()  # closes its socket when it returns: the node is gone
        assert result.status == FlightStatus.ABORTED, result
        assert result.samples > 250
        client = Client(target=("127.0.0.1", 14580 + i), bind_port=14540 + i)
        text = client.recv("STATUSTEXT", lambda m: "offboard signal lost" in m.text.lower(),
                           timeout=30.0)  # fmt: skip
        assert text is not None
        hb = client.recv("HEARTBEAT", lambda m: m.custom_mode != int(Px4Mode.OFFBOARD),
                         timeout=10.0)  # fmt: skip
        assert hb is not None
    finally:
        if client is not None:
            client.close()
        for p in procs:
            p.terminate()
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        for fh in logs.values():
            fh.close()
    log = (tmp_path / "autopilot.log").read_text()
    assert log.count("missed its answer") == 1, log
