"""The HIL server on a real loopback TCP socket against scripted pymavlink peers.

Sensors and actuators on the wire, determinism (time only moves on actuator answers) and
bad input. The server runs in a thread of the
test process; every test stops it and joins the thread.
"""

from __future__ import annotations

import contextlib
import logging
import math
import select
import socket
import struct
import threading
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.hil_messages import (
    FIELDS_BARO,
    FIELDS_IMU,
    FIELDS_MAG,
)
from quadsil.bridge.simulator_link.hil_peer import (
    HilPeer,
    constant_policy,
)
from quadsil.bridge.simulator_link.hil_server import (
    DEFAULT_LOCKSTEP_UTC_START_USEC,
    ClockMode,
    HilConfig,
    HilServer,
    ServerStop,
)
from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe
from quadsil.vehicle.ground import ContactState

IRIS = flight_airframe("iris")
STEP_US = 4000


def make_vehicle(seed: int = 0) -> FlightVehicle:
    return FlightVehicle(FlightVehicleConfig(airframe=IRIS, seed=seed))


@contextlib.contextmanager
def serving(vehicle: FlightVehicle | None = None, **cfg):
    """A HIL server on an ephemeral loopback port in a thread; always stopped and joined."""
    srv = HilServer(vehicle or make_vehicle(), HilConfig(port=0, **cfg))
    srv.bind()
    result: list = []
    th = threading.Thread(target=lambda: result.append(srv.run()), daemon=True)
    th.start()
    try:
        yield srv
    finally:
        srv.stop()
        th.join(timeout=10)
        assert not th.is_alive(), "HIL server thread did not stop"
        srv.result = result[0] if result else None


def collect(port: int, n: int, policy=None) -> tuple[list, HilPeer]:
    """Answer n sensors; returns every decoded message and the (connected) peer."""
    msgs: list = []
    peer = HilPeer(port, policy, keep=msgs.append)
    res = peer.run(max_answers=n, timeout_s=10)
    assert res.answers == n
    return msgs, peer


def of_type(msgs, name):
    return [m for m in msgs if m.get_type() == name]


