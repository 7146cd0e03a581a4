"""Offboard setpoints and the offboard lockstep of the embedded autopilot.

:class:`OffboardSetpoints` decodes SET_ATTITUDE_TARGET and SET_POSITION_TARGET_LOCAL_NED
(LOCAL_NED and BODY_NED) as PX4 ``mavlink_receiver.cpp`` does, range-checks them (NaN/inf,
|rate| <= 35 rad/s, thrust 0..1, unit quaternion; PX4 does not) and hands them to the flight
core; a rejection is a STATUSTEXT at most once per reason per 10 s.

:class:`OffboardLockstep` (``quadsil autopilot --offboard-lockstep``; PX4 has nothing like it)
makes an offboard client on the API link a lockstep participant held for by the autopilot, by
the rules and in the account of every lockstep holder
(:mod:`quadsil.bridge.simulator_link.lockstep_rules`), its setpoints the answers: after the
API link sent ODOMETRY stamped T, the next poll waits (wall clock, at most ``lockstep_wait_s``)
for a setpoint with time_boot_ms >= T/1000, only while the vehicle is disarmed or in OFFBOARD
and setpoints came within :data:`LOCKSTEP_ACTIVE_USEC`. A missed answer drops the wait until
setpoints come again, so a silent client still trips COM_OF_LOSS_T in autopilot time. The
rules that make the step an answer takes effect at independent of timing are in
:meth:`OffboardLockstep.receive`; docs/architecture.md has the reasoning.
"""

from __future__ import annotations

import logging
import math
import struct
import time
from collections.abc import Callable
from math import isfinite
from typing import TYPE_CHECKING, Any

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.link_state import COMPONENT_ID, LinkState
from quadsil.autopilot.mavlink.udp_link import Address
from quadsil.bridge.frames import body_ned_to_local_ned
from quadsil.bridge.mavlink.px4_enums import Px4Mode
from quadsil.bridge.simulator_link.lockstep_rules import LockstepAccount, Participant

if TYPE_CHECKING:
    from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint

log = logging.getLogger(__name__)
M = mavlink2

REJECT_REPEAT_USEC = 10_000_000  # the same offboard rejection reason at most every 10 s
MAX_RATE_RAD_S = 35.0  # 2000 deg/s, the IMU range
MAX_POS_M = 1.0e6
MAX_VEL_M_S = 100.0
MAX_ACC_M_S2 = 100.0
#: Offboard lockstep: the wait for the answer to the last ODOMETRY is only made while offboard
#: setpoints have arrived on the API link within this much autopilot time.
LOCKSTEP_ACTIVE_USEC = 100_000
#: Offboard lockstep: the longest wall-clock wait for one answer (seconds).
LOCKSTEP_WAIT_S = 1.0
_OFFBOARD_SETPOINTS = ("SET_ATTITUDE_TARGET", "SET_POSITION_TARGET_LOCAL_NED")


