"""The offboard node's protocol against a scripted autopilot peer over real UDP sockets.

The peer (a thread in the test) plays the autopilot's API link: HEARTBEAT, SYS_STATUS and
stamped ODOMETRY of a vehicle at rest, COMMAND_ACKs with scripted results. It checks what
PX4 needs from an offboard client (stream rate request, >= 2 Hz setpoints before OFFBOARD,
type_mask 7) and lets the node meet the failures quadsil fly must report.
"""

from __future__ import annotations

import math
import socket
import threading
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink2
from worker_instances import allowed

from quadsil.bridge import frames
from quadsil.bridge.offboard.offboard_node import NodeConfig, OffboardNode
from quadsil.bridge.offboard.status import FlightStatus
from quadsil.model.reference_layout import Mission

M = mavlink2
OFFBOARD = 6 << 16
STEP_USEC = 8000


def _free_instance() -> int:
    for i in (9, 8, 7, 6, 4, 3, 2):
        if not allowed(i):
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", 14540 + i))
            except OSError:
                continue
        return i
    pytest.skip("no free API port 14546-14549")


class ScriptedAutopilot(threading.Thread):
    """A minimal autopilot API link: time advances one step per loop (waiting, bounded, for
    the node's answer to the last ODOMETRY once the node streams setpoints)."""

    def __init__(self, node_port: int, results: dict[int, int | list[int]],
                 silent_after_arm: bool = False,
                 text: str = "", prearm_from_usec: int | None = 0,
                 prearm_present: bool = True) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.002)
        self.dest = ("127.0.0.1", node_port)
        self.mav = M.MAVLink(self, 1, 1)
        self.parser = M.MAVLink(None, 255, 0)
        self.results = results
        self.silent_after_arm = silent_after_arm
        self.text = text
        # SYS_STATUS pre-arm bit: in health from this autopilot time on (None: never), and
        # in present (quadsil's autopilot) or not (PX4 sets it in health only)
        self.prearm_from_usec = prearm_from_usec
        self.prearm_present = prearm_present
        self.stop_event = threading.Event()
        self.t_usec = 1_000_000
        self.armed = False
        self.mode = 0
        self.intervals: dict[int, float] = {}
        self.setpoints: list[tuple[int, object]] = []  # (autopilot time, message)
        self.commands: list[tuple[int, int]] = []  # (autopilot time, command)
        self.odometry_usec = 0
        self.error: Exception | None = None

    def write(self, buf: bytes) -> None:
        self.sock.sendto(buf, self.dest)

    def _receive(self) -> None:
        try:
            data, _ = self.sock.recvfrom(65535)
        except (TimeoutError, BlockingIOError):
            return
        for m in self.parser.parse_buffer(data) or []:
            t = m.get_type()
            if t == "SET_ATTITUDE_TARGET":
                self.setpoints.append((self.t_usec, m))
            elif t == "COMMAND_LONG":
                self.commands.append((self.t_usec, m.command))
                result = self.results.get(m.command, M.MAV_RESULT_ACCEPTED)
                if isinstance(result, list):  # one answer per request, the last one repeated
                    result = result.pop(0) if len(result) > 1 else result[0]
                if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.intervals[int(m.param1)] = m.param2
                elif result == M.MAV_RESULT_ACCEPTED:
                    if m.command == M.MAV_CMD_DO_SET_MODE:
                        self.mode = int(m.param2) << 16
                    elif m.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
                        self.armed = m.param1 == 1.0
                    elif m.command == M.MAV_CMD_NAV_LAND:
                        self.mode = (4 << 16) | (6 << 24)
                        self.armed = False  # lands at once: it never flew
                elif self.text:
                    self.mav.statustext_send(M.MAV_SEVERITY_CRITICAL, self.text.encode())
                self.mav.command_ack_send(m.command, result, 0, 0, 255, m.get_srcComponent())

    def run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # reported by close(): a broken peer must fail the test
            self.error = exc

    def _loop(self) -> None:
        q = frames.quat_from_euler_zyx(0.0, 0.0, math.pi / 2)  # level, nose east
        while not self.stop_event.is_set():
            if self.silent_after_arm and self.armed:
                time.sleep(0.01)
                continue
            if self.t_usec % 1_000_000 == 0:
                base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
                    M.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
                self.mav.heartbeat_send(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, base,
                                        self.mode, M.MAV_STATE_STANDBY)
            if self.t_usec % 200_000 == 0:
                bit = M.MAV_SYS_STATUS_PREARM_CHECK
                ok = self.prearm_from_usec is not None and self.t_usec >= self.prearm_from_usec
                present = bit if self.prearm_present else 0
                self.mav.sys_status_send(present, present, bit if ok else 0, 0, 12000, -1, -1,
                                         0, 0, 0, 0, 0, 0)
            if 331 in self.intervals:
                self.mav.odometry_send(
                    self.t_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 0.0, 0.0, 0.0,
                    list(q), 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, [math.nan] + [0.0] * 20,
                    [math.nan] + [0.0] * 20, 0, M.MAV_ESTIMATOR_TYPE_AUTOPILOT, 100,
                )  # fmt: skip
                self.odometry_usec = self.t_usec
            deadline = time.monotonic() + 0.05
            while time.monotonic() < deadline:
                self._receive()
                if self.setpoints and self.setpoints[-1][1].time_boot_ms >= self.t_usec // 1000:
                    break
                if not self.setpoints and time.monotonic() > deadline - 0.048:
                    break
            self.t_usec += STEP_USEC

    def close(self) -> None:
        self.stop_event.set()
        self.join(5)
        self.sock.close()
        assert self.error is None, f"scripted autopilot failed: {self.error!r}"


