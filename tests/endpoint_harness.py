"""Test harness for the autopilot's MAVLink endpoint: a flight-core test double, a loop that
polls the endpoint in simulated time, and a small pymavlink UDP client.

``FakeCore`` implements ``core_api.AutopilotCore`` with a fixed, healthy vehicle at the PX4
SITL default location; it records every call so tests can check what the endpoint passed on.
It is a test double for unit tests of the endpoint only, never used by the product.
"""

from __future__ import annotations

import math
import socket
import threading
import time
from dataclasses import replace

from pymavlink.dialects.v20 import common as mavlink2
from worker_instances import allowed

from quadsil.autopilot.flight.core_api import (
    MissionItem,
    Snapshot,
)
from quadsil.autopilot.flight.params import ParamStore
from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint
from quadsil.bridge.mavlink.px4_enums import (
    LandedState,
    MavResult,
    Px4Mode,
)

LAT, LON, ALT = 47.397742, 8.545594, 488.0


def base_snapshot(sysid: int = 1) -> Snapshot:
    return Snapshot(
        time_usec=0, armed=False, custom_mode=int(Px4Mode.AUTO_LOITER),
        landed_state=LandedState.ON_GROUND, system_status=mavlink2.MAV_STATE_STANDBY,
        failsafe=False, q_ned_frd=(math.cos(0.25), 0.0, 0.0, math.sin(0.25)),
        rate_frd_rad_s=(0.0, 0.0, 0.0),
        roll_rad=0.0, pitch_rad=0.0, yaw_rad=0.5, pos_ned_m=(1.0, 2.0, -3.0),
        vel_ned_m_s=(0.1, 0.2, -0.3), lat_deg=LAT, lon_deg=LON, alt_amsl_m=ALT + 3.0,
        alt_rel_m=3.0, local_position_valid=True, global_position_valid=True, home_valid=True,
        home_lat_deg=LAT, home_lon_deg=LON, home_alt_amsl_m=ALT,
        accel_frd_m_s2=(0.0, 0.0, -9.81), gyro_frd_rad_s=(0.0, 0.0, 0.0),
        mag_frd_gauss=(0.21, 0.01, 0.42), abs_pressure_hpa=954.6, temperature_c=20.0,
        gps_fix_type=3, gps_satellites=10, gps_eph_m=0.3, gps_epv_m=0.4, gps_lat_deg=LAT,
        gps_lon_deg=LON, gps_alt_m=ALT + 3.0, gps_vel_ned_m_s=(0.1, 0.2, -0.3),
        battery_voltage_v=12.15, battery_current_a=10.0, battery_remaining_pct=87,
        actuator_outputs=(0.5, 0.5, 0.5, 0.5), thrust_setpoint=0.5,
        q_setpoint_ned_frd=(1.0, 0.0, 0.0, 0.0), rate_setpoint_frd_rad_s=(0.0, 0.0, 0.0),
        pos_setpoint_ned_m=(1.0, 2.0, -3.0), vel_setpoint_ned_m_s=(0.0, 0.0, 0.0),
        mission_seq=0, mission_count=0, sensors_healthy=True, prearm_ok=True,
    )  # fmt: skip