def wait_until(cond, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError("condition not met in time")
        time.sleep(0.002)


def hover_in_air(v: FlightVehicle, z: float = 10.0) -> float:
    v.set_pose((0.0, 0.0, z), (1.0, 0.0, 0.0, 0.0),
               rotor_speed_rad_s=[IRIS.hover_speed_rad_s()] * 4)
    return IRIS.hover_command()


# ------------------------------------------------------------------ point 1: sensors


def test_at_rest_sensors_on_the_wire():
    with serving() as srv:
        msgs, peer = collect(srv.port, 1000)  # 4 s, disarmed
        peer.close()
    sensors = of_type(msgs, "HIL_SENSOR")
    assert len(sensors) >= 1000
    times = [m.time_usec for m in sensors]
    assert times[0] == STEP_US and np.all(np.diff(times) == STEP_US)
    assert all(m.id == 0 for m in sensors)
    acc = np.array([(m.xacc, m.yacc, m.zacc) for m in sensors])
    gyro = np.array([(m.xgyro, m.ygyro, m.zgyro) for m in sensors])
    assert acc.mean(axis=0) == pytest.approx((0.0, 0.0, -9.81), abs=0.03)  # FRD
    assert gyro.mean(axis=0) == pytest.approx((0.0, 0.0, 0.0), abs=0.003)
    # noise above PX4's instance-0 quantisation (g/2048, 2000 dps/32768): never STALE
    assert acc.std(axis=0).min() > 0.02 and gyro.std(axis=0).min() > 0.002
    # fields_updated: IMU every step, mag at 100 Hz, baro at 50 Hz, only whole groups
    fields = np.array([m.fields_updated for m in sensors])
    assert np.all(fields & FIELDS_IMU == FIELDS_IMU)
    assert set(np.unique(fields)) <= {63, 63 | 448, 63 | 6656, 63 | 448 | 6656}
    assert np.count_nonzero(fields & FIELDS_MAG) == pytest.approx(400, abs=2)
    assert np.count_nonzero(fields & FIELDS_BARO) == pytest.approx(200, abs=2)
    baro = [m for m in sensors if m.fields_updated & FIELDS_BARO]
    assert np.mean([m.abs_pressure for m in baro]) == pytest.approx(955.98, abs=0.05)  # hPa
    assert np.mean([m.temperature for m in baro]) == pytest.approx(11.8, abs=0.1)
    assert np.std([m.abs_pressure for m in baro]) > 0.005
    # magnetic field for PX4's Zurich home, via the true attitude (nose east at rest)
    mag = np.array([(m.xmag, m.ymag, m.zmag) for m in sensors if m.fields_updated & FIELDS_MAG])
    gt = of_type(msgs, "HIL_STATE_QUATERNION")[-1]
    w, x, y, z = gt.attitude_quaternion
    r_ned_frd = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])
    b_ned = r_ned_frd @ mag.mean(axis=0)
    # WMM2025 at Zurich (PX4's table: 0.482 G, declination 3.41, inclination 63.2 deg)
    assert np.linalg.norm(b_ned) == pytest.approx(0.483, abs=0.005)
    assert math.degrees(math.atan2(b_ned[1], b_ned[0])) == pytest.approx(3.42, abs=0.5)
    incl = math.degrees(math.atan2(b_ned[2], math.hypot(b_ned[0], b_ned[1])))
    assert incl == pytest.approx(63.5, abs=0.5)
    # heading 90 deg (east) in NED; at home, level
    roll, pitch, yaw = _euler(gt.attitude_quaternion)
    assert (roll, pitch) == pytest.approx((0.0, 0.0), abs=1e-6)
    assert math.degrees(yaw) == pytest.approx(90.0, abs=1e-4)  # float32 on the wire
    assert gt.lat == 473977420 and gt.lon == 85455940 and gt.alt == 488000
    assert gt.zacc == 0  # at rest: no acceleration in NED (m/s^2 * 1000)


def _euler(q):
    w, x, y, z = q
    return (
        math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)),
        math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x)))),
        math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)),
    )


def test_hil_gps_fields():
    with serving() as srv:
        msgs, peer = collect(srv.port, 500)
        peer.close()
    gps = of_type(msgs, "HIL_GPS")
    assert len(gps) == 20  # 10 Hz over 2 s
    g = gps[-1]
    assert g.fix_type == 3 and g.satellites_visible == 10
    assert (g.eph, g.epv) == (30, 40)  # accuracy in cm, never 65535
    assert abs(g.lat - 473977420) < 50 and abs(g.lon - 85455940) < 50  # within ~0.5 m
    assert abs(g.alt - 488000) < 500
    # UTC Unix microseconds: lockstep default start 2026-01-01 + simulated time
    assert gps[1].time_usec - gps[0].time_usec == 100_000
    assert gps[0].time_usec == 1_767_225_600_000_000
    assert 0 <= g.cog < 36000 and g.vel < 100


def test_known_body_rotation_gives_frd_gyro_signs():
    v = make_vehicle()
    # Roll right 0.5, pitch nose-up 0.3, yaw clockwise (seen from above) 0.2 rad/s:
    # FRD (0.5, 0.3, 0.2) = FLU (0.5, -0.3, -0.2).
    v.set_pose((0, 0, 50.0), (1.0, 0, 0, 0), rate_flu_rad_s=(0.5, -0.3, -0.2))
    with serving(v) as srv:
        msgs, peer = collect(srv.port, 25)
        peer.close()
    s = of_type(msgs, "HIL_SENSOR")[:25]
    gyro = np.mean([(m.xgyro, m.ygyro, m.zgyro) for m in s], axis=0)
    assert gyro == pytest.approx((0.5, 0.3, 0.2), abs=0.02)
    gt = of_type(msgs, "HIL_STATE_QUATERNION")[0]
    assert (gt.rollspeed, gt.pitchspeed, gt.yawspeed) == pytest.approx((0.5, 0.3, 0.2), abs=1e-6)