def _node(instance: int, **kw) -> OffboardNode:
    kw = {"start_at_s": None, **kw}
    cfg = NodeConfig(mission=Mission.STEP, instance=instance, duration_s=0.5,
                     connect_timeout_s=20.0, link_timeout_s=1.0, command_timeout_s=0.5, **kw)
    return OffboardNode(cfg)


def _fly(results: dict[int, int] | None = None, node_kw: dict | None = None,
         **peer_kw) -> tuple[object, ScriptedAutopilot]:
    """One flight of a fresh node against a scripted autopilot: (FlightResult, the peer)."""
    node = _node(_free_instance(), **(node_kw or {}))
    node.open()
    peer = ScriptedAutopilot(node.port, results or {}, **peer_kw)
    peer.start()
    try:
        result = node.fly()
    finally:
        node.close()
        peer.close()
    return result, peer


def test_arming_denied_is_reported_after_proper_offboard_entry():
    result, peer = _fly({M.MAV_CMD_COMPONENT_ARM_DISARM: M.MAV_RESULT_DENIED},
                        text="Arming denied: test")
    assert result.status == FlightStatus.ARMING_DENIED
    assert "Arming denied: test" in result.reason
    # SET_MESSAGE_INTERVAL ODOMETRY at 250 Hz
    assert peer.intervals[331] == 4000
    # setpoints (attitude + thrust) streamed >= 2 Hz for >= 0.5 s before OFFBOARD was asked
    t_mode = next(t for t, c in peer.commands if c == M.MAV_CMD_DO_SET_MODE)
    before = [t for t, _ in peer.setpoints if t <= t_mode]
    assert before and t_mode - before[0] >= 500_000
    gaps = [b - a for a, b in zip(before, before[1:])]
    assert max(gaps) <= 500_000
    assert {m.type_mask for _, m in peer.setpoints} == {7}
    assert all(m.thrust == 0.0 for _, m in peer.setpoints)  # idle on the ground


def test_silent_autopilot_ends_the_flight_as_link_lost():
    t0 = time.monotonic()
    result, _ = _fly(silent_after_arm=True)
    assert result.status == FlightStatus.LINK_LOST
    assert time.monotonic() - t0 < 20.0


def test_offboard_denied():
    result, peer = _fly({M.MAV_CMD_DO_SET_MODE: M.MAV_RESULT_TEMPORARILY_REJECTED})
    assert result.status == FlightStatus.OFFBOARD_DENIED
    # a temporary rejection is retried (PX4 answers so while a check is still pending)
    assert sum(1 for _, c in peer.commands if c == M.MAV_CMD_DO_SET_MODE) >= 2


def test_arming_temporarily_rejected_is_asked_again_and_the_start_moves():
    """PX4 SITL answers TEMPORARILY_REJECTED while a health check flaps ("heading estimate
    not stable") after its pre-arm bit is set: the node asks again after the quick retries
    and, with a planned t = 0, moves it to the next whole second so that the mission's
    reference does not run while the vehicle waits on the ground."""
    temp, ok = M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_ACCEPTED
    arm = M.MAV_CMD_COMPONENT_ARM_DISARM
    result, peer = _fly({arm: [temp] * 7 + [ok]}, node_kw={"start_at_s": 3.0},
                        text="Preflight Fail: heading estimate not stable")
    assert result.status == FlightStatus.COMPLETED, result.reason
    arms = [t for t, c in peer.commands if c == arm]
    assert len(arms) == 8
    planned = 3_000_000
    assert arms[0] < planned and result.t0_usec > planned and result.t0_usec % 1_000_000 == 0
    assert result.t0_usec - arms[-1] >= 500_000  # at least half of arm_lead_s before t = 0

    result, peer = _fly({arm: temp}, node_kw={"ready_timeout_s": 1.0})
    assert result.status == FlightStatus.ARMING_DENIED
    assert "temporarily rejected" in result.reason, result.reason


def test_px4_style_prearm_bit_in_health_only_holds_the_arming():
    """PX4 sets MAV_SYS_STATUS_PREARM_CHECK in SYS_STATUS.health only (never in present):
    the node must still wait for it before OFFBOARD and arming (real PX4 SITL denied arming
    with "High Accelerometer Bias" when the node did not), and time out as not ready when it
    never comes."""
    result, peer = _fly(prearm_from_usec=3_000_000, prearm_present=False)
    assert result.status == FlightStatus.COMPLETED, result.reason
    t_mode = next(t for t, c in peer.commands if c == M.MAV_CMD_DO_SET_MODE)
    t_arm = next(t for t, c in peer.commands if c == M.MAV_CMD_COMPONENT_ARM_DISARM)
    assert 3_000_000 <= t_mode <= t_arm

    result, peer = _fly(node_kw={"ready_timeout_s": 1.0}, prearm_from_usec=None,
                        prearm_present=False)
    assert result.status == FlightStatus.NOT_READY
    assert "pre-arm" in result.reason
    assert not any(c == M.MAV_CMD_COMPONENT_ARM_DISARM for _, c in peer.commands)
