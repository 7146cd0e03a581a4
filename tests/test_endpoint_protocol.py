"""The autopilot's MAVLink endpoint against pymavlink clients over real UDP on loopback.

The flight core is the test double ``endpoint_harness.FakeCore``; the endpoint, sockets and
MAVLink framing are the real ones. Instance 5 if free: API link 14585 -> 14545, GCS 18575 -> 14550.
"""

from __future__ import annotations

import json
import math
import struct

import pytest
from endpoint_harness import LAT, LON, Client, Loop, make_endpoint, pick_instance
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.flight.core_api import MissionItem
from quadsil.autopilot.flight.params import (
    ParamStore,
    ParamType,
    encode_wire,
)
from quadsil.autopilot.mavlink.commands import decode_px4_mode
from quadsil.autopilot.mavlink.endpoint import instance_ports
from quadsil.bridge.mavlink.px4_enums import Px4Mode

INSTANCE = pick_instance()
SYSID = INSTANCE + 1
API_LOCAL, API_REMOTE = instance_ports(INSTANCE)["api"]
GCS_LOCAL, GCS_REMOTE = instance_ports(INSTANCE)["gcs"]
T = (SYSID, 1)
M = mavlink2


@pytest.fixture
def env(tmp_path):
    ep, core, params = make_endpoint(INSTANCE, tmp_path)
    loop = Loop(ep, core, speed=2.0).start()
    clients: list[Client] = []

    def client(*args, **kw) -> Client:
        c = Client(*args, **kw)
        clients.append(c)
        return c

    try:
        yield ep, core, params, loop, client
    finally:
        loop.stop()
        for c in clients:
            c.close()
        ep.close()
        assert not loop.errors, loop.errors


def api_client(client) -> Client:
    """A client on the API link's default remote port (like MAVSDK's udpin://:14540+i)."""
    c = client(bind_port=API_REMOTE)
    assert c.recv("HEARTBEAT", timeout=3.0) is not None
    return c


# ---------------------------------------------------------------- addressing and heartbeat


def test_ports_follow_px4_sitl():
    assert instance_ports(0) == {"gcs": (18570, 14550), "api": (14580, 14540)}
    assert instance_ports(3) == {"gcs": (18573, 14550), "api": (14583, 14543)}
    assert instance_ports(12)["api"] == (14592, 14549)


def test_heartbeat_as_px4_fills_it(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    hb = c.recv("HEARTBEAT", timeout=3.0)
    assert c.last_source == ("127.0.0.1", API_LOCAL)
    assert hb.get_srcSystem() == SYSID and hb.get_srcComponent() == 1
    assert (hb.type, hb.autopilot, hb.mavlink_version) == (2, 12, 3)
    assert hb.custom_mode == Px4Mode.AUTO_LOITER
    assert hb.base_mode == 1 | 4 | 8 | 16  # custom + auto + guided + stabilize, disarmed
    assert hb.system_status == M.MAV_STATE_STANDBY
    # 1 Hz in autopilot time
    a = c.recv("HEARTBEAT", timeout=3.0)
    b = c.recv("HEARTBEAT", timeout=3.0)
    ta = c.recv("ATTITUDE", timeout=1.0)
    assert a is not None and b is not None and ta is not None
    c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=T)
    assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
    hb = c.recv("HEARTBEAT", lambda m: m.base_mode & 128, timeout=3.0)
    assert hb is not None and hb.base_mode == 128 | 29


@pytest.mark.xdist_group("udp-14550")  # binds the GCS port: one such test at a time
def test_gcs_link_sends_to_14550_and_answers_a_client_that_talks_first(env):
    ep, core, params, loop, client = env
    gcs = client(bind_port=GCS_REMOTE)
    # (other autopilots on this machine may send to 14550 too: filter on our system id)
    hb = gcs.recv("HEARTBEAT", lambda m: m.get_srcSystem() == SYSID, timeout=3.0)
    assert hb is not None and hb.src_addr == ("127.0.0.1", GCS_LOCAL)
    # a second client that talks first to the local port (udpout style) is answered too
    other = client(target=("127.0.0.1", GCS_LOCAL))
    other.mav.heartbeat_send(6, 8, 0, 0, 0)
    assert other.recv("HEARTBEAT", timeout=3.0) is not None
    ours = lambda m: m.get_srcSystem() == SYSID  # noqa: E731
    assert gcs.recv("HEARTBEAT", ours, timeout=3.0) is not None  # 14550 keeps getting data
    assert ep.gcs.link.partner == ("127.0.0.1", other.port)
    # GCS ("normal") link streams at the SITL rates: ATTITUDE 50 Hz, no HIGHRES_IMU
    msgs = gcs.drain(1.0)
    types = [m.get_type() for m in msgs if ours(m)]
    assert "ATTITUDE" in types and "HIGHRES_IMU" not in types and "ODOMETRY" not in types


def test_several_clients_on_api_link(env):
    ep, core, params, loop, client = env
    first = api_client(client)
    first.mav.heartbeat_send(6, 8, 0, 0, 0)
    second = client(target=("127.0.0.1", API_LOCAL))
    second.mav.heartbeat_send(6, 8, 0, 0, 0)
    second.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target=T)
    assert second.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    assert second.recv("AUTOPILOT_VERSION", timeout=2.0) is not None
    assert first.recv("ATTITUDE", timeout=2.0) is not None
    assert second.recv("ATTITUDE", timeout=2.0) is not None
    assert ep.api.link.partner == ("127.0.0.1", API_REMOTE)  # latched once, never replaced
    assert ("127.0.0.1", second.port) in ep.api.link.clients()


# ---------------------------------------------------------------- AUTOPILOT_VERSION etc.