class FakeCore:
    """A flight core that only remembers: fixed telemetry, recorded calls."""

    def __init__(self, system_id: int = 1) -> None:
        self.system_id = system_id
        self.state = base_snapshot(system_id)
        self.now_usec = 0
        self.calls: list[tuple] = []
        self.mission: list[MissionItem] = []
        self.offboard: list[tuple] = []
        self.params_changed: list[tuple[str, float]] = []
        self.statustexts: list[tuple[int, str]] = []
        self.reached: list[int] = []
        self.lock = threading.Lock()

    # --- AutopilotCore
    def snapshot(self) -> Snapshot:
        return replace(self.state, time_usec=self.now_usec, mission_count=len(self.mission))

    def arm(self, arm: bool, force: bool) -> tuple[MavResult, str]:
        self.calls.append(("arm", arm, force))
        if arm and not self.state.prearm_ok and not force:
            return MavResult.TEMPORARILY_REJECTED, "Arming denied: not ready"
        self.state = replace(self.state, armed=arm)
        return MavResult.ACCEPTED, ""

    def set_mode(self, custom_mode: int) -> tuple[MavResult, str]:
        self.calls.append(("set_mode", custom_mode))
        if custom_mode == Px4Mode.OFFBOARD and not self.offboard:
            return (
                MavResult.TEMPORARILY_REJECTED,
                "Switching to Offboard is currently not available",
            )
        self.state = replace(self.state, custom_mode=custom_mode)
        return MavResult.ACCEPTED, ""

    def takeoff(self, alt_amsl_m: float | None) -> tuple[MavResult, str]:
        self.calls.append(("takeoff", alt_amsl_m))
        if not self.state.armed:
            return MavResult.TEMPORARILY_REJECTED, "Takeoff denied! Please disarm and retry"
        self.state = replace(self.state, custom_mode=int(Px4Mode.AUTO_TAKEOFF))
        return MavResult.ACCEPTED, ""

    def land(self) -> tuple[MavResult, str]:
        self.calls.append(("land",))
        self.state = replace(self.state, custom_mode=int(Px4Mode.AUTO_LAND))
        return MavResult.ACCEPTED, ""

    def return_to_launch(self) -> tuple[MavResult, str]:
        self.calls.append(("rtl",))
        self.state = replace(self.state, custom_mode=int(Px4Mode.AUTO_RTL))
        return MavResult.ACCEPTED, ""

    def mission_start(self, first_item: int) -> tuple[MavResult, str]:
        self.calls.append(("mission_start", first_item))
        if not self.mission:
            return MavResult.DENIED, "Mission start denied: no mission"
        self.state = replace(self.state, custom_mode=int(Px4Mode.AUTO_MISSION), armed=True)
        return MavResult.ACCEPTED, ""

    def reposition(self, lat_deg: float, lon_deg: float, alt_amsl_m: float):
        self.calls.append(("reposition", lat_deg, lon_deg, alt_amsl_m))
        return MavResult.ACCEPTED, ""

    def set_mission(self, items: list[MissionItem]) -> None:
        self.calls.append(("set_mission", len(items)))
        self.mission = list(items)
        self.state = replace(self.state, mission_seq=0)

    def mission_items(self) -> list[MissionItem]:
        return list(self.mission)

    def set_mission_current(self, seq: int) -> bool:
        self.calls.append(("set_mission_current", seq))
        if 0 <= seq < len(self.mission):
            self.state = replace(self.state, mission_seq=seq)
            return True
        return False

    def offboard_attitude(self, time_usec, q_ned_frd, rate_frd_rad_s, thrust):
        self.offboard.append(("att", time_usec, q_ned_frd, rate_frd_rad_s, thrust))
        return True, ""

    def offboard_position(self, time_usec, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw, yaw_rate):
        self.offboard.append(
            ("pos", time_usec, pos_ned_m, vel_ned_m_s, acc_ned_m_s2, yaw, yaw_rate)
        )
        return True, ""

    def param_changed(self, name: str, value: float) -> None:
        self.params_changed.append((name, value))

    def pop_statustext(self) -> list[tuple[int, str]]:
        out, self.statustexts = self.statustexts, []
        return out

    def pop_mission_reached(self) -> list[int]:
        out, self.reached = self.reached, []
        return out


class Loop:
    """Polls an endpoint from a thread in simulated time: ``step_usec`` per poll, ``speed``x."""

    def __init__(self, endpoint: MavlinkEndpoint, core: FakeCore, step_usec: int = 4000,
                 speed: float = 1.0) -> None:  # fmt: skip
        self.endpoint = endpoint
        self.core = core
        self.step_usec = step_usec
        self.speed = speed
        self.now_usec = 1_000_000
        self.errors: list[BaseException] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> Loop:
        self._thread.start()
        return self

    def _run(self) -> None:
        t0 = time.monotonic()
        sim0 = self.now_usec
        while not self._stop.is_set():
            self.core.now_usec = self.now_usec
            try:
                self.endpoint.poll(self.now_usec)
            except BaseException as exc:  # the test checks that nothing escapes poll
                self.errors.append(exc)
                return
            self.now_usec += self.step_usec
            wall_due = t0 + (self.now_usec - sim0) / 1e6 / self.speed
            delay = wall_due - time.monotonic()
            if delay > 0:
                time.sleep(delay)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


