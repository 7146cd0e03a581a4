"""MAVSDK sees the endpoint as a PX4 autopilot: native ``mavsdk`` (4.x, C library) and
``mavsdk-grpc`` (mavsdk_server on an explicit port), both over real UDP on loopback.

The flight core is the test double ``endpoint_harness.FakeCore`` (it accepts what a healthy
PX4 would accept); the endpoint-against-real-core flights are in the e2e tests.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import signal
import socket
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import pytest
from endpoint_harness import LAT, LON, Loop, make_endpoint, pick_instance

from quadsil.autopilot.mavlink.endpoint import instance_ports
from quadsil.bridge.mavlink.px4_enums import Px4Mode

INSTANCE = pick_instance()
SYSID = INSTANCE + 1
API_REMOTE = instance_ports(INSTANCE)["api"][1]


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


@pytest.fixture
def endpoint(tmp_path):
    ep, core, params = make_endpoint(INSTANCE, tmp_path)
    loop = Loop(ep, core, speed=1.0).start()
    try:
        yield ep, core, params
    finally:
        loop.stop()
        ep.close()
        assert not loop.errors, loop.errors


@pytest.fixture
def native_system(endpoint):
    mavsdk = pytest.importorskip("mavsdk")
    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    sdk = mavsdk.Mavsdk(cfg)
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{API_REMOTE}") == (
            mavsdk.ConnectionResult.SUCCESS
        )
        system = sdk.first_autopilot(10.0)
        assert system is not None, "no autopilot seen by MAVSDK"
        yield system, endpoint
    finally:
        sdk.destroy()


def test_mavsdk_native_sees_px4_and_telemetry(native_system):
    from mavsdk import Autopilot
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    system, (ep, core, params) = native_system
    assert system.is_connected() and system.has_autopilot()
    assert system.get_system_id() == SYSID
    assert system.autopilot_type() == Autopilot.PX4
    tel = Telemetry(system)
    pos = wait_for(lambda: (p := tel.position()) and not math.isnan(p.latitude_deg) and p,
                   5.0, "position")  # fmt: skip
    assert (pos.latitude_deg, pos.longitude_deg) == pytest.approx((LAT, LON), abs=1e-6)
    assert pos.relative_altitude_m == pytest.approx(3.0, abs=1e-3)
    # ATTITUDE is a stream of its own: it may come after the position (NaN until then)
    euler = wait_for(lambda: (e := tel.attitude_euler()) and not math.isnan(e.yaw_deg) and e,
                     5.0, "attitude")  # fmt: skip
    assert euler.yaw_deg == pytest.approx(math.degrees(0.5), abs=0.01)
    assert tel.flight_mode() == FlightMode.HOLD
    assert tel.armed() is False and tel.in_air() is False
    bat = wait_for(lambda: (b := tel.battery()) and b.remaining_percent > 0 and b, 5.0, "battery")
    assert bat.remaining_percent == pytest.approx(87.0)
    assert bat.voltage_v == pytest.approx(12.15, abs=1e-3)
    health = wait_for(lambda: (h := tel.health()) and h.is_home_position_ok and h, 5.0, "home")
    assert health.is_global_position_ok and health.is_local_position_ok and health.is_armable
    assert tel.health_all_ok()
    home = tel.home()
    assert home.absolute_altitude_m == pytest.approx(488.0, abs=1e-3)
    vel = tel.velocity_ned()
    assert (vel.north_m_s, vel.east_m_s) == pytest.approx((0.1, 0.2), abs=1e-3)
    # MAVSDK asks for GPS_GLOBAL_ORIGIN (REQUEST_MESSAGE 49) and waits for it
    core.state = replace(core.state, extra={"ekf_origin": (LAT, LON, 488.0, 1_000_000)})
    origin = tel.get_gps_global_origin()
    assert (origin.latitude_deg, origin.longitude_deg) == pytest.approx((LAT, LON), abs=1e-7)
    assert origin.altitude_m == pytest.approx(488.0, abs=1e-3)  # float32 in MAVSDK


def test_mavsdk_native_params(native_system):
    from mavsdk.plugins.param import Param

    system, (ep, core, params) = native_system
    par = Param(system)
    assert par.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
    assert par.get_param_int("MAV_TYPE") == 2
    par.set_param_float("MPC_XY_P", 1.1)
    assert par.get_param_float("MPC_XY_P") == pytest.approx(1.1)
    par.set_param_int("COM_OBL_RC_ACT", 4)
    assert par.get_param_int("COM_OBL_RC_ACT") == 4
    assert params.get_int("COM_OBL_RC_ACT") == 4 and ("COM_OBL_RC_ACT", 4.0) in core.params_changed
    allp = par.get_all_params()
    names = {p.name for p in allp.int_params} | {p.name for p in allp.float_params}
    assert names == set(params.names())
    assert {p.name for p in allp.int_params} == {
        n for n in params.names() if params.type_of(n) == 6
    }


def test_mavsdk_native_mission_raw_and_mission_plugin(native_system):
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.mission_raw import MissionItem as RawItem
    from mavsdk.plugins.mission_raw import MissionRaw

    system, (ep, core, params) = native_system
    raw = MissionRaw(system)
    square = [(0, 0), (1, 0), (1, 1), (0, 1)]
    items = [
        RawItem(i, 6, 16, 1 if i == 0 else 0, 1, 0.0, 1.0, 0.0, math.nan,
                int((LAT + 1e-4 * dn) * 1e7), int((LON + 1e-4 * de) * 1e7), 5.0, 0)
        for i, (dn, de) in enumerate(square)
    ]  # fmt: skip
    raw.upload_mission(items)
    assert [(i.x, i.y) for i in core.mission] == [(i.x, i.y) for i in items]
    down = raw.download_mission()
    assert [(d.seq, d.command, d.x, d.y, d.z) for d in down] == [
        (i.seq, i.command, i.x, i.y, i.z) for i in items
    ]
    raw.clear_mission()
    assert core.mission == []
    # the high-level mission plugin
    mission = Mission(system)
    plan = MissionPlan([
        MissionItem(LAT + 1e-4 * dn, LON + 1e-4 * de, 10.0, 2.0, True, math.nan, math.nan,
                    None, math.nan, math.nan, 1.0, math.nan, math.nan, None)
        for dn, de in square
    ])  # fmt: skip
    mission.upload_mission(plan)
    assert len(core.mission) >= 4
    got = mission.download_mission()
    assert [(round(m.latitude_deg, 6), round(m.longitude_deg, 6)) for m in got.mission_items] == [
        (round(LAT + 1e-4 * dn, 6), round(LON + 1e-4 * de, 6)) for dn, de in square
    ]
    # progress: the core reports item 1 reached and moves on
    mission.set_current_mission_item(1)
    wait_for(lambda: mission.mission_progress().current == 1, 5.0, "mission progress")


def test_mavsdk_native_actions_and_offboard(native_system):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    system, (ep, core, params) = native_system
    action, tel, off = Action(system), Telemetry(system), Offboard(system)
    action.arm()
    assert ("arm", True, False) in core.calls
    wait_for(lambda: tel.armed(), 3.0, "armed in telemetry")
    action.set_takeoff_altitude(3.5)
    assert params.get("MIS_TAKEOFF_ALT") == pytest.approx(3.5)
    action.takeoff()
    assert ("takeoff", None) in core.calls
    wait_for(lambda: tel.flight_mode() == FlightMode.TAKEOFF, 3.0, "takeoff mode")
    action.hold()
    assert ("set_mode", Px4Mode.AUTO_LOITER) in core.calls
    # offboard with attitude setpoints (mask 7), then with position setpoints (mask 2552)
    off.set_attitude(Attitude(5.0, 0.0, 30.0, 0.6))
    wait_for(lambda: any(o[0] == "att" for o in core.offboard), 3.0, "attitude setpoint")
    off.start()
    assert ("set_mode", Px4Mode.OFFBOARD) in core.calls
    wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 3.0, "offboard mode")
    att = [o for o in core.offboard if o[0] == "att"][-1]
    q = att[2]
    roll = math.atan2(2 * (q[0] * q[1] + q[2] * q[3]), 1 - 2 * (q[1] ** 2 + q[2] ** 2))
    assert math.degrees(roll) == pytest.approx(5.0, abs=0.01) and att[4] == pytest.approx(0.6)
    off.set_position_ned(PositionNedYaw(1.0, 2.0, -3.0, 90.0))
    wait_for(lambda: any(o[0] == "pos" for o in core.offboard), 3.0, "position setpoint")
    pos = [o for o in core.offboard if o[0] == "pos"][-1]
    assert pos[2] == pytest.approx((1.0, 2.0, -3.0)) and pos[5] == pytest.approx(math.pi / 2)
    off.stop()
    action.land()
    assert ("land",) in core.calls
    action.return_to_launch()  # MAVSDK sends DO_SET_MODE AUTO.RTL
    assert ("set_mode", Px4Mode.AUTO_RTL) in core.calls
    action.disarm()
    assert ("arm", False, False) in core.calls


# ---------------------------------------------------------------- mavsdk-grpc


def _free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def mavsdk_server(endpoint):
    grpc_pkg = pytest.importorskip("mavsdk_grpc")
    server = Path(grpc_pkg.__file__).parent / "bin" / "mavsdk_server"
    port = _free_tcp_port()
    proc = subprocess.Popen(
        [str(server), "-p", str(port), f"udpin://127.0.0.1:{API_REMOTE}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    try:
        yield port, endpoint
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=5.0)


def test_mavsdk_grpc_connects_reads_and_commands(mavsdk_server):
    from mavsdk_grpc import System
    from mavsdk_grpc.mission_raw import MissionItem as RawItem

    port, (ep, core, params) = mavsdk_server

    async def scenario():
        drone = System(mavsdk_server_address="127.0.0.1", port=port)
        await drone.connect()
        async with asyncio.timeout(15.0):
            async for state in drone.core.connection_state():
                if state.is_connected:
                    break
            async for pos in drone.telemetry.position():
                assert pos.latitude_deg == pytest.approx(LAT, abs=1e-6)
                break
            async for health in drone.telemetry.health():
                if health.is_global_position_ok and health.is_home_position_ok:
                    break
            async for mode in drone.telemetry.flight_mode():
                assert mode.name == "HOLD"
                break
            info = await drone.info.get_version()
            assert info.flight_sw_major == 1
            assert await drone.param.get_param_float("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
            await drone.param.set_param_int("COM_OBL_RC_ACT", 5)
            assert await drone.param.get_param_int("COM_OBL_RC_ACT") == 5
            items = [
                RawItem(i, 6, 16, 1 if i == 0 else 0, 1, 0.0, 1.0, 0.0, math.nan,
                        int((LAT + 1e-4 * i) * 1e7), int(LON * 1e7), 5.0, 0)
                for i in range(3)
            ]  # fmt: skip
            await drone.mission_raw.upload_mission(items)
            down = await drone.mission_raw.download_mission()
            assert [d.x for d in down] == [i.x for i in items]
            await drone.action.arm()
            async for armed in drone.telemetry.armed():
                if armed:
                    break

    asyncio.run(scenario())
    assert params.get_int("COM_OBL_RC_ACT") == 5
    assert len(core.mission) == 3 and ("arm", True, False) in core.calls