class OffboardSetpoints:
    """SET_ATTITUDE_TARGET / SET_POSITION_TARGET_LOCAL_NED of one :class:`MavlinkEndpoint`."""

    def __init__(self, ep: MavlinkEndpoint) -> None:
        self.ep = ep
        self._reject_last: dict[str, int] = {}

    def clock_reset(self) -> None:
        """The autopilot clock restarted: rejection reasons may be reported again at once."""
        self._reject_last.clear()

    def reject(self, reason: str) -> None:
        """STATUSTEXT for a rejected input, once per reason per REJECT_REPEAT_USEC."""
        now_usec = self.ep.now_usec
        last = self._reject_last.get(reason)
        if last is not None and now_usec - last < REJECT_REPEAT_USEC:
            return
        if len(self._reject_last) > 256:
            self._reject_last.clear()
        self._reject_last[reason] = now_usec
        log.warning("rejected: %s", reason)
        self.ep.statustext(M.MAV_SEVERITY_WARNING, reason)

    def target_ok(self, msg: Any) -> bool:
        return msg.target_system in (0, self.ep.system_id) and msg.target_component in (
            0,
            COMPONENT_ID,
        )

    def on_set_attitude_target(self, ls: LinkState, addr: Address, msg: Any) -> None:
        """SET_ATTITUDE_TARGET (mavlink_receiver.cpp handle_message_set_attitude_target)."""
        if not self.target_ok(msg):
            return
        mask = int(msg.type_mask)
        ign_att = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
        ign_thr = bool(mask & M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE)
        thrust_body_set = bool(mask & 32)
        q = None
        if not ign_att:
            qm = msg.q
            q0, q1, q2, q3 = float(qm[0]), float(qm[1]), float(qm[2]), float(qm[3])
            if not (isfinite(q0) and isfinite(q1) and isfinite(q2) and isfinite(q3)):
                self.reject("Offboard: attitude quaternion not finite")
                return
            norm = math.sqrt(sum((q0 * q0, q1 * q1, q2 * q2, q3 * q3)))
            if not 0.9 < norm < 1.1:
                self.reject("Offboard: attitude quaternion not unit length")
                return
            q = (q0 / norm, q1 / norm, q2 / norm, q3 / norm)
        if mask & 7 == 7:  # no body rate (the usual attitude-and-thrust setpoint)
            rates: list[float | None] = [None, None, None]
        else:
            rates = []
            for bit, v in ((1, msg.body_roll_rate), (2, msg.body_pitch_rate),
                           (4, msg.body_yaw_rate)):  # fmt: skip
                if mask & bit:
                    rates.append(None)
                    continue
                if not isfinite(v) or abs(v) > MAX_RATE_RAD_S:
                    self.reject("Offboard: body rate not finite or out of range")
                    return
                rates.append(float(v))
        thrust: float | None = None
        if thrust_body_set:
            tb = _thrust_body(msg)
            if not all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in tb):
                self.reject("Offboard: thrust_body not finite or out of [-1, 1]")
                return
            thrust = -tb[2]
        elif not ign_thr:
            thrust = float(msg.thrust)
        if thrust is not None and not (math.isfinite(thrust) and 0.0 <= thrust <= 1.0):
            self.reject("Offboard: thrust not finite or out of [0, 1]")
            return
        if q is None and all(r is None for r in rates):
            self.reject("Offboard: no attitude or rate in target")
            return
        ok, reason = self.ep.core.offboard_attitude(
            self.ep.now_usec, q, (rates[0], rates[1], rates[2]), thrust
        )
        if not ok and reason:
            self.reject(reason)

    def on_set_position_target_local_ned(self, ls: LinkState, addr: Address, msg: Any) -> None:
        """SET_POSITION_TARGET_LOCAL_NED in LOCAL_NED or BODY_NED (mavlink_receiver.cpp)."""
        if not self.target_ok(msg):
            return
        frame = int(msg.coordinate_frame)
        if frame not in (M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED):
            self.reject(f"Offboard: unsupported coordinate frame {frame}")
            return
        mask = int(msg.type_mask)
        if mask & 512 and (mask & (64 | 128 | 256)) != (64 | 128 | 256):
            self.reject("Offboard: force setpoints are not supported")
            return

        def group(
            values: tuple[float, float, float], bits: tuple[int, int, int], limit: float, what: str
        ) -> tuple[float | None, ...] | None:
            out: list[float | None] = []
            for v, bit in zip(values, bits, strict=True):
                if mask & bit:
                    out.append(None)
                elif not math.isfinite(v) or abs(v) > limit:
                    self.reject(f"Offboard: {what} not finite or out of range")
                    return None
                else:
                    out.append(float(v))
            return tuple(out)

        pos = group((msg.x, msg.y, msg.z), (1, 2, 4), MAX_POS_M, "position")
        vel = group((msg.vx, msg.vy, msg.vz), (8, 16, 32), MAX_VEL_M_S, "velocity")
        acc = group((msg.afx, msg.afy, msg.afz), (64, 128, 256), MAX_ACC_M_S2, "acceleration")
        if pos is None or vel is None or acc is None:
            return
        if all(v is None for v in pos + vel + acc):
            self.reject("Offboard: no position, velocity or acceleration")
            return
        yaw = None
        if not mask & 1024:
            if not math.isfinite(msg.yaw) or abs(msg.yaw) > 4 * math.pi:
                self.reject("Offboard: yaw not finite or out of range")
                return
            yaw = float(msg.yaw)
        yaw_rate = None
        if not mask & 2048:
            if not math.isfinite(msg.yaw_rate) or abs(msg.yaw_rate) > MAX_RATE_RAD_S:
                self.reject("Offboard: yaw rate not finite or out of range")
                return
            yaw_rate = float(msg.yaw_rate)
        if frame == M.MAV_FRAME_BODY_NED:
            if any(v is not None for v in pos):
                self.reject("Offboard: position in BODY_NED is ignored")
            yaw_now = self.ep.snapshot().yaw_rad
            pos = (None, None, None)
            vel = _rotate_group(vel, yaw_now)
            acc = _rotate_group(acc, yaw_now)
        ok, reason = self.ep.core.offboard_position(
            self.ep.now_usec,
            pos,
            vel,
            acc,
            yaw,
            yaw_rate,  # type: ignore[arg-type]
        )
        if not ok and reason:
            self.reject(reason)


