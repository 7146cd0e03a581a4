"""The embedded autopilot's participant port (``quadsil autopilot --participants``): a program
joins the lockstep with the vehicle's protocol (bridge/simulator_link/lockstep_participant.py)
and proves its answers with PING as it does with PX4; the autopilot holds its step for it.

The endpoint runs with real sockets; the flight core is the test double
``endpoint_harness.FakeCore``; the test thread polls the endpoint with a clock it sets, a
thread plays the participant: ODOMETRY in, SET_ATTITUDE_TARGET and PING out, ``answered`` on
the echo.
"""

from __future__ import annotations

import socket
import threading
import time

import pytest
from endpoint_harness import Client, FakeCore, pick_instance
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.params import ParamStore
from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint, instance_ports
from quadsil.autopilot.process import port_free
from quadsil.bridge.simulator_link.lockstep_participant import (
    LockstepParticipant,
    participant_port,
)

M = mavlink2
STEP_USEC = 4000
TIMEOUT_S = 0.3


class _Script:
    """A participant in release mode: each ODOMETRY is answered by a setpoint whose thrust
    encodes the sample (its time in ms / 1e5), then a PING; the echo makes it answered."""

    def __init__(self, instance: int, answer_until_usec: int) -> None:
        local, remote = instance_ports(instance)["api"]
        self.client = Client(target=("127.0.0.1", local), bind_port=remote)
        # samples every step (the embedded autopilot's ODOMETRY at 250 Hz): the fixed-period
        # rule, no "seen"
        self.part = LockstepParticipant(instance, "test script", timeout_s=TIMEOUT_S,
                                        release=True)
        self.sysid = instance + 1
        self.until = answer_until_usec
        self.answered: list[int] = []
        self.stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        seq = 0
        while not self.stop:
            odo = self.client.recv("ODOMETRY", timeout=0.05)
            if odo is None or odo.time_usec > self.until:
                continue
            t = int(odo.time_usec)
            if not self.part.wait_release(t):
                continue
            self.client.mav.set_attitude_target_send(
                t // 1000, self.sysid, 1, 7, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0,
                (t // 1000) / 1e5)
            seq += 1
            self.client.mav.ping_send(t, seq, 0, 0)
            echo = self.client.recv("PING", lambda m, t=t: m.time_usec == t, timeout=1.0)
            if echo is not None:
                self.part.answered(t, period_us=STEP_USEC)
                self.answered.append(t)

    def close(self) -> None:
        self.stop = True
        self.thread.join(5)
        self.part.close()
        self.client.close()


@pytest.fixture
def rig(tmp_path):
    instance = pick_instance()
    if not port_free(participant_port(instance), socket.SOCK_DGRAM):
        pytest.skip(f"udp {participant_port(instance)} is taken")
    core = FakeCore(system_id=instance + 1)
    ep = MavlinkEndpoint(core, ParamStore(instance, tmp_path), instance, participants=True)
    ep.poll(0)
    ep.set_message_interval(ep.api, M.MAVLINK_MSG_ID_ODOMETRY, STEP_USEC)
    try:
        yield instance, ep, core
    finally:
        ep.close()


def _step(ep: MavlinkEndpoint, core: FakeCore, t_usec: int) -> float:
    core.now_usec = t_usec
    t0 = time.monotonic()
    ep.poll(t_usec)
    return time.monotonic() - t0


def _joined(ep: MavlinkEndpoint, core: FakeCore, script: _Script, t_usec: int) -> int:
    """Step, each step once the script has answered the one before while nothing holds for
    it (until it answers in release mode, when the holds pace it), until it has joined and
    the step before the last was held for it; the next step's time."""
    deadline = time.monotonic() + 10.0

    def answered(t: int) -> bool:
        return bool(script.answered) and script.answered[-1] >= t

    while not (script.part.joined and answered(t_usec - 2 * STEP_USEC)):
        assert time.monotonic() < deadline, "the script did not join"
        _step(ep, core, t_usec)
        # the script's thread answers the ODOMETRY stamped t_usec (its join waits for the
        # endpoint's polls, so not for long)
        step_end = time.monotonic() + 0.05
        while not (answered(t_usec) or script.part.releasing) and time.monotonic() < step_end:
            time.sleep(0.001)
        t_usec += STEP_USEC
    return t_usec


def test_the_autopilot_holds_each_step_for_the_participant_and_echoes_its_ping(rig):
    instance, ep, core = rig
    t0 = 1_000_000
    last = t0 + 400 * STEP_USEC
    script = _Script(instance, answer_until_usec=last - 100 * STEP_USEC)
    script.thread.start()
    try:
        t = first = _joined(ep, core, script, t0)
        while t <= last:
            _step(ep, core, t)  # the steps move on only as the answers come
            t += STEP_USEC
    finally:
        script.close()
    summary = ep.lockstep_summary()
    (account,) = summary["participants"].values()
    assert summary["joins"] == 1 and account["name"] == "test script", summary
    # once joined, every sample answered while it answered, each setpoint applied by the
    # poll of the next step exactly (held for, at any speed)
    answered = [a for a in script.answered if a >= first - STEP_USEC]
    assert answered == list(range(first - STEP_USEC, script.until + 1, STEP_USEC)), answered[:5]
    applied = {round(thrust * 1e8): at for _, at, _, _, thrust in core.offboard}
    late = [t for t in answered if applied.get(t) != t + STEP_USEC]
    assert not late, [(t, applied.get(t)) for t in late[:5]]
    assert account["holds"] > 200 and account["misses"] == 1, account  # it stopped: one miss
    assert summary["misses"] == 1


def test_a_participant_that_goes_away_costs_one_bounded_wait(rig):
    instance, ep, core = rig
    t0 = 2_000_000
    script = _Script(instance, answer_until_usec=t0 + 200 * STEP_USEC)
    script.thread.start()
    try:
        t = _joined(ep, core, script, t0)
        assert t < script.until, "joined too late for the test"
        waits = [_step(ep, core, t + k * STEP_USEC) for k in range(300)]
    finally:
        script.close()
    slow = [w for w in waits if w >= TIMEOUT_S * 0.9]
    assert len(slow) == 1 and slow[0] < TIMEOUT_S + 0.5, waits
    assert ep.lockstep_summary()["misses"] == 1


def test_ping_to_every_system_is_echoed_and_others_are_not(rig):
    instance, ep, core = rig
    local, remote = instance_ports(instance)["api"]
    client = Client(target=("127.0.0.1", local), bind_port=remote)
    try:
        client.mav.ping_send(123456, 7, 0, 0)
        client.mav.ping_send(654321, 8, 42, 1)  # for another system: not answered
        _step(ep, core, 3_000_000)
        echo = client.recv("PING", timeout=2.0)
        assert echo is not None and (echo.time_usec, echo.seq) == (123456, 7)
        assert (echo.target_system, echo.target_component) == (255, 190)
        assert client.recv("PING", timeout=0.3) is None
    finally:
        client.close()