def test_autopilot_version_on_request_message_and_legacy_command(env, tmp_path):
    ep, core, params, loop, client = env
    c = api_client(client)
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target=T)
    v = c.recv("AUTOPILOT_VERSION", timeout=2.0)
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    assert v.capabilities == 64767
    assert v.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    assert v.flight_sw_version >> 24 == 1 and v.flight_sw_version & 0xFF == 255
    c.command_long(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1, target=(0, 0))
    v2 = c.recv("AUTOPILOT_VERSION", timeout=2.0)
    assert c.ack(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES).result == M.MAV_RESULT_ACCEPTED
    other_instance = pick_instance(tuple(i for i in range(10) if i != INSTANCE))
    other, _, _ = make_endpoint(other_instance, tmp_path)
    try:
        assert other.streams.autopilot_version().uid != v2.uid
    finally:
        other.close()


def test_request_message_and_unsupported(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    c.command_long(M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1, target=T)
    assert c.ack(M.MAV_CMD_REQUEST_PROTOCOL_VERSION).result == M.MAV_RESULT_UNSUPPORTED
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, 397, target=T)  # COMPONENT_METADATA: unknown
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_DENIED
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS, target=T)
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    aos = c.recv("ACTUATOR_OUTPUT_STATUS", timeout=2.0)
    assert aos.active == 0b1111 and aos.actuator[0] == pytest.approx(0.5)
    c.command_long(M.MAV_CMD_GET_HOME_POSITION, target=T)
    assert c.ack(M.MAV_CMD_GET_HOME_POSITION).result == M.MAV_RESULT_ACCEPTED
    home = c.recv("HOME_POSITION", timeout=2.0)
    assert home.latitude == round(LAT * 1e7)
    core.state = core.state.__class__(**{**core.state.__dict__, "home_valid": False})
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION, target=T)
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_DENIED
    c.command_long(31999, target=T)  # no such command
    assert c.ack(31999).result == M.MAV_RESULT_UNSUPPORTED

    def broken(_arm, _force):
        raise RuntimeError("core bug")

    core.arm = broken  # a failing core method: FAILED, and the endpoint keeps going
    c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=T)
    assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_FAILED
    assert c.recv("HEARTBEAT", timeout=3.0) is not None


def test_gps_global_origin_when_set_and_when_it_moves(env):
    """GPS_GLOBAL_ORIGIN as PX4 sends it (streams/GPS_GLOBAL_ORIGIN.hpp, 1 Hz on normal and
    onboard links): nothing before the EKF origin is set (a request is DENIED), then the
    origin once, then again only when it moves; on request at any time (MAVSDK's
    telemetry.get_gps_global_origin asks with REQUEST_MESSAGE 49)."""
    ep, core, params, loop, client = env
    c = api_client(client)
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, target=T)
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_DENIED
    core.state = core.state.__class__(
        **{**core.state.__dict__, "extra": {"ekf_origin": (LAT, LON, 488.0, 5_000_000)}})
    first = c.recv("GPS_GLOBAL_ORIGIN", timeout=3.0)
    assert first is not None
    assert (first.latitude, first.longitude, first.altitude, first.time_usec) == (
        round(LAT * 1e7), round(LON * 1e7), 488000, 5_000_000)
    # 2.5 s of wall time at the loop's 2x: five checks of the 1 Hz stream, nothing new to send
    assert [m for m in c.drain(2.5) if m.get_type() == "GPS_GLOBAL_ORIGIN"] == []
    core.state = core.state.__class__(
        **{**core.state.__dict__, "extra": {"ekf_origin": (LAT, LON, 489.5, 9_000_000)}})
    moved = c.recv("GPS_GLOBAL_ORIGIN", timeout=3.0)
    assert moved is not None and (moved.altitude, moved.time_usec) == (489500, 9_000_000)
    c.command_long(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, target=T)
    assert c.ack(M.MAV_CMD_REQUEST_MESSAGE).result == M.MAV_RESULT_ACCEPTED
    assert c.recv("GPS_GLOBAL_ORIGIN", timeout=2.0).altitude == 489500


