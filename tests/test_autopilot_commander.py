"""Commander state machine and command results, and offboard setpoint validation (unit
level: the flight core without sockets; the flights are in test_autopilot_flight.py)."""

from __future__ import annotations

import math

import pytest

from quadsil.autopilot.flight.commander import Commander
from quadsil.autopilot.flight.core import FlightCore
from quadsil.autopilot.flight.core_api import MissionItem
from quadsil.autopilot.flight.params import ParamStore
from quadsil.bridge.mavlink.px4_enums import (
    LandedState,
    MavResult,
    Px4Mode,
)

ACC, TMP, DEN, UNS = (
    MavResult.ACCEPTED,
    MavResult.TEMPORARILY_REJECTED,
    MavResult.DENIED,
    MavResult.UNSUPPORTED,
)
NAN, INF = float("nan"), float("inf")


def ready_commander() -> Commander:
    c = Commander()
    c.attitude_valid = c.local_valid = c.home_valid = True
    return c


def step(c: Commander, t_s: float, z: float = 0.0, vz: float = 0.0, thrust: float = 0.0,
         descending: bool = False, thrust_low: bool = True) -> None:  # fmt: skip
    c.update(int(t_s * 1e6), z, (0.0, 0.0, vz), thrust, descending, thrust_low)


def test_arming_needs_the_estimator_and_force_overrides():
    c = Commander()
    res, why = c.arm(True, False)
    assert res == TMP and "attitude" in why
    assert c.pop_statustext()[-1][1].startswith("Arming denied")
    assert not c.armed
    assert c.arm(True, True)[0] == ACC and c.armed  # 21196
    assert c.arm(True, False)[0] == ACC  # already armed: accepted


def test_position_mode_arming_needs_position():
    c = Commander()
    c.attitude_valid = True
    assert c.arm(True, False)[0] == TMP  # Hold needs a position
    c.local_valid = True
    assert c.arm(True, False)[0] == ACC


def test_disarm_in_air_needs_force():
    c = ready_commander()
    assert c.arm(True, False)[0] == ACC
    step(c, 0.0)
    for k in range(1, 20):
        step(c, 0.05 * k, z=-1.0, vz=-1.0, thrust=0.6, thrust_low=False)
    assert not c.landed and c.landed_state == LandedState.IN_AIR
    res, why = c.arm(False, False)
    assert res == TMP and "not landed" in why and c.armed
    assert c.arm(False, True)[0] == ACC and not c.armed


def test_auto_disarm_preflight_and_after_landing():
    c = ready_commander()
    c.arm(True, False)
    for k in range(0, 99):
        step(c, 0.1 * k)
    assert c.armed  # 9.9 s
    step(c, 10.05)
    assert not c.armed  # COM_DISARM_PRFLT 10 s
    assert any("preflight" in t for _, t in c.pop_statustext())
    # take off, then land: disarm COM_DISARM_LAND (2 s) after the landing is detected
    t = 20.0
    step(c, t)
    c.arm(True, False)
    for _ in range(10):
        t += 0.05
        step(c, t, z=-2.0, vz=-0.8, thrust=0.7, thrust_low=False)
    assert not c.landed
    t_land = None
    while t < 40.0:
        t += 0.02
        step(c, t, z=0.0, vz=0.0, thrust=0.1, descending=True)
        if c.landed and t_land is None:
            t_land = t
        if not c.armed:
            break
    assert t_land is not None and not c.armed
    assert 1.9 < t - t_land < 2.2


def test_mode_requirements_and_results():
    c = Commander()
    c.attitude_valid = True
    assert c.set_mode(Px4Mode.POSCTL)[0] == TMP  # no position
    c.local_valid = True
    assert c.set_mode(Px4Mode.POSCTL) == (ACC, "")
    assert c.mode == Px4Mode.POSCTL
    assert c.set_mode(Px4Mode.POSCTL)[0] == ACC  # already there
    assert c.set_mode(Px4Mode.MANUAL)[0] == TMP  # needs manual control
    assert c.set_mode(Px4Mode.OFFBOARD)[0] == TMP  # no offboard signal
    assert c.set_mode(Px4Mode.AUTO_MISSION)[0] == TMP  # no mission
    assert c.set_mode(Px4Mode.AUTO_RTL)[0] == TMP  # no home
    assert c.set_mode(12345)[0] == UNS


def test_offboard_needs_a_live_stream_and_loss_goes_hold_then_land():
    c = ready_commander()
    c.offboard_heartbeat(0)
    c.now = 600_000
    assert c.set_mode(Px4Mode.OFFBOARD)[0] == TMP  # older than 0.5 s: below 2 Hz
    c.offboard_heartbeat(100_000)
    c.now = 200_000
    assert c.set_mode(Px4Mode.OFFBOARD)[0] == ACC  # fresh (MAVSDK: set_*, then start())
    c.arm(True, False)
    for k in range(10):
        step(c, 0.2 + 0.05 * k, z=-3.0, vz=-0.8, thrust=0.7, thrust_low=False)
    assert not c.landed and c.mode == Px4Mode.OFFBOARD
    t = 0.7
    while c.mode == Px4Mode.OFFBOARD and t < 5:
        t += 0.004
        step(c, t, z=-3.0, thrust=0.7, thrust_low=False)
    assert c.mode == Px4Mode.AUTO_LOITER and c.failsafe
    assert 1.0 < t - 0.1 <= 1.01  # COM_OF_LOSS_T after the last setpoint
    while c.mode == Px4Mode.AUTO_LOITER and t < 20:
        t += 0.004
        step(c, t, z=-3.0, thrust=0.7, thrust_low=False)
    assert c.mode == Px4Mode.AUTO_LAND  # after COM_FAIL_ACT_T
    texts = [t for _, t in c.pop_statustext()]
    assert "Failsafe: offboard signal lost, holding" in texts
    assert "Failsafe: offboard signal lost, landing" in texts


