"""The vehicle's lockstep gate and the participant client, over real UDP on loopback
(bridge/simulator_link/lockstep_gate.py, lockstep_participant.py)."""

from __future__ import annotations

import threading
import time

import pytest

from quadsil.bridge.simulator_link.lockstep_gate import LockstepGate
from quadsil.bridge.simulator_link.lockstep_participant import LockstepParticipant

TIMEOUT_S = 0.2


def _never() -> bool:
    return False


def _timed_hold(gate: LockstepGate, t_usec: int) -> float:
    start = time.monotonic()
    gate.hold(t_usec, _never)
    return time.monotonic() - start


@pytest.fixture
def joined():
    gate = LockstepGate(0, 4000)
    part = LockstepParticipant(port=gate.port, name="test script", timeout_s=TIMEOUT_S)
    joiner = threading.Thread(target=part.join, args=(8000,))
    joiner.start()
    deadline = time.monotonic() + 2.0
    while joiner.is_alive() and time.monotonic() < deadline:
        gate.hold(4000, _never)  # the gate reads its port before every step
        time.sleep(0.001)
    joiner.join()
    assert part.joined is not None and part.joined["step_us"] == 4000
    yield gate, part
    part.close()
    gate.close()


def test_the_gate_holds_until_the_next_sample_is_answered(joined) -> None:
    gate, part = joined
    assert _timed_hold(gate, 8000) < 0.05  # nothing answered yet: not waited for
    part.answered(8000)  # the next sample, 16000, is answered before 24000 goes out
    assert _timed_hold(gate, 20000) < 0.05 and gate.stats.holds == 0
    threading.Timer(0.05, part.answered, args=(16000,)).start()
    waited = _timed_hold(gate, 24000)
    assert 0.04 <= waited < TIMEOUT_S and gate.stats.holds == 1 and gate.stats.misses == 0
    assert gate.summary()["max_hold_s"] >= 0.04


def test_a_missed_answer_is_counted_once_then_not_waited_for(joined) -> None:
    gate, part = joined
    part.answered(8000)
    waited = _timed_hold(gate, 24000)  # the answer to 16000 never comes
    assert TIMEOUT_S <= waited < TIMEOUT_S + 0.15 and gate.stats.misses == 1
    assert _timed_hold(gate, 28000) < 0.05 and gate.stats.misses == 1  # lapsed
    part.answered(40000)  # answers again: waited for again
    threading.Timer(0.03, part.answered, args=(48000,)).start()
    assert _timed_hold(gate, 56000) >= 0.02 and gate.stats.misses == 1
    part.leave()
    assert _timed_hold(gate, 200000) < 0.05
    (account,) = gate.summary()["participants"].values()
    assert account["name"] == "test script" and account["misses"] == 1
    assert account["holds"] == 2


def test_a_stopped_vehicle_does_not_wait_and_bad_datagrams_are_ignored(joined) -> None:
    gate, part = joined
    part.sock.sendto(b"not json", part.address)
    part.sock.sendto(b'{"op": "join", "period_us": -5}', part.address)
    part.answered(8000)
    start = time.monotonic()
    gate.hold(24000, lambda: True)
    assert time.monotonic() - start < 0.05 and gate.stats.misses == 0
    assert len(gate.participants) == 1


def test_release_mode_tells_the_participant_when_the_vehicle_holds_for_it() -> None:
    gate = LockstepGate(0, 4000)
    part = LockstepParticipant(port=gate.port, timeout_s=TIMEOUT_S, release=True)
    try:
        joiner = threading.Thread(target=part.join, args=(8000,))
        joiner.start()
        while joiner.is_alive():
            gate.hold(4000, _never)
            time.sleep(0.001)
        assert not part.releasing and part.wait_release(8000)  # nothing answered: no wait
        part.answered(8000)
        assert part.releasing
        gate.hold(20000, _never)  # not yet due: no release
        assert not part.wait_release(16000) and part.late_releases == 1
        assert part.lapsed and not part.releasing  # the next answer goes out at once
        part.answered(8000)  # (the vehicle takes an answer it has as none)
        assert part.releasing
        released = []

        def answer() -> None:
            released.append(part.wait_release(16000))
            part.answered(16000)

        worker = threading.Thread(target=answer)
        worker.start()
        gate.hold(24000, _never)  # releases, and holds until the answer
        worker.join()
        assert released == [True] and gate.stats.holds == 1 and gate.stats.misses == 0
        gate.hold(40000, _never)  # the answer to 24000 does not come: a miss, and it is told
        start = time.monotonic()
        assert not part.wait_release(24000) and time.monotonic() - start < 0.05
        assert gate.stats.misses == 1 and part.lapsed
    finally:
        part.close()
        gate.close()