def test_telemetry_content(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    gp = c.recv("GLOBAL_POSITION_INT", timeout=2.0)
    assert (gp.lat, gp.lon, gp.relative_alt) == (round(LAT * 1e7), round(LON * 1e7), 3000)
    lp = c.recv("LOCAL_POSITION_NED", timeout=2.0)
    assert (lp.x, lp.y, lp.z) == pytest.approx((1.0, 2.0, -3.0))
    ss = c.recv("SYS_STATUS", timeout=2.0)
    for bit in (1, 2, 4, 32, M.MAV_SYS_STATUS_PREARM_CHECK):
        assert ss.onboard_control_sensors_health & bit
    assert ss.voltage_battery == 12150 and ss.battery_remaining == 87
    es = c.recv("EXTENDED_SYS_STATE", timeout=2.0)
    assert es.landed_state == M.MAV_LANDED_STATE_ON_GROUND
    od = c.recv("ODOMETRY", timeout=2.0)
    assert od.frame_id == M.MAV_FRAME_LOCAL_NED and od.child_frame_id == M.MAV_FRAME_BODY_FRD
    # body velocity = NED velocity rotated by -yaw (yaw 0.5 rad, level)
    vb = (0.1 * math.cos(0.5) + 0.2 * math.sin(0.5), -0.1 * math.sin(0.5) + 0.2 * math.cos(0.5))
    assert (od.vx, od.vy, od.vz) == pytest.approx((*vb, -0.3), abs=1e-5)
    for name in ("HIGHRES_IMU", "ALTITUDE", "VFR_HUD", "GPS_RAW_INT", "BATTERY_STATUS",
                 "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "POSITION_TARGET_LOCAL_NED",
                 "SERVO_OUTPUT_RAW", "ESTIMATOR_STATUS", "SYSTEM_TIME", "SCALED_PRESSURE",
                 "MISSION_CURRENT", "HOME_POSITION", "TIMESYNC"):  # fmt: skip
        assert c.recv(name, timeout=3.0) is not None, name


# ---------------------------------------------------------------- stream rates


def _rate_hz(c: Client, mtype: str, n: int) -> float:
    """Rate of ``mtype`` in autopilot time (from time_boot_ms) over n messages."""
    first = c.recv(mtype, timeout=3.0)
    last = first
    for _ in range(n):
        last = c.recv(mtype, timeout=3.0)
        assert last is not None
    return n / ((last.time_boot_ms - first.time_boot_ms) / 1000.0)


def test_set_message_interval_changes_rate_in_autopilot_time(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    assert _rate_hz(c, "ATTITUDE", 50) == pytest.approx(100.0, rel=0.05)
    c.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 50_000, target=T)
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    c.drain(0.2)
    assert _rate_hz(c, "ATTITUDE", 10) == pytest.approx(20.0, rel=0.05)
    c.command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, target=T)
    mi = c.recv("MESSAGE_INTERVAL", timeout=2.0)
    assert c.ack(M.MAV_CMD_GET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    assert (mi.message_id, mi.interval_us) == (M.MAVLINK_MSG_ID_ATTITUDE, 50_000)
    c.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, -1, target=T)
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    c.drain(0.2)
    assert c.recv("ATTITUDE", timeout=1.0) is None
    c.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ATTITUDE, 0, target=T)
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    c.drain(0.2)
    assert _rate_hz(c, "ATTITUDE", 50) == pytest.approx(100.0, rel=0.05)
    # an "off by default" stream can be switched on; an unknown one cannot
    c.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAVLINK_MSG_ID_ACTUATOR_OUTPUT_STATUS,
                   100_000, target=T)  # fmt: skip
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_ACCEPTED
    assert c.recv("ACTUATOR_OUTPUT_STATUS", timeout=2.0) is not None
    c.command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, 397, 100_000, target=T)
    assert c.ack(M.MAV_CMD_SET_MESSAGE_INTERVAL).result == M.MAV_RESULT_FAILED


# ---------------------------------------------------------------- commands


