"""MAVSDK (native ``mavsdk`` bindings) against ``quadsil up`` (vehicle + embedded autopilot):
one PX4 autopilot, telemetry, arm, takeoff to 2.5 m, hold, offboard attitude and position
setpoints, land and auto-disarm. Lockstep paced at 2x real time: MAVSDK streams setpoints and
times out on the wall clock, so simulated time must not race far ahead of it (COM_OF_LOSS_T
is 1 s of simulated time); holds are judged on the vehicle's time (ODOMETRY)."""

from __future__ import annotations

import time

import pytest
from up_harness import instances_free, running_up

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

SPEED = 2.0


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.02)
    raise AssertionError(f"timed out waiting for {what}")


def _free_instance() -> int | None:
    """A free instance (test_mavsdk_examples uses it)."""
    return next((i for i in (2, 3, 4, 5, 6, 7, 8, 9, 1, 0) if instances_free(i, 1)), None)


@pytest.fixture
def up(tmp_path):
    mavsdk = pytest.importorskip("mavsdk")
    with running_up(tmp_path, 1, SPEED, candidates=(2, 3, 4, 5, 6, 7, 8, 9, 1, 0)) as (
        i, proc, children,
    ):
        cfg = mavsdk.Configuration.create_with_component_type(
            mavsdk.ComponentType.GROUND_STATION
        )
        sdk = mavsdk.Mavsdk(cfg)
        try:
            url = f"udpin://127.0.0.1:{14540 + i}"
            assert sdk.add_any_connection(url) == mavsdk.ConnectionResult.SUCCESS
            system = sdk.first_autopilot(30.0)
            assert system is not None, "no autopilot seen by MAVSDK"
            yield system, proc
        finally:
            sdk.destroy()
    assert proc.returncode == 0
    assert len(children) == 2  # one vehicle, one autopilot


def sim_hold(tel, seconds: float, sample) -> None:
    """Call ``sample()`` on every new ODOMETRY for ``seconds`` of the vehicle's (simulated)
    time, not the wall clock: a loaded machine runs slower than --speed."""
    t0 = last = tel.odometry().time_usec
    while last - t0 < seconds * 1e6:
        last = wait_for(lambda prev=last: (t := tel.odometry().time_usec) != prev and t,
                        10.0, "new odometry")  # fmt: skip
        sample()


def test_mavsdk_flies_the_embedded_autopilot(up):
    from mavsdk import Autopilot
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    system, proc = up
    assert system.autopilot_type() == Autopilot.PX4
    tel, action, off = Telemetry(system), Action(system), Offboard(system)
    wait_for(tel.health_all_ok, 60.0, "health (position, home, armable)")
    assert tel.flight_mode() == FlightMode.HOLD and not tel.armed() and not tel.in_air()
    assert tel.battery().remaining_percent > 90.0
    pos = tel.position()
    assert abs(pos.latitude_deg - 47.397742) < 1e-4 and abs(pos.relative_altitude_m) < 0.3
    action.arm()
    wait_for(tel.armed, 5.0, "armed")
    action.takeoff()
    wait_for(tel.in_air, 20.0, "in air")
    # (the mode before the takeoff is Hold too: MAVSDK may not have seen Takeoff yet)
    wait_for(lambda: tel.flight_mode() == FlightMode.HOLD
             and tel.position().relative_altitude_m > 2.3, 30.0, "hold after takeoff")
    alts: list = []
    sim_hold(tel, 10.0, lambda: alts.append(tel.position().relative_altitude_m))
    assert min(alts) > 2.2 and max(alts) < 2.8, (min(alts), max(alts))
    # offboard: attitude (5 deg roll, thrust about hover), then position
    off.set_attitude(Attitude(5.0, 0.0, 0.0, 0.71))
    off.start()
    wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0, "offboard")
    wait_for(lambda: abs(tel.attitude_euler().roll_deg - 5.0) < 1.5, 5.0, "rolled 5 deg")
    off.set_position_ned(PositionNedYaw(0.0, 0.0, -3.0, 0.0))
    wait_for(
        lambda: (p := tel.position_velocity_ned().position)
        and abs(p.north_m) < 0.3 and abs(p.east_m) < 0.3 and abs(p.down_m + 3.0) < 0.3,
        20.0, "offboard position reached",
    )  # fmt: skip
    off.stop()
    wait_for(lambda: tel.flight_mode() == FlightMode.HOLD, 5.0, "hold after offboard")
    action.land()
    wait_for(lambda: not tel.in_air(), 30.0, "landed")
    wait_for(lambda: not tel.armed(), 10.0, "auto-disarmed")
    assert proc.poll() is None