def test_known_motor_command_gives_thrust_and_yaw_torque():
    v = make_vehicle()
    u = [0.3, 0.4, 0.5, 0.6]  # below the weight: stays on the ground
    with serving(v) as srv:
        _, peer = collect(srv.port, 250, constant_policy(u, True))
        assert srv.commands == pytest.approx(u, rel=1e-6) and srv.armed  # float32 wire
        peer.close()
    w = [100 + 1000 * c for c in u]  # Gazebo iris: omega = 100 + 1000 u when armed
    thrust = [5.84e-6 * x * x for x in w]
    assert v.rotors.speed_rad_s == pytest.approx(w, rel=1e-6)
    assert v.rotors.thrust_n == pytest.approx(thrust, rel=1e-6)
    spin = [1, 1, -1, -1]  # Motor1, 2 CCW; 3, 4 CW
    assert v.rotors.yaw_torque_flu_nm == pytest.approx(
        [-s * 0.06 * t for s, t in zip(spin, thrust)], rel=1e-6
    )
    assert v.contact is ContactState.LANDED


def test_ccw_pair_stronger_yaws_clockwise_positive_frd():
    # PX4's motor numbering: CCW motors (0, 1) stronger -> gyro z in FRD positive.
    v = make_vehicle()
    u = hover_in_air(v)
    with serving(v) as srv:
        msgs, peer = collect(srv.port, 125, constant_policy([u + 0.05, u + 0.05, u - 0.05,
                                                             u - 0.05], True))
        peer.close()
    s = of_type(msgs, "HIL_SENSOR")[-10:]
    assert np.mean([m.zgyro for m in s]) > 0.2
    assert of_type(msgs, "HIL_STATE_QUATERNION")[-1].yawspeed > 0.2
    # (iris's rear arms are shorter: the same imbalance also rolls it left, as in Gazebo)


def test_hover_command_holds_altitude():
    v = make_vehicle()
    u = hover_in_air(v)
    with serving(v) as srv:
        msgs, peer = collect(srv.port, 1250, constant_policy([u] * 4, True))  # 5 s
        peer.close()
    assert v.body.x[2] == pytest.approx(10.0, abs=0.05)
    gt = of_type(msgs, "HIL_STATE_QUATERNION")
    assert max(abs(m.alt - 498000) for m in gt) < 50  # mm
    assert v.contact is ContactState.AIRBORNE


def test_disarmed_vehicle_sits_still_whatever_the_controls():
    v = make_vehicle()
    x0 = list(v.body.x)
    with serving(v) as srv:
        msgs, peer = collect(srv.port, 500, constant_policy([1.0] * 4, False))
        assert not srv.armed
        peer.close()
    assert v.body.x == x0 and v.rotors.speed_rad_s.tolist() == [0.0] * 4
    acc = np.mean([(m.xacc, m.yacc, m.zacc) for m in of_type(msgs, "HIL_SENSOR")], axis=0)
    assert acc == pytest.approx((0.0, 0.0, -9.81), abs=0.05)


# ------------------------------------------------------------------ point 2: determinism, time


def _scripted(msg):
    k = msg.time_usec // STEP_US
    if k < 60:
        return [0.0] * 4, False
    u = IRIS.hover_command() + 0.08
    return [u + 0.02 * math.sin(0.05 * k), u, u - 0.01 * math.cos(0.03 * k), u], True


def _lockstep_stream(seed: int, steps: int = 800) -> bytes:
    with serving(make_vehicle(seed), max_steps=steps) as srv:
        peer = HilPeer(srv.port, _scripted, record=True)
        res = peer.run(max_answers=10**9, timeout_s=10)  # until the server closes the link
        peer.close()
        wait_until(lambda: srv.stats.steps == steps)
    assert res.answers == steps
    return bytes(res.raw)


def test_two_lockstep_runs_give_byte_identical_streams():
    a = _lockstep_stream(5)
    b = _lockstep_stream(5)
    assert len(a) > 100_000
    assert a == b
    assert _lockstep_stream(6) != a