def test_command_acks_and_target_checks(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    C = M
    c.command_long(C.MAV_CMD_NAV_TAKEOFF, target=T)  # disarmed: the core refuses
    assert c.ack(C.MAV_CMD_NAV_TAKEOFF).result == C.MAV_RESULT_TEMPORARILY_REJECTED
    st = c.recv("STATUSTEXT", lambda m: "Takeoff denied" in m.text, timeout=2.0)
    assert st is not None and st.severity == C.MAV_SEVERITY_CRITICAL
    c.command_long(C.MAV_CMD_COMPONENT_ARM_DISARM, 3, target=T)
    assert c.ack(C.MAV_CMD_COMPONENT_ARM_DISARM).result == C.MAV_RESULT_DENIED
    c.command_long(C.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196, target=T)
    assert c.ack(C.MAV_CMD_COMPONENT_ARM_DISARM).result == C.MAV_RESULT_ACCEPTED
    assert core.calls[-1] == ("arm", True, True)
    c.command_long(C.MAV_CMD_NAV_TAKEOFF, target=T)
    assert c.ack(C.MAV_CMD_NAV_TAKEOFF).result == C.MAV_RESULT_ACCEPTED
    assert core.calls[-1] == ("takeoff", None)
    c.command_long(C.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, 500.0, target=T)
    assert c.ack(C.MAV_CMD_NAV_TAKEOFF).result == C.MAV_RESULT_ACCEPTED
    assert core.calls[-1] == ("takeoff", 500.0)
    for cmd, call in ((C.MAV_CMD_NAV_LAND, "land"), (C.MAV_CMD_NAV_RETURN_TO_LAUNCH, "rtl")):
        c.command_long(cmd, target=T)
        assert c.ack(cmd).result == C.MAV_RESULT_ACCEPTED and core.calls[-1] == (call,)
    c.command_long(C.MAV_CMD_MISSION_START, 0, target=T)  # no mission in the core
    assert c.ack(C.MAV_CMD_MISSION_START).result == C.MAV_RESULT_DENIED
    # COMMAND_INT DO_REPOSITION: x/y in degE7
    c.mav.command_int_send(SYSID, 1, C.MAV_FRAME_GLOBAL_INT, C.MAV_CMD_DO_REPOSITION, 0, 0,
                           -1, 1, 0, math.nan, int(47.4 * 1e7), int(8.55 * 1e7), 510.0)  # fmt: skip
    assert c.ack(C.MAV_CMD_DO_REPOSITION).result == C.MAV_RESULT_ACCEPTED
    name, lat, lon, alt = core.calls[-1]
    assert name == "reposition" and (lat, lon, alt) == pytest.approx((47.4, 8.55, 510.0))
    # relative-altitude frame: z is turned into AMSL with the home altitude (488 m)
    rel = C.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
    c.mav.command_int_send(SYSID, 1, rel, C.MAV_CMD_DO_REPOSITION, 0, 0, -1, 1, 0, math.nan,
                           int(47.4 * 1e7), int(8.55 * 1e7), 10.0)  # fmt: skip
    assert c.ack(C.MAV_CMD_DO_REPOSITION).result == C.MAV_RESULT_ACCEPTED
    assert core.calls[-1][3] == pytest.approx(498.0)
    # COMMAND_LONG with params 5/6 = INT32_MAX is DENIED, as in PX4
    c.command_long(C.MAV_CMD_DO_REPOSITION, -1, 1, 0, 0, 2**31 - 1, 2**31 - 1, 0, target=T)
    assert c.ack(C.MAV_CMD_DO_REPOSITION).result == C.MAV_RESULT_DENIED
    # wrongly addressed commands are ignored silently (recent PX4)
    n = len(core.calls)
    c.command_long(C.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=(SYSID + 1, 1))
    c.command_long(C.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=(SYSID, 99))
    assert c.ack(C.MAV_CMD_COMPONENT_ARM_DISARM, timeout=1.0) is None
    assert len(core.calls) == n
    c.command_long(C.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=(SYSID, 0))  # compid 0 is fine
    assert c.ack(C.MAV_CMD_COMPONENT_ARM_DISARM).result == C.MAV_RESULT_ACCEPTED


def test_px4_mode_decoding():
    cm = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert decode_px4_mode(cm, 4, 3) == Px4Mode.AUTO_LOITER
    assert decode_px4_mode(cm | 128, 4, 0) == Px4Mode.AUTO_MISSION  # AUTO with sub 0
    assert decode_px4_mode(cm, 6, 0) == Px4Mode.OFFBOARD
    assert decode_px4_mode(cm, 3, 0) == Px4Mode.POSCTL
    assert decode_px4_mode(cm, 4, 7) is None  # RTGS: reserved
    assert decode_px4_mode(cm, 42, 0) is None
    assert decode_px4_mode(M.MAV_MODE_FLAG_AUTO_ENABLED, 0, 0) == Px4Mode.AUTO_MISSION
    assert decode_px4_mode(64 | 8, 0, 0) == Px4Mode.POSCTL
    assert decode_px4_mode(64 | 16, 0, 0) == Px4Mode.STABILIZED
    assert decode_px4_mode(0, 0, 0) == Px4Mode.MANUAL


def test_set_mode_command_and_message(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    c.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4, 5, target=T)
    assert c.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert core.calls[-1] == ("set_mode", Px4Mode.AUTO_RTL)
    c.command_long(M.MAV_CMD_DO_SET_MODE, 1, 4, 7, target=T)
    assert c.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    assert c.recv("STATUSTEXT", lambda m: "Unsupported auto mode" in m.text, 2.0) is not None
    c.command_long(M.MAV_CMD_DO_SET_MODE, 1, 6, 0, target=T)  # offboard without setpoints
    assert c.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_TEMPORARILY_REJECTED
    c.mav.set_mode_send(SYSID, 1, int(Px4Mode.POSCTL))
    assert c.ack(M.MAV_CMD_DO_SET_MODE).result == M.MAV_RESULT_ACCEPTED
    assert core.calls[-1] == ("set_mode", Px4Mode.POSCTL)
    hb = c.recv("HEARTBEAT", lambda m: m.custom_mode == Px4Mode.POSCTL, timeout=3.0)
    assert hb is not None and hb.base_mode == 1 | 64 | 16


# ---------------------------------------------------------------- parameters


def _param_list(c: Client, timeout: float = 3.0) -> list:
    c.mav.param_request_list_send(*T)
    out = []
    while True:
        m = c.recv("PARAM_VALUE", timeout=timeout if not out else 1.0)
        if m is None:
            return out
        out.append(m)


def test_param_list_read_set_persist(env, tmp_path):
    ep, core, params, loop, client = env
    c = api_client(client)
    values = _param_list(c)
    assert values[0].param_id == "_HASH_CHECK" and values[0].param_type == 5
    assert values[0].param_count == len(params)
    rest = values[1:]
    assert [m.param_index for m in rest] == list(range(len(params)))
    names = [m.param_id for m in rest]
    assert names == sorted(names) and "MIS_TAKEOFF_ALT" in names
    by_name = {m.param_id: m for m in rest}
    assert by_name["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    mt = by_name["MAV_TYPE"]
    assert mt.param_type == ParamType.INT32
    assert struct.unpack("<i", struct.pack("<f", mt.param_value))[0] == 2  # bytewise
    hash_wire = struct.unpack("<I", struct.pack("<f", values[0].param_value))[0]
    assert hash_wire == params.hash_value()

    # read by name and by index; unknown -> STATUSTEXT only
    c.mav.param_request_read_send(*T, b"MPC_XY_P", -1)
    assert c.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 2.0).param_value == (
        pytest.approx(0.95)
    )
    idx = params.index_of("COM_OF_LOSS_T")
    c.mav.param_request_read_send(*T, b"", idx)
    assert c.recv("PARAM_VALUE", timeout=2.0).param_id == "COM_OF_LOSS_T"
    c.mav.param_request_read_send(*T, b"NO_SUCH_PARAM", -1)
    assert c.recv("STATUSTEXT", lambda m: "unknown param" in m.text, 2.0) is not None
    assert c.recv("PARAM_VALUE", lambda m: m.param_id == "NO_SUCH_PARAM", 0.5) is None

    # set float and int (bytewise); echo, core notified, persisted, reloaded
    c.mav.param_set_send(*T, b"MPC_XY_P", 1.25, ParamType.REAL32)
    echo = c.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 2.0)
    assert echo.param_value == pytest.approx(1.25)
    c.mav.param_set_send(*T, b"COM_OBL_RC_ACT", encode_wire(ParamType.INT32, 4), ParamType.INT32)
    echo = c.recv("PARAM_VALUE", lambda m: m.param_id == "COM_OBL_RC_ACT", 2.0)
    assert struct.unpack("<i", struct.pack("<f", echo.param_value))[0] == 4
    assert ("MPC_XY_P", pytest.approx(1.25)) in core.params_changed
    assert ("COM_OBL_RC_ACT", 4.0) in core.params_changed
    saved = json.loads((tmp_path / f"params_{INSTANCE}.json").read_text())
    assert saved == {"COM_OBL_RC_ACT": 4, "MPC_XY_P": pytest.approx(1.25)}
    reloaded = ParamStore(INSTANCE, tmp_path)
    assert (
        reloaded.get("MPC_XY_P") == pytest.approx(1.25) and reloaded.get_int("COM_OBL_RC_ACT") == 4
    )
    assert reloaded.hash_value() == params.hash_value()

    # NaN and out-of-range are rejected: STATUSTEXT, echo of the unchanged value
    c.mav.param_set_send(*T, b"MPC_XY_P", math.nan, ParamType.REAL32)
    echo = c.recv("PARAM_VALUE", lambda m: m.param_id == "MPC_XY_P", 2.0)
    assert echo.param_value == pytest.approx(1.25)
    c.mav.param_set_send(*T, b"MPC_THR_HOVER", 7.0, ParamType.REAL32)
    assert c.recv("STATUSTEXT", lambda m: "MPC_THR_HOVER" in m.text, 2.0) is not None
    assert params.get("MPC_THR_HOVER") == 0.5
    # PARAM_SET of _HASH_CHECK stops a running list
    # (both frames in one datagram, so that they arrive in the same poll)
    req = M.MAVLink_param_request_list_message(*T).pack(c.mav)
    stop = M.MAVLink_param_set_message(*T, b"_HASH_CHECK", 0, 5).pack(c.mav)
    c.send_raw(bytes(req) + bytes(stop))
    got = c.drain(1.0)
    assert len([m for m in got if m.get_type() == "PARAM_VALUE"]) < len(params)