def test_battery_critical_returns_when_flying():
    c = ready_commander()
    c.p.low_bat_act = 3
    c.arm(True, False)
    for k in range(10):
        step(c, 0.05 * k, z=-3.0, vz=-0.8, thrust=0.7, thrust_low=False)
    c.battery_soc = 0.1
    step(c, 1.0, z=-3.0, thrust=0.7, thrust_low=False)
    assert c.mode != Px4Mode.AUTO_RTL
    assert any("Low battery" in t for _, t in c.pop_statustext())
    c.battery_soc = 0.06
    step(c, 1.1, z=-3.0, thrust=0.7, thrust_low=False)
    assert c.mode == Px4Mode.AUTO_RTL and c.failsafe
    assert any("battery critical" in t for _, t in c.pop_statustext())


# ---------------------------------------------------------------------- flight core
@pytest.fixture
def core() -> FlightCore:
    return FlightCore(ParamStore(0, None), 0)


def test_core_command_results_in_wrong_states(core):
    assert core.arm(True, False)[0] == TMP  # estimator not ready
    assert core.mission_start(-1)[0] == DEN  # no mission
    assert core.takeoff(None)[0] == TMP  # no position
    assert core.land()[0] == TMP
    assert core.return_to_launch()[0] == TMP
    assert core.set_mode(Px4Mode.OFFBOARD)[0] == TMP
    assert core.set_mission_current(3) is False
    core.set_mission([MissionItem(0, 6, 16, 1, 1, 0, 0, 0, NAN, 473977420, 85455940, 10.0)])
    assert core.mission_items()[0].command == 16
    assert core.set_mission_current(0) is True


@pytest.mark.parametrize(
    "q, rates, thrust",
    [
        ((NAN, 0.0, 0.0, 0.0), (None, None, None), 0.5),
        ((1.0, 0.0, INF, 0.0), (None, None, None), 0.5),
        ((0.0, 0.0, 0.0, 0.0), (None, None, None), 0.5),
        ((1.0, 0.0, 0.0, 0.0), (None, None, None), 1.5),
        ((1.0, 0.0, 0.0, 0.0), (None, None, None), -0.1),
        ((1.0, 0.0, 0.0, 0.0), (None, None, None), NAN),
        (None, (NAN, 0.0, 0.0), 0.5),
        (None, (0.0, 100.0, 0.0), 0.5),
        (None, (None, None, None), 0.5),
    ],
)
def test_bad_attitude_setpoints_rejected_with_reason(core, q, rates, thrust):
    ok, why = core.offboard_attitude(0, q, rates, thrust)
    assert not ok and why.startswith("Offboard")
    assert core.commander.last_offboard_usec is None  # no proof of life


@pytest.mark.parametrize(
    "pos, vel, acc, yaw",
    [
        ((NAN, 0.0, -2.0), (None,) * 3, (None,) * 3, 0.0),
        ((0.0, INF, -2.0), (None,) * 3, (None,) * 3, 0.0),
        ((1e9, 0.0, -2.0), (None,) * 3, (None,) * 3, 0.0),
        ((None,) * 3, (0.0, 500.0, 0.0), (None,) * 3, None),
        ((None,) * 3, (None,) * 3, (0.0, 0.0, -INF), None),
        ((0.0, 0.0, -2.0), (None,) * 3, (None,) * 3, NAN),
        ((None,) * 3, (None,) * 3, (None,) * 3, 0.0),
    ],
)
def test_bad_position_setpoints_rejected_with_reason(core, pos, vel, acc, yaw):
    ok, why = core.offboard_position(0, pos, vel, acc, yaw, None)
    assert not ok and why.startswith("Offboard")


def test_good_setpoints_accepted(core):
    assert core.offboard_attitude(0, (1.0, 0.0, 0.0, 0.0), (None, None, None), 0.6) == (True, "")
    assert core.offboard_attitude(0, None, (0.1, 0.0, 0.0), 0.6) == (True, "")
    ok, _ = core.offboard_position(0, (1.0, 2.0, -3.0), (None,) * 3, (None,) * 3, 0.5, None)
    assert ok
    assert core.commander.last_offboard_usec is not None
    assert math.isclose(core.nav.off_sp.pos[2], -3.0)


@pytest.mark.parametrize(
    "act, mode",
    [(3, Px4Mode.AUTO_RTL), (4, Px4Mode.AUTO_LAND), (5, Px4Mode.AUTO_LOITER)],
)
def test_offboard_loss_action_follows_com_obl_rc_act(act, mode):
    c = ready_commander()
    c.p.offboard_loss_act = act
    c.offboard_heartbeat(0)
    c.now = 100_000
    assert c.set_mode(Px4Mode.OFFBOARD)[0] == ACC
    c.arm(True, False)
    for k in range(10):
        step(c, 0.1 + 0.05 * k, z=-3.0, vz=-0.8, thrust=0.7, thrust_low=False)
    step(c, 1.2, z=-3.0, thrust=0.7, thrust_low=False)
    assert c.mode == mode and c.failsafe
    step(c, 8.0, z=-3.0, thrust=0.7, thrust_low=False)
    assert c.mode == mode  # Hold (5) stays Hold: no landing afterwards