def test_fly_puts_the_vehicle_in_full_lockstep_with_px4_only(tmp_path) -> None:
    """quadsil fly: with PX4 the vehicle serves participants (paced only with --speed N) and
    boots quietly; with the embedded autopilot it does neither (its own offboard lockstep)."""
    import argparse

    from quadsil.runtime.fly_processes import process_commands

    def vehicle(autopilot: str, speed: float | None) -> list[str]:
        args = argparse.Namespace(airframe="iris", instance=0, seed=0, autopilot=autopilot,
                                  estimator="ekf", attitude_controller="px4", verbose=0)
        return dict(process_commands(args, tmp_path, speed, "none"))["vehicle"]

    assert "--participants" in vehicle("px4", None) and "--pace" not in vehicle("px4", None)
    paced = vehicle("px4", 4.0)
    assert "--participants" in paced and paced[paced.index("--pace") + 1] == "4"
    assert "--participants" not in vehicle("embedded", None)
    # PX4 boots quietly (docs/px4-behaviour.md, simulator link); the embedded autopilot not
    assert float(paced[paced.index("--quiet-boot") + 1]) > 0
    assert "--quiet-boot" not in vehicle("embedded", None)


def test_a_sample_the_participant_never_saw_is_skipped_quickly_and_counted() -> None:
    gate = LockstepGate(0, 4000)
    part = LockstepParticipant(port=gate.port, timeout_s=TIMEOUT_S, seen_timeout_s=0.03)
    try:
        joiner = threading.Thread(target=part.join, args=(8000,))
        joiner.start()
        while joiner.is_alive():
            gate.hold(4000, _never)
            time.sleep(0.001)
        part.seen(8000)
        part.answered(8000)
        waited = _timed_hold(gate, 24000)  # the sample 16000 never reached it
        assert 0.03 <= waited < TIMEOUT_S and gate.stats.unseen == 1 and gate.stats.misses == 0
        part.seen(24000)  # seen but not answered: the long wait, then a miss
        assert _timed_hold(gate, 32000) >= TIMEOUT_S and gate.stats.misses == 1
    finally:
        part.close()
        gate.close()


def test_the_ping_proof_counts_only_echoes_of_its_own_pings(joined) -> None:
    """bridge/offboard/lockstep_proof.py: an echo makes its sample answered once; an echo of
    a PING the proof did not send (MAVSDK pings by itself) or for another system does not."""
    from types import SimpleNamespace

    from pymavlink.dialects.v20 import common as mavlink2

    from quadsil.bridge.offboard.lockstep_proof import PingProof

    _, part = joined
    sent: list[bytes] = []
    mav = mavlink2.MAVLink(SimpleNamespace(write=sent.append), 245, 190)
    proof = PingProof(part, 245, 190, sent.append)
    proof.begin(8000)
    proof.sent(mav, 8000)
    assert len(sent) == 1 and mav.parse_char(sent[0]).get_type() == "PING"

    def echo(time_usec: int, system: int = 245) -> SimpleNamespace:
        return SimpleNamespace(target_system=system, target_component=190, time_usec=time_usec)

    proof.on_ping(echo(1_766_000_000_000_000))  # MAVSDK's own ping, its own clock
    proof.on_ping(echo(8000, system=1))
    assert part.answers == 0 and proof.echoes == 0
    proof.on_ping(echo(8000))
    proof.on_ping(echo(8000))  # a second echo of the same PING
    assert part.answers == 1 and proof.echoes == 1