def test_param_store_types_and_order(tmp_path):
    p = ParamStore(0, tmp_path)
    assert p.names() == sorted(p.names()) and len(p) >= 40
    for name, default in (("MIS_TAKEOFF_ALT", 2.5), ("COM_OF_LOSS_T", 1.0),
                          ("COM_DISARM_LAND", 2.0), ("COM_DISARM_PRFLT", 10.0),
                          ("MPC_THR_HOVER", 0.5), ("MPC_LAND_SPEED", 0.7),
                          ("MPC_TKO_SPEED", 1.5), ("MAV_TYPE", 2), ("MAV_SYS_ID", 1),
                          ("COM_OBL_RC_ACT", 0), ("COM_ARM_WO_GPS", 1)):  # fmt: skip
        assert p.get(name) == pytest.approx(default), name
    assert p.type_of("MAV_TYPE") == ParamType.INT32 and p.type_of("MPC_XY_P") == ParamType.REAL32
    assert not p.set("MAV_TYPE", 2.5) and not p.set("MPC_XY_P", math.inf)
    assert not p.set("NOPE", 1.0)
    assert ParamStore(3, None).get_int("MAV_SYS_ID") == 4
    (tmp_path / "params_1.json").write_text("{not json")
    assert ParamStore(1, tmp_path).get("MPC_XY_P") == pytest.approx(0.95)  # falls back


# ---------------------------------------------------------------- missions


def _items(n: int) -> list[MissionItem]:
    out = [MissionItem(0, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_TAKEOFF, 0, 1,
                       0, 0, 0, math.nan, int(LAT * 1e7), int(LON * 1e7), 5.0)]  # fmt: skip
    for i in range(1, n - 1):
        out.append(MissionItem(i, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_CMD_NAV_WAYPOINT,
                               0, 1, 0, 1.0, 0, math.nan, int((LAT + 1e-4 * i) * 1e7),
                               int(LON * 1e7), 5.0))  # fmt: skip
    out.append(MissionItem(n - 1, M.MAV_FRAME_MISSION, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, 1,
                           0, 0, 0, 0, 0, 0, 0.0))  # fmt: skip
    return out


def _upload(c: Client, items: list[MissionItem], mission_type: int = 0, use_int: bool = True):
    c.mav.mission_count_send(*T, len(items), mission_type)
    while True:
        req = c.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), timeout=3.0)
        assert req is not None
        if req.get_type() == "MISSION_ACK":
            return req
        it = items[req.seq]
        if use_int:
            c.mav.mission_item_int_send(*T, it.seq, it.frame, it.command, it.current,
                                        it.autocontinue, it.param1, it.param2, it.param3,
                                        it.param4, it.x, it.y, it.z, mission_type)  # fmt: skip
        else:
            c.mav.mission_item_send(*T, it.seq, it.frame, it.command, it.current,
                                    it.autocontinue, it.param1, it.param2, it.param3, it.param4,
                                    it.x * 1e-7, it.y * 1e-7, it.z, mission_type)  # fmt: skip


def _download(c: Client, mission_type: int = 0, use_int: bool = True) -> list:
    c.mav.mission_request_list_send(*T, mission_type)
    cnt = c.recv("MISSION_COUNT", timeout=3.0)
    assert cnt is not None and cnt.mission_type == mission_type
    out = []
    for seq in range(cnt.count):
        if use_int:
            c.mav.mission_request_int_send(*T, seq, mission_type)
            out.append(c.recv("MISSION_ITEM_INT", lambda m, s=seq: m.seq == s, 3.0))
        else:
            c.mav.mission_request_send(*T, seq, mission_type)
            out.append(c.recv("MISSION_ITEM", lambda m, s=seq: m.seq == s, 3.0))
    if cnt.count:
        c.mav.mission_ack_send(*T, 0, mission_type)
    return out