def test_time_moves_only_on_actuator_answers(caplog):
    caplog.set_level(logging.WARNING, logger="quadsil.bridge.simulator_link.hil_server")
    v = make_vehicle()
    with serving(v, stall_timeout_s=0.2) as srv:
        peer = HilPeer(srv.port)
        assert peer.run(max_answers=100, timeout_s=5).answers == 100
        wait_until(lambda: srv.stats.steps == 100)
        time.sleep(0.6)  # no answers: nothing may move
        assert srv.stats.steps == 100 and v.time_us == 100 * STEP_US
        assert srv.stats.stalls == 1
        assert any("lockstep stall" in r.getMessage() for r in caplog.records)
        res = peer.run(max_answers=50, timeout_s=5)  # answers come again: it resumes
        assert res.answers == 50
        wait_until(lambda: srv.stats.steps == 150)
        assert v.time_us == 150 * STEP_US
        assert any("lockstep resumed" in r.getMessage() for r in caplog.records)
        peer.close()


def test_boot_streams_at_real_time_pace_before_the_first_answer():
    with serving() as srv:
        sock = socket.create_connection(("127.0.0.1", srv.port))
        mav = mavlink2.MAVLink(None)
        n = 0
        t_end = time.monotonic() + 0.5
        while time.monotonic() < t_end:
            r, _, _ = select.select([sock], [], [], 0.05)
            if r:
                for m in mav.parse_buffer(sock.recv(65536)) or []:
                    n += m.get_type() == "HIL_SENSOR"
        sock.close()
    assert 60 <= n <= 140  # 250 Hz wall pace for 0.5 s, not as fast as possible


def test_quiet_boot_sends_the_clock_in_leaps_without_sensors_at_real_time_pace():
    """PX4 starts its modules on the wall clock: in the quiet boot the clock moves in 100 ms
    leaps of HIL_SENSORs with no sensor group and no HIL_GPS goes out, at real-time pace even
    when answered at once; the first sample comes at the fixed time after it."""
    with serving(quiet_boot_usec=200_000) as srv:
        wall0 = time.monotonic()
        msgs, peer = collect(srv.port, 20)  # answered at once, as PX4 answers while disarmed
        wall = time.monotonic() - wall0
        peer.close()
    sensors = of_type(msgs, "HIL_SENSOR")
    assert [m.time_usec for m in sensors[:3]] == [100_000, 200_000, 204_000]
    assert sensors[0].fields_updated == sensors[1].fields_updated == 0
    assert sensors[2].fields_updated & 0x3F == 0x3F
    gps = of_type(msgs, "HIL_GPS")
    assert gps and all(m.time_usec >= DEFAULT_LOCKSTEP_UTC_START_USEC + 200_000 for m in gps)
    assert wall >= 0.16  # the quiet boot's 0.2 s at real-time pace, not as fast as answered


def test_reconnect_resets_the_link_and_time_goes_on():
    with serving() as srv:
        m1, p1 = collect(srv.port, 50)
        p1.close()
        m2, p2 = collect(srv.port, 50)
        p2.close()
        assert srv.stats.connections == 2
    t1 = [m.time_usec for m in of_type(m1, "HIL_SENSOR")]
    t2 = [m.time_usec for m in of_type(m2, "HIL_SENSOR")]
    assert t2[0] > t1[-1] - STEP_US and np.all(np.diff(t2) == STEP_US)


# ------------------------------------------------------------------ point 5: bad input


def _frame_v2(msgid: int, payload: bytes, seq: int, crc_ok: bool = True) -> bytes:
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, seq, 1, 1,
                         msgid & 0xFFFF, msgid >> 16)
    crc = 0x1234 if not crc_ok else 0
    return header + payload + struct.pack("<H", crc)