class Client:
    """A minimal MAVLink 2 UDP client (sysid 255, compid 190 like a GCS)."""

    def __init__(self, target: tuple[str, int] | None = None, bind_port: int = 0,
                 sysid: int = 255, compid: int = 190) -> None:  # fmt: skip
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        # a large buffer: a test may wait on one client while the streams fill another's
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.sock.bind(("127.0.0.1", bind_port))
        self.sock.settimeout(0.05)
        self.target = target
        self.mav = mavlink2.MAVLink(self, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.last_source: tuple[str, int] | None = None
        self.pending: list = []

    @property
    def port(self) -> int:
        return self.sock.getsockname()[1]

    def write(self, buf: bytes) -> None:  # file-like for pymavlink
        addr = self.target or self.last_source
        assert addr is not None, "no address to send to yet"
        self.sock.sendto(bytes(buf), addr)

    def send_raw(self, data: bytes) -> None:
        addr = self.target or self.last_source
        self.sock.sendto(data, addr)

    def _read(self) -> None:
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return
        self.last_source = addr
        for m in self.parser.parse_buffer(data) or []:
            if not isinstance(m, (mavlink2.MAVLink_bad_data, mavlink2.MAVLink_unknown)):
                m.src_addr = addr  # where the datagram came from
                self.pending.append(m)

    def recv(self, mtype: str | tuple[str, ...], cond=None, timeout: float = 5.0):
        """The first message of ``mtype`` (matching ``cond``) within ``timeout`` s, or None.

        Each message is looked at once, so foreign traffic (other autopilots also send to
        14550) cannot make the client fall behind its socket."""
        types = (mtype,) if isinstance(mtype, str) else mtype

        def match(m) -> bool:
            return m.get_type() in types and (cond is None or cond(m))

        for i, m in enumerate(self.pending):
            if match(m):
                del self.pending[i]
                return m
        deadline = time.monotonic() + timeout
        while time.monotonic() <= deadline:
            start = len(self.pending)
            self._read()
            for i in range(start, len(self.pending)):
                if match(self.pending[i]):
                    return self.pending.pop(i)
            if len(self.pending) > 5000:
                self.pending = self.pending[-1000:]
        return None

    def drain(self, seconds: float) -> list:
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            self._read()
        out, self.pending = self.pending, []
        return out

    def command_long(self, command: int, *params: float, target=(1, 1)) -> None:
        p = list(params) + [math.nan] * (7 - len(params))
        self.mav.command_long_send(target[0], target[1], command, 0, *p)

    def ack(self, command: int, timeout: float = 3.0):
        return self.recv("COMMAND_ACK", lambda m: m.command == command, timeout)

    def close(self) -> None:
        self.sock.close()


def pick_instance(preferred: tuple[int, ...] = (5, 8, 9, 7, 6, 4, 3, 2, 1)) -> int:
    """An autopilot instance whose GCS-local, API-local and API-remote UDP ports are free
    (other tests on a shared machine may be using some)."""
    for i in preferred:
        if not allowed(i):
            continue
        free = True
        for port in (18570 + i, 14580 + i, 14540 + i):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                free = False
            finally:
                s.close()
        if free:
            return i
    raise RuntimeError("no free autopilot instance for the endpoint tests")


def make_endpoint(instance: int, tmp_path) -> tuple[MavlinkEndpoint, FakeCore, ParamStore]:
    core = FakeCore(system_id=instance + 1)
    params = ParamStore(instance, tmp_path)
    return MavlinkEndpoint(core, params, instance), core, params