def test_mission_upload_download_clear_round_trip(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    items = _items(6)
    ack = _upload(c, items)
    assert ack.type == M.MAV_MISSION_ACCEPTED and ack.mission_type == 0
    assert [(i.command, i.x, i.y, i.z) for i in core.mission] == [
        (i.command, i.x, i.y, i.z) for i in items
    ]
    got = _download(c)
    assert [(m.seq, m.frame, m.command, m.x, m.y, m.z) for m in got] == [
        (i.seq, i.frame, i.command, i.x, i.y, i.z) for i in items
    ]
    assert got[0].current == 1 and all(m.current == 0 for m in got[1:])
    # legacy float protocol, both ways
    core.mission = []
    ack = _upload(c, items[:4], use_int=False)
    assert ack.type == M.MAV_MISSION_ACCEPTED
    # float32 latitude: one ulp at 47 deg is about 38e-7 deg
    assert [i.x for i in core.mission] == pytest.approx([i.x for i in items[:4]], abs=40)
    got = _download(c, use_int=False)
    assert got[1].x == pytest.approx(items[1].x * 1e-7, abs=1e-6)
    # clear
    c.mav.mission_clear_all_send(*T, 0)
    ack = c.recv("MISSION_ACK", timeout=2.0)
    assert ack.type == M.MAV_MISSION_ACCEPTED and core.mission == []
    assert _download(c) == []
    # fence and rally: stored, answered
    corners = ((1e-3, 1e-3), (1e-3, -1e-3), (-1e-3, -1e-3), (-1e-3, 1e-3))
    fence = [MissionItem(i, M.MAV_FRAME_GLOBAL_INT, 5001, 0, 1, 4, 0, 0, 0,
                         int((LAT + d[0]) * 1e7), int((LON + d[1]) * 1e7), 0.0, 1)
             for i, d in enumerate(corners)]  # fmt: skip
    assert _upload(c, fence, mission_type=1).type == M.MAV_MISSION_ACCEPTED
    assert len(_download(c, mission_type=1)) == 4
    assert _download(c, mission_type=2) == []


def test_mission_upload_retransmits_and_rejects_bad_items(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    c.mav.mission_count_send(*T, 2, 0)
    first = c.recv("MISSION_REQUEST_INT", lambda m: m.seq == 0, 2.0)
    again = c.recv("MISSION_REQUEST_INT", lambda m: m.seq == 0, 2.0)  # unanswered: re-requested
    assert first is not None and again is not None
    # out of sequence item -> INVALID_SEQUENCE
    c.mav.mission_item_int_send(*T, 1, 6, 16, 0, 1, 0, 0, 0, 0, int(LAT * 1e7), int(LON * 1e7),
                                5.0, 0)  # fmt: skip
    assert c.recv("MISSION_ACK", timeout=2.0).type == M.MAV_MISSION_INVALID_SEQUENCE
    # unsupported frame -> UNSUPPORTED_FRAME, upload aborted, old mission kept
    c.mav.mission_item_int_send(*T, 0, M.MAV_FRAME_BODY_FRD, 16, 0, 1, 0, 0, 0, 0, 0, 0, 5.0, 0)
    assert c.recv("MISSION_ACK", timeout=2.0).type == M.MAV_MISSION_UNSUPPORTED_FRAME
    assert ("set_mission", 2) not in core.calls
    c.mav.mission_count_send(*T, 5000, 0)
    assert c.recv("MISSION_ACK", timeout=2.0).type == M.MAV_MISSION_NO_SPACE
    # a download request out of sequence aborts with ERROR
    assert _upload(c, _items(4)).type == M.MAV_MISSION_ACCEPTED
    c.mav.mission_request_list_send(*T, 0)
    assert c.recv("MISSION_COUNT", timeout=2.0).count == 4
    c.mav.mission_request_int_send(*T, 3, 0)
    assert c.recv("MISSION_ACK", timeout=2.0).type == M.MAV_MISSION_ERROR


def test_mission_current_set_current_and_item_reached(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    assert _upload(c, _items(5)).type == M.MAV_MISSION_ACCEPTED
    mc = c.recv("MISSION_CURRENT", lambda m: m.total == 5, 3.0)
    assert mc.seq == 0 and mc.mission_state == M.MISSION_STATE_NOT_STARTED
    c.mav.mission_set_current_send(*T, 2)
    assert c.recv("MISSION_CURRENT", lambda m: m.seq == 2, 2.0) is not None
    c.mav.mission_set_current_send(*T, 99)
    assert c.recv("STATUSTEXT", lambda m: "out of bounds" in m.text, 2.0) is not None
    c.command_long(M.MAV_CMD_MISSION_START, 0, target=T)
    assert c.ack(M.MAV_CMD_MISSION_START).result == M.MAV_RESULT_ACCEPTED
    assert core.calls[-1] == ("mission_start", 0)
    core.reached.append(2)
    assert c.recv("MISSION_ITEM_REACHED", lambda m: m.seq == 2, 2.0) is not None
    mc = c.recv("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_ACTIVE, 3.0)
    assert mc is not None and mc.mission_mode == 1
    # the last item reached: COMPLETE (what MAVSDK's is_mission_finished waits for)
    core.reached.append(4)
    assert c.recv("MISSION_ITEM_REACHED", lambda m: m.seq == 4, 2.0) is not None
    mc = c.recv("MISSION_CURRENT", lambda m: m.mission_state == M.MISSION_STATE_COMPLETE, 3.0)
    assert mc is not None
    # a new current item (or a new mission) starts over
    c.mav.mission_set_current_send(*T, 1)
    mc = c.recv("MISSION_CURRENT", lambda m: m.seq == 1, 2.0)
    assert mc is not None and mc.mission_state == M.MISSION_STATE_ACTIVE


# ---------------------------------------------------------------- offboard


def test_set_attitude_target_decoded_and_validated(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    q = [math.cos(0.1), math.sin(0.1), 0.0, 0.0]
    c.mav.set_attitude_target_send(0, SYSID, 1, 7, q, 0, 0, 0, 0.6)  # MAVSDK's mask
    c.mav.set_attitude_target_send(0, SYSID, 1, 128, [1, 0, 0, 0], 0.1, -0.2, 0.3, 0.5)
    c.mav.set_attitude_target_send(0, 0, 0, 7 | 64, q, 0, 0, 0, 0.0)  # broadcast, no thrust
    c.drain(0.3)
    att = [o for o in core.offboard if o[0] == "att"]
    assert len(att) == 3
    assert att[0][2] == pytest.approx(tuple(q)) and att[0][3] == (None, None, None)
    assert att[0][4] == pytest.approx(0.6)
    assert att[1][2] is None and att[1][3] == pytest.approx((0.1, -0.2, 0.3))
    assert att[2][4] is None
    # invalid: NaN quaternion, thrust out of range, nothing to control, wrong target
    c.mav.set_attitude_target_send(0, SYSID, 1, 7, [math.nan, 0, 0, 0], 0, 0, 0, 0.5)
    c.mav.set_attitude_target_send(0, SYSID, 1, 7, q, 0, 0, 0, 1.5)
    c.mav.set_attitude_target_send(0, SYSID, 1, 7, q, 0, 0, 0, math.inf)
    c.mav.set_attitude_target_send(0, SYSID, 1, 128 | 7, q, 0, 0, 0, 0.5)
    c.mav.set_attitude_target_send(0, SYSID + 1, 1, 7, q, 0, 0, 0, 0.5)
    texts = [m.text for m in c.drain(1.0) if m.get_type() == "STATUSTEXT"]
    assert len([o for o in core.offboard if o[0] == "att"]) == 3
    assert any("quaternion not finite" in t for t in texts)
    assert any("thrust not finite or out of" in t for t in texts)
    assert any("no attitude or rate in target" in t for t in texts)
    # the same reason is announced once, not per message
    for _ in range(20):
        c.mav.set_attitude_target_send(0, SYSID, 1, 7, [math.nan, 0, 0, 0], 0, 0, 0, 0.5)
    texts = [m.text for m in c.drain(1.0) if m.get_type() == "STATUSTEXT"]
    assert not any("quaternion not finite" in t for t in texts)


def test_set_attitude_target_thrust_body_extension(env):
    """THRUST_BODY_SET (32) reads thrust_body from the raw frame (bundled dialect lacks it)."""
    ep, core, params, loop, client = env
    c = api_client(client)
    msg = M.MAVLink_set_attitude_target_message(0, SYSID, 1, 7 | 32, [1, 0, 0, 0], 0, 0, 0, 0.0)
    buf = bytearray(msg.pack(c.mav))
    payload = bytes(buf[10 : 10 + buf[1]]).ljust(39, b"\0") + struct.pack("<3f", 0.0, 0.0, -0.7)
    frame = M.MAVLink_header(82, 0, 0, len(payload), 0, 255, 190).pack()
    crc = M.x25crc(frame[1:] + payload)
    crc.accumulate(bytes([M.MAVLink_set_attitude_target_message.crc_extra]))
    c.send_raw(frame + payload + struct.pack("<H", crc.crc))
    c.drain(0.3)
    att = [o for o in core.offboard if o[0] == "att"]
    assert att and att[-1][4] == pytest.approx(0.7)


def test_set_position_target_local_ned_masks(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    nan = math.nan
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 1, 2552, 1, 2, -3, 0, 0, 0, 0, 0, 0,
                                             0.5, 0)  # fmt: skip
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 1, 1479, nan, nan, nan, 1, 0, -0.5,
                                             0, 0, 0, nan, 0.2)  # fmt: skip
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 8, 0b110111000111, 0, 0, 0, 1.0, 0, 0,
                                             0, 0, 0, 0, 0)  # BODY_NED velocity  # fmt: skip
    c.drain(0.3)
    pos = [o for o in core.offboard if o[0] == "pos"]
    assert len(pos) == 3
    assert pos[0][2] == (1.0, 2.0, -3.0) and pos[0][3] == (None, None, None)
    assert pos[0][5] == pytest.approx(0.5) and pos[0][6] is None
    assert pos[1][2] == (None, None, None) and pos[1][3] == (1.0, 0.0, -0.5)
    assert pos[1][5] is None and pos[1][6] == pytest.approx(0.2)
    # body forward 1 m/s at yaw 0.5 rad -> north cos, east sin
    assert pos[2][3][:2] == pytest.approx((math.cos(0.5), math.sin(0.5)))
    # rejected: global frame, nothing used, NaN used value, force with acceleration
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 6, 2552, 1, 2, -3, 0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 1, 0xFFF, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 1, 2552, nan, 2, -3, 0, 0, 0, 0, 0, 0,
                                             0, 0)  # fmt: skip
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 1, 512 | 0b111111, 0, 0, 0, 0, 0, 0,
                                             1, 0, 0, 0, 0)  # fmt: skip
    c.mav.set_position_target_local_ned_send(0, SYSID, 1, 1, 2552, 1e9, 2, -3, 0, 0, 0, 0, 0, 0,
                                             0, 0)  # fmt: skip
    texts = [m.text for m in c.drain(1.0) if m.get_type() == "STATUSTEXT"]
    assert len([o for o in core.offboard if o[0] == "pos"]) == 3
    for needle in ("unsupported coordinate frame", "no position, velocity or acceleration",
                   "position not finite or out of range", "force setpoints"):  # fmt: skip
        assert any(needle in t for t in texts), (needle, texts)


# ---------------------------------------------------------------- time, statustext


def test_timesync_and_system_time(env):
    ep, core, params, loop, client = env
    c = api_client(client)
    c.mav.timesync_send(0, 123456789)
    ts = c.recv("TIMESYNC", lambda m: m.ts1 == 123456789 and m.tc1 != 0, 2.0)
    assert ts is not None and abs(ts.tc1 - loop.now_usec * 1000) < 2e9
    st = c.recv("SYSTEM_TIME", timeout=3.0)
    assert st.time_unix_usec > 1.6e15 and st.time_boot_ms > 0


@pytest.mark.xdist_group("udp-14550")  # binds the GCS port: one such test at a time
def test_core_statustext_on_both_links_and_chunked(env):
    ep, core, params, loop, client = env
    api = api_client(client)
    gcs = client(bind_port=GCS_REMOTE)
    assert gcs.recv("HEARTBEAT", lambda m: m.get_srcSystem() == SYSID, timeout=3.0) is not None
    core.statustexts.append((M.MAV_SEVERITY_WARNING, "Failsafe: offboard lost, holding"))
    long_text = "Battery low: " + "x" * 80
    core.statustexts.append((M.MAV_SEVERITY_CRITICAL, long_text))
    for c in (api, gcs):
        s = c.recv("STATUSTEXT", lambda m: m.get_srcSystem() == SYSID
                   and m.text.startswith("Failsafe"), 2.0)  # fmt: skip
        assert s is not None and s.severity == M.MAV_SEVERITY_WARNING
        parts = [c.recv("STATUSTEXT", lambda m, k=k: m.get_srcSystem() == SYSID
                        and m.chunk_seq == k and m.id != 0, 2.0) for k in range(2)]  # fmt: skip
        assert all(parts) and parts[0].id == parts[1].id
        assert (parts[0].text + parts[1].text) == long_text


@pytest.mark.parametrize("speed", [1.0, 8.0])
def test_stream_rates_are_in_autopilot_time_at_any_speed(tmp_path, speed):
    """The same rates per simulated second whether the loop runs at 1x or 8x real time."""
    ep, core, params = make_endpoint(INSTANCE, tmp_path)
    loop = Loop(ep, core, speed=speed).start()
    c = Client(bind_port=API_REMOTE)
    try:
        assert c.recv("HEARTBEAT", timeout=3.0) is not None
        assert _rate_hz(c, "ATTITUDE", 100) == pytest.approx(100.0, rel=0.05)
        assert _rate_hz(c, "LOCAL_POSITION_NED", 30) == pytest.approx(30.0, rel=0.05)
        assert _rate_hz(c, "ATTITUDE_TARGET", 10) == pytest.approx(10.0, rel=0.05)
    finally:
        loop.stop()
        c.close()
        ep.close()
    assert not loop.errors, loop.errors


def test_ftp_requests_fail_fast(env):
    """FTP is announced (PX4's capabilities) but there are no files: clients get a NAK at once."""
    ep, core, params, loop, client = env
    c = api_client(client)
    path = b"/etc/extras/component_general.json.xz"
    req = struct.pack("<HBBBBBBI", 7, 0, 4, len(path), 0, 0, 0, 0) + path  # OpenFileRO
    c.mav.file_transfer_protocol_send(0, SYSID, 1, list(req.ljust(251, b"\0")))
    m = c.recv("FILE_TRANSFER_PROTOCOL", timeout=2.0)
    assert m is not None
    seq, _session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(m.payload))
    assert (seq, opcode, size, req_opcode) == (8, 129, 1, 4)  # NAK of OpenFileRO
    assert bytes(m.payload)[12] == 10  # FileNotFound
    reset = struct.pack("<HBBBBBBI", 9, 0, 2, 0, 0, 0, 0, 0)
    c.mav.file_transfer_protocol_send(0, SYSID, 1, list(reset.ljust(251, b"\0")))
    m = c.recv("FILE_TRANSFER_PROTOCOL", timeout=2.0)
    assert struct.unpack_from("<HBB", bytes(m.payload))[2] == 128  # ACK