def test_bad_input_10000_frames_leave_it_running(caplog):
    caplog.set_level(logging.WARNING, logger="quadsil.bridge.simulator_link.hil_server")
    rng = np.random.default_rng(11)
    with serving(stall_timeout_s=5.0) as srv:
        # peers that connect and vanish, some mid-frame
        for i in range(20):
            s = socket.create_connection(("127.0.0.1", srv.port))
            if i % 2:
                s.sendall(b"\xfd\x51\x00\x00")
            s.close()
        peer = HilPeer(srv.port)
        peer.connect()
        sock = peer.sock
        mav = mavlink2.MAVLink(None)
        mav.robust_parsing = True
        sent = {"random": 0, "bad_crc": 0, "unknown": 0, "nan": 0, "range": 0}
        last_answer = b""
        total = 0
        while total < 10_000:
            r, _, _ = select.select([sock], [], [], 0.004)
            if not r:
                # The answer was swallowed by a fake header in the junk: 280 zero bytes
                # complete any pending frame (longest MAVLink 2 frame), then answer again.
                sock.sendall(bytes(280) + last_answer)
                continue
            sensors = [m for m in mav.parse_buffer(sock.recv(65536)) or []
                       if m.get_type() == "HIL_SENSOR"]
            if not sensors:
                continue
            m = sensors[-1]
            junk = []
            for _ in range(5):
                kind = rng.integers(5)
                if kind == 0:
                    junk.append(rng.bytes(int(rng.integers(1, 60))))
                    sent["random"] += 1
                elif kind == 1:
                    good = peer.answer(m, [0.9] * 4, True)
                    junk.append(good[:-2] + bytes([good[-2] ^ 0xFF, good[-1]]))
                    sent["bad_crc"] += 1
                elif kind == 2:
                    junk.append(_frame_v2(int(rng.integers(20000, 2**24)),
                                          rng.bytes(int(rng.integers(0, 40))), total % 256))
                    sent["unknown"] += 1
                elif kind == 3:
                    junk.append(peer.answer(m, [math.nan, 0.5, math.inf, 0.5], True))
                    sent["nan"] += 1
                else:
                    junk.append(peer.answer(m, [5.0, -0.4, 0.5, 2.0], True))
                    sent["range"] += 1
                total += 1
            last_answer = peer.answer(m, [0.1] * 4, True)
            sock.sendall(b"".join(junk) + last_answer)
        assert srv.stats.steps > 1000
        # The server is alive and still applies good commands, clamps and ignores.
        steps = srv.stats.steps
        msgs, _ = collect_after(peer, mav, 20, constant_policy([5.0, -0.4, 0.5, 0.5], True))
        assert srv.commands == [1.0, 0.0, 0.5, 0.5]
        collect_after(peer, mav, 5, lambda m: ([math.nan] * 4, False))
        assert srv.commands == [1.0, 0.0, 0.5, 0.5] and srv.armed  # NaN message ignored
        wait_until(lambda: srv.stats.steps >= steps + 25)
        peer.close()
        st = srv.stats
        assert st.connections == 21
        assert st.bad_frames > 1000 and st.unknown_messages > 1000
        # (a few valid frames are eaten by a preceding fake header, as on any MAVLink link)
        assert st.nan_commands > 0.8 * sent["nan"] and st.clamped_commands > 0.8 * sent["range"]
    text = "\n".join(r.getMessage() for r in caplog.records)
    assert "bad data" in text and "unknown message" in text and "non-finite" in text
    assert sum(sent.values()) == total >= 10_000


def collect_after(peer: HilPeer, mav, n: int, policy):
    """Answer n more sensors on an already running link with ``policy``."""
    sock = peer.sock
    got = []
    answered = 0
    deadline = time.monotonic() + 10
    while answered < n and time.monotonic() < deadline:
        r, _, _ = select.select([sock], [], [], 0.05)
        if not r:
            continue
        for m in mav.parse_buffer(sock.recv(65536)) or []:
            got.append(m)
            if m.get_type() == "HIL_SENSOR":
                controls, armed = policy(m)
                sock.sendall(peer.answer(m, controls, armed))
                answered += 1
    assert answered == n
    time.sleep(0.05)  # let the server take the last answer
    return got, answered