def _thrust_body(msg: Any) -> tuple[float, float, float]:
    """thrust_body[3] (upstream common.xml extension, payload bytes 39-50): the message's own
    field where it has one (:class:`~.set_attitude_target.AttitudeTarget`), else from the
    frame (pymavlink 2.4.50's bundled dialect lacks the field).
    """
    tb = getattr(msg, "thrust_body", None)
    if tb is not None:
        return (float(tb[0]), float(tb[1]), float(tb[2]))
    buf = bytes(msg.get_msgbuf())
    if len(buf) < 10 or buf[0] != 0xFD:
        return (0.0, 0.0, 0.0)
    payload = buf[10 : 10 + buf[1]]
    ext = (payload[39:51] + b"\0" * 12)[:12]
    return struct.unpack("<3f", ext)


def _rotate_group(g: tuple[float | None, ...], yaw: float) -> tuple[float | None, ...]:
    if g[0] is None and g[1] is None:
        return g
    x, y = g[0] or 0.0, g[1] or 0.0
    rx, ry, _ = body_ned_to_local_ned((x, y, 0.0), yaw)
    return (rx, ry, g[2])


class OffboardLockstep:
    """The embedded autopilot's lockstep for its API client: a lockstep participant
    (:mod:`quadsil.bridge.simulator_link.lockstep_rules`) held for by the autopilot itself.

    The client joins by streaming setpoints and is waited for while it does (setpoints within
    :data:`LOCKSTEP_ACTIVE_USEC` of autopilot time); the autopilot shows it every sample (the
    ODOMETRY it sends), and a setpoint stamped (``time_boot_ms``) at or after the sample is
    the answer, inside the autopilot as soon as it is read.
    """

    def __init__(self, setpoint_target_ok: Callable[[Any], bool], wait_s: float,
                 account: LockstepAccount | None = None) -> None:
        """``account``: the holder's account this participant is counted in (the endpoint's
        participant port's, when it has one)."""
        self._target_ok = setpoint_target_ok
        self.wait_s = float(wait_s)
        #: the client; its address is the one its last setpoint came from, its period the
        #: spacing of the ODOMETRY samples shown to it
        self.client = Participant("offboard client", ("127.0.0.1", 0), period_us=0,
                                  deadline_us=0, timeout_s=self.wait_s, shown_by_holder=True)
        self.account = account if account is not None else LockstepAccount()
        self._await_sent_usec = 0  # autopilot time when that ODOMETRY was sent
        self._stall_deadline: float | None = None  # wall deadline of a stalled-clock hold
        self._last_setpoint_usec: int | None = None  # last offboard setpoint on the API link
        self._shown_usec: int | None = None  # the time of the last ODOMETRY shown

    @property
    def _await_ms(self) -> int | None:
        """time_boot_ms of the ODOMETRY sent on the API link whose answer is awaited (the
        client's shown sample), None when none is."""
        t = self.client.seen_usec
        return (t // 1000) & 0xFFFFFFFF if t >= 0 else None

    def receive(
        self,
        ls: LinkState,
        now_usec: int,
        dispatch: Callable[[LinkState, Address, Any], None],
    ) -> None:
        """The API link's receive: dispatch what has come and, while a client streams
        setpoints, wait (bounded) for the answer to the last ODOMETRY sent.

        Two rules keep the step at which an answer takes effect independent of timing:

        * a poll whose clock has not moved since that ODOMETRY went out (the simulator is
          slow: the process loop polls the endpoint while no sensor data comes) leaves the
          API link unread, so the answer and the commands sent with it are dispatched by the
          poll of the next step, as when the simulator is quick; for at most ``wait_s`` of
          wall time, then the link is served again (a lapse, logged);
        * a setpoint older than the sample awaited (time_boot_ms before it: the answer to an
          earlier sample, come after its wait was given up) is not applied, so that a late
          answer never steers a later step than the one it was computed for; it still counts
          as a streaming client.
        """
        p = self.client
        await_ms = self._await_ms
        if await_ms is not None and self._streaming(now_usec) and now_usec <= self._await_sent_usec:
            now = time.monotonic()
            if self._stall_deadline is None:
                self._stall_deadline = now + self.wait_s
            if now < self._stall_deadline:
                return  # the clock stands still: the answer belongs to the next step
            self._lapse()
        self._stall_deadline = None
        start: float | None = None
        while True:
            self.take(ls, now_usec, dispatch)
            if not (self._streaming(now_usec) and p.due(now_usec)):
                break
            now = time.monotonic()
            if start is None:
                start = now
            elif now - start >= self.wait_s:
                self._lapse()
                break
            if not ls.link.wait_readable(min(start + self.wait_s - now, 0.05)):
                break  # the socket is closed
        if start is not None:
            self.account.held(time.monotonic() - start, (p,))
        p.seen_usec = -1  # nothing awaited until the next ODOMETRY

    def take(self, ls: LinkState, now_usec: int,
             dispatch: Callable[[LinkState, Address, Any], None]) -> None:
        """Read and dispatch what the API link has now; a setpoint stamped at or after the
        sample owed answers it, one stamped before it is not applied (counted)."""
        p = self.client
        await_ms = self._await_ms
        for msg, addr in ls.link.poll(now_usec):
            # only a setpoint for this autopilot answers (one for another system on the
            # link, a flood's, must not step the lockstep on without the client)
            if msg.get_type() in _OFFBOARD_SETPOINTS and self._target_ok(msg):
                self._streamed(now_usec, addr)
                if await_ms is not None:
                    # time_boot_ms against the awaited sample, modulo the uint32 wrap
                    behind = (int(msg.time_boot_ms) - await_ms) % 2**32 >= 2**31
                    if behind:
                        p.late += 1
                        continue
                p.answer(max(p.seen_usec, 0))
            dispatch(ls, addr, msg)

    def _streamed(self, now_usec: int, addr: Address) -> None:
        """A setpoint for this autopilot came: the client streams (joined, or again after a
        lapse or a silence), whether or not the setpoint answers the sample owed."""
        p = self.client
        if self._last_setpoint_usec is None:
            self.account.joins += 1
            if p.lapsed:
                log.info("lockstep participant %r streams again", p.name)
        self._last_setpoint_usec = now_usec
        p.address = addr
        p.lapsed = False
        if p.answered_usec is None:
            p.answered_usec = -1  # joined, nothing answered yet

    def clock_reset(self) -> None:
        """The autopilot clock restarted: the answers on the old clock answer nothing, and
        nothing shown on it is awaited."""
        if self.client.answered_usec is not None:
            self.client.answered_usec = -1
        self.client.seen_usec = -1

    def _streaming(self, now_usec: int) -> bool:
        last = self._last_setpoint_usec
        return last is not None and now_usec - last <= LOCKSTEP_ACTIVE_USEC

    def _lapse(self) -> None:
        """The answer did not come within ``wait_s``: step on without the client until it
        streams again."""
        self.account.missed(self.client)
        self._last_setpoint_usec = None  # not waited for until setpoints come again
        self._stall_deadline = None

    def expect_answer(self, snap: Any, now_usec: int) -> None:
        """The next poll waits for the answer to the ODOMETRY just sent (stamped with
        ``snap``'s time), unless the vehicle is armed in a mode other than OFFBOARD (e.g.
        landing after the client's NAV_LAND): then the client flies nothing and need not
        answer."""
        if snap.armed and snap.custom_mode != Px4Mode.OFFBOARD:
            self.client.seen_usec = -1
        else:
            t = int(snap.time_usec)
            self._await_sent_usec = now_usec
            shown = self._shown_usec
            if shown is not None and t > shown:
                self.client.period_us = t - shown
            self._shown_usec = self.client.seen_usec = t