def test_streams_continue_after_the_clock_goes_back(tmp_path):
    """A restarted simulator restarts the autopilot clock: telemetry must not stall."""
    ep, core, params = make_endpoint(INSTANCE, tmp_path)
    c = Client(bind_port=API_REMOTE)
    try:
        for t in range(1_000_000, 60_000_000, 4000):  # one minute of autopilot time
            core.now_usec = t
            ep.poll(t)
        c.drain(0.2)
        for t in range(4000, 2_000_000, 4000):  # the clock starts again near zero
            core.now_usec = t
            ep.poll(t)
        got = [m.get_type() for m in c.drain(0.3)]
        assert got.count("HEARTBEAT") >= 2 and got.count("ATTITUDE") > 100
    finally:
        c.close()
        ep.close()


def test_airframe_sets_mpc_thr_hover_as_its_hover_command(tmp_path):
    """MPC_THR_HOVER reads the hover thrust the core flies with (the airframe's hover command,
    set as a default as PX4's ``param set-default`` does); a value the user set and saved stays."""
    from quadsil.autopilot.flight.core import FlightCore
    from quadsil.vehicle.flight_vehicle import flight_airframe

    for name in ("iris", "x500"):
        hover = flight_airframe(name).hover_command()
        params = ParamStore(0, tmp_path / name)
        core = FlightCore(params, 0, airframe=name)
        assert params.get("MPC_THR_HOVER") == pytest.approx(hover) == core.posctl.hover_thrust
    assert flight_airframe("iris").hover_command() == pytest.approx(0.705, abs=0.001)
    params = ParamStore(0, tmp_path / "user")
    assert params.set("MPC_THR_HOVER", 0.625)
    reloaded = ParamStore(0, tmp_path / "user")
    core = FlightCore(reloaded, 0, airframe="iris")
    assert reloaded.get("MPC_THR_HOVER") == 0.625 == core.posctl.hover_thrust