# ------------------------------------------------------------------ real-time mode


def test_realtime_holds_last_command_on_actuator_timeout(caplog):
    caplog.set_level(logging.WARNING, logger="quadsil.bridge.simulator_link.hil_server")
    v = make_vehicle()
    with serving(v, mode=ClockMode.REALTIME, actuator_timeout_s=0.1) as srv:
        _, peer = collect(srv.port, 100, constant_policy([0.5] * 4, True))
        t_silent = v.time_us
        time.sleep(0.5)  # the autopilot goes quiet but stays connected
        assert v.time_us > t_silent + 50 * STEP_US  # real time goes on
        assert srv.commands == [0.5] * 4 and srv.armed
        assert v.rotors.speed_rad_s == pytest.approx([600.0] * 4, rel=1e-6)  # not zero thrust
        assert srv.stats.actuator_timeouts > 0
        peer.close()
    assert any("holding the last command" in r.getMessage() for r in caplog.records)


def test_max_steps_stops_the_server():
    with serving(max_steps=10) as srv:
        _, peer = collect(srv.port, 10)
        wait_until(lambda: srv.stats.steps == 10)
        peer.close()
    assert srv.result is ServerStop.MAX_STEPS


def test_boot_then_lockstep_like_px4():
    """PX4 boots on the wall clock: it reads sensors for a while without answering, then
    answers (late, for an old time_usec first); from then on one step per answer."""
    with serving() as srv:
        sock = socket.create_connection(("127.0.0.1", srv.port))
        mav = mavlink2.MAVLink(None)
        peer = HilPeer(srv.port)
        sensors = []
        t_end = time.monotonic() + 0.3
        while time.monotonic() < t_end:
            r, _, _ = select.select([sock], [], [], 0.02)
            if r:
                sensors += [m for m in mav.parse_buffer(sock.recv(65536)) or []
                            if m.get_type() == "HIL_SENSOR"]
        booted = srv.stats.steps
        assert booted >= 30  # real-time pace while nobody answers
        sock.sendall(peer.answer(sensors[len(sensors) // 2]))  # a late first answer
        time.sleep(0.2)
        assert srv.engaged
        held = srv.stats.steps
        assert held - booted <= 2  # engaged: no more wall-clock steps
        while select.select([sock], [], [], 0.05)[0]:  # catch up on what was queued
            sensors += [m for m in mav.parse_buffer(sock.recv(65536)) or []
                        if m.get_type() == "HIL_SENSOR"]
        assert sensors[-1].time_usec == srv.time_usec  # the one it waits on
        sock.sendall(peer.answer(sensors[-1]))
        for _ in range(20):  # now answer the newest sensor each time
            deadline = time.monotonic() + 5
            newest = None
            while newest is None and time.monotonic() < deadline:
                r, _, _ = select.select([sock], [], [], 0.05)
                if r:
                    got = [m for m in mav.parse_buffer(sock.recv(65536)) or []
                           if m.get_type() == "HIL_SENSOR"]
                    newest = got[-1] if got else None
            assert newest is not None
            sock.sendall(peer.answer(newest))
        wait_until(lambda: srv.stats.steps >= held + 21)
        time.sleep(0.1)
        assert srv.stats.steps == held + 21  # one step per answer, none on its own
        sock.close()


def _sensors(sock, mav, seconds: float) -> list:
    out: list = []
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        if select.select([sock], [], [], 0.02)[0]:
            out += [m for m in mav.parse_buffer(sock.recv(65536)) or []
                    if m.get_type() == "HIL_SENSOR"]
    return out


def test_new_autopilot_while_armed_rejoins_in_lockstep(caplog):
    """The autopilot leaves mid-flight and another connects: the vehicle does not step on
    the armed command left behind while the newcomer is slow to answer (a loaded machine);
    it waits up to rejoin_wait_s, then boot-paces as for PX4 and says so."""
    caplog.set_level(logging.WARNING, logger="quadsil.bridge.simulator_link.hil_server")
    v = make_vehicle()
    hover = hover_in_air(v)
    with serving(v, rejoin_wait_s=0.8) as srv:
        _, p1 = collect(srv.port, 100, constant_policy([hover] * 4, True))
        wait_until(lambda: srv.stats.steps == 100)
        p1.close()
        sock = socket.create_connection(("127.0.0.1", srv.port))
        mav = mavlink2.MAVLink(None)
        sensors = _sensors(sock, mav, 0.4)  # slow to answer, well within rejoin_wait_s
        assert len(sensors) == 1 and srv.stats.steps == 100  # time held
        peer = HilPeer(srv.port)
        sock.sendall(peer.answer(sensors[-1], [hover] * 4, True))
        for _ in range(20):
            got = _sensors(sock, mav, 0.05)
            while not got:
                got = _sensors(sock, mav, 0.05)
            sock.sendall(peer.answer(got[-1], [hover] * 4, True))
        wait_until(lambda: srv.stats.steps == 121)
        assert srv.stats.held_boot_steps == 0
        sock.close()
        # a newcomer that does not answer at all: after rejoin_wait_s, boot pacing resumes
        wait_until(lambda: srv._conn is None)
        sock = socket.create_connection(("127.0.0.1", srv.port))
        sensors = _sensors(sock, mav, 1.2)
        assert srv.stats.steps > 130 and srv.stats.held_boot_steps > 10
        sock.close()
    assert any("did not answer within 0.8 s" in r.getMessage() for r in caplog.records)


def _interval_request(mav, interval_us: float) -> bytes:
    return mav.command_long_encode(1, 1, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                   float(mavlink2.MAVLINK_MSG_ID_HIL_STATE_QUATERNION),
                                   interval_us, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)


def _answered_steps(sock, mav, peer: HilPeer, n: int) -> list[list[str]]:
    """Answer the next ``n`` HIL_SENSORs; per step, the types of the messages that came with
    its sensors (the server writes a step in one send)."""
    steps: list[list[str]] = []
    pending: list[str] = []
    while len(steps) < n:
        assert select.select([sock], [], [], 5.0)[0], "no step within 5 s"
        for m in mav.parse_buffer(sock.recv(65536)) or []:
            if m.get_type() == "HIL_SENSOR" and pending:
                steps.append(pending)
                pending = []
            pending.append(m.get_type())
            if m.get_type() == "HIL_SENSOR":
                sock.sendall(peer.answer(m))
    return steps


def test_the_truth_stops_and_starts_at_the_peers_interval_request():
    """HIL_STATE_QUATERNION goes with every step until the autopilot asks for interval -1
    (the embedded autopilot with its EKF: it reads no truth), again after any other interval
    (PX4 asks for 5000 us), and from the start on every new connection."""
    with serving(mode=ClockMode.LOCKSTEP) as srv:
        peer, mav = HilPeer(srv.port), mavlink2.MAVLink(None, 1, 1)
        sock = socket.create_connection(("127.0.0.1", srv.port))
        first = _answered_steps(sock, mav, peer, 3)
        assert all("HIL_STATE_QUATERNION" in s for s in first)
        sock.sendall(_interval_request(mav, -1.0))
        off = _answered_steps(sock, mav, peer, 10)[2:]  # the request read within two steps
        assert off and not any("HIL_STATE_QUATERNION" in s for s in off)
        assert all("HIL_SENSOR" in s for s in off)
        sock.sendall(_interval_request(mav, 5000.0))
        on = _answered_steps(sock, mav, peer, 10)[2:]
        assert all("HIL_STATE_QUATERNION" in s for s in on)
        sock.sendall(_interval_request(mav, -1.0))
        _answered_steps(sock, mav, peer, 3)
        sock.close()
        again = socket.create_connection(("127.0.0.1", srv.port))
        fresh = _answered_steps(again, mavlink2.MAVLink(None, 1, 1), peer, 3)
        assert srv.stats.connections == 2  # a new link, not the old one's steps
        assert all("HIL_STATE_QUATERNION" in s for s in fresh)
        again.close()
