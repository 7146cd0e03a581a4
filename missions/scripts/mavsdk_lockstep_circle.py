"""Fly the circle through PX4 with MAVSDK as a lockstep participant, as exact at any speed.

    quadsil up --autopilot px4 --speed max        # the vehicle takes lockstep participants
    quadsil up --speed max                        # or: the embedded autopilot takes them
    python -m quadsil.missions.scripts.mavsdk_lockstep_circle [--instance 0] [--json out.json]

All MAVLink goes through MAVSDK's ``mavlink_direct``: PX4's ODOMETRY in; out, per sample, one
SET_ATTITUDE_TARGET from the SIL RFBL + NHDO (control/sil_gains.py, control/flight_setpoint.py,
as the offboard node flies it), then a PING that PX4's receiver echoes once it has handled the
setpoint; the echo makes the sample answered for the vehicle (bridge/offboard/lockstep_proof.py
through bridge/simulator_link/lockstep_participant.py, release mode: the answer leaves only
when the vehicle holds PX4 for it; with the embedded autopilot, the autopilot holds its own
step for it, takes the participant the same way on the same port and echoes the PING as PX4
does). The flight: join with the first ODOMETRY, stream level
zero-thrust setpoints, OFFBOARD and arming (COMMAND_LONGs that do not block), the mission from
t = 0 at ``--start-at`` seconds of PX4 time (the same instant at any speed), leave, land. Time
is PX4's ``time_usec``; the wall clock only bounds waits. An autopilot that echoes no PING is
flown outside the lockstep (logged). docs/lockstep-participants.md, "A MAVSDK script as
participant".
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import sys
import time
from types import SimpleNamespace

import numpy as np

from quadsil.bridge import frames
from quadsil.bridge.mavlink.px4_enums import Px4Mode
from quadsil.bridge.offboard.attitude_target import ATTITUDE_AND_THRUST
from quadsil.bridge.offboard.lockstep_proof import PingProof
from quadsil.bridge.offboard.odometry import StateSample, state_from_odometry
from quadsil.bridge.offboard.offboard_node import NodeConfig
from quadsil.bridge.simulator_link.lockstep_participant import LockstepParticipant
from quadsil.control.builtin import BUILTIN_CLASSES, PaperLawParams
from quadsil.control.flight_setpoint import (
    FlightSetpointLaw,
    flight_options,
    flight_vehicle_model,
)
from quadsil.control.indices import indices_of_signal, tracking_errors
from quadsil.control.number_text import format_value
from quadsil.control.sil_gains import sil_config
from quadsil.missions.references import Reference
from quadsil.missions.scripts.mavsdk_common import CONNECTION_URL, MavsdkMissionError
from quadsil.model.paper_model import N_STATE, S_PSI, ModelReading
from quadsil.model.reference_layout import TRACKED_AXES, mission_from_name
from quadsil.vehicle.flight_vehicle import flight_airframe
from quadsil.vehicle.thrust_model import ThrustModel, paper_params_for

log = logging.getLogger(__name__)

API_PORT = 14540  # PX4 SITL's API link of instance i sends to 14540 + i
ODOMETRY_ID, SET_MESSAGE_INTERVAL, DO_SET_MODE, ARM_DISARM = 331, 511, 176, 400
ODOMETRY_INTERVAL_US = 4000  # asked for; PX4's EKF2 gives one every 8 ms
PREFLIGHT_S = 0.5  # PX4 seconds of setpoints before OFFBOARD is asked for
ARM_LEAD_S = 1.0  # OFFBOARD and arming this long before t = 0
STALL_S = 20.0  # wall seconds without ODOMETRY that end the flight
LOCKSTEP_TIMEOUT_S = 0.5  # the vehicle's longest wait for one answer (as the node's)
LOCKSTEP_SEEN_TIMEOUT_S = 0.05


def sil_law(airframe: str = "iris") -> FlightSetpointLaw:
    """RFBL + NHDO with the SIL gains (``quadsil fly``'s default) as an attitude + thrust law,
    its kernels compiled (the first update costs seconds)."""
    af = flight_airframe(airframe)
    thrust = ThrustModel.from_airframe(af)
    gains, options, nhdo = sil_config()
    controller = BUILTIN_CLASSES["rfbl"](
        PaperLawParams(observer="nhdo"), gains=gains,
        options=flight_options(options, *thrust.limits_n()), observer_gains=nhdo.to_array())
    law = FlightSetpointLaw(controller, flight_vehicle_model(
        paper_params_for(af), *thrust.limits_n(), ModelReading.PHYSICAL), thrust.normalised)
    law.start(np.zeros(N_STATE))
    law.update(0.0, np.zeros(N_STATE), Reference(mission_from_name("circle")).vector(0.0))
    return law


class _Ping:
    """pymavlink's ``ping_send`` for :class:`PingProof`, through MAVSDK."""

    def __init__(self, link: _Link) -> None:
        self.link = link

    def ping_send(self, time_usec: int, seq: int, target_system: int,
                  target_component: int) -> None:
        self.link.send("PING", {"time_usec": time_usec, "seq": seq,
                                "target_system": target_system,
                                "target_component": target_component},
                       target_system, target_component)


class _Link:
    """MAVSDK's mavlink_direct: what PX4 sends (ODOMETRY, PING) queued for the main thread,
    and sends that the proof may hold for the vehicle's release."""

    def __init__(self, system, target_system: int) -> None:
        from mavsdk.plugins.mavlink_direct import MavlinkDirect, MavlinkMessage

        self.direct, self.message = MavlinkDirect(system), MavlinkMessage
        self.target_system = target_system
        self.inbox: queue.Queue = queue.Queue()
        self.proof: PingProof | None = None
        for name in ("ODOMETRY", "PING"):
            self.direct.subscribe_message(name, self._received)

    def _received(self, msg, _user_data) -> None:  # MAVSDK's thread
        if msg.component_id == 1 and msg.system_id == self.target_system:
            self.inbox.put((msg.message_name, msg.fields_json))

    def send(self, name: str, fields: dict, target_system: int, target_component: int) -> None:
        msg = self.message(name, 0, 0, target_system, target_component, json.dumps(fields))

        def transmit() -> None:
            self.direct.send_message(msg)

        if self.proof is None or not self.proof.hold(transmit):
            transmit()

    def command(self, command: int, *params: float) -> dict:
        """COMMAND_LONG sent without blocking; the dict gets "result" (MAV_RESULT, -1 when no
        ack came) from MAVSDK's thread."""
        p = [*params, *[0.0] * (7 - len(params))]
        fields = {"target_system": self.target_system, "target_component": 1,
                  "command": command, "confirmation": 0,
                  **{f"param{k + 1}": float(v) for k, v in enumerate(p)}}
        answer: dict = {}

        def acked(result, ack, _user_data) -> None:
            ok = int(result) == 1  # MavlinkDirectResult.SUCCESS: a final ack came
            answer["result"] = json.loads(ack.fields_json).get("result", -1) if ok else -1

        self.direct.send_command_async(
            self.message("COMMAND_LONG", 0, 0, self.target_system, 1, json.dumps(fields)), acked)
        return answer


def _odometry(fields_json: str) -> StateSample | None:
    f = json.loads(fields_json)
    return state_from_odometry(SimpleNamespace(**f))


def fly_lockstep(mission: str = "circle", instance: int = 0, connection: str | None = None,
                 start_at_s: float = 20.0, duration_s: float | None = None, land: bool = True,
                 lockstep: bool = True, lockstep_port: int | None = None) -> dict:
    """Fly ``mission`` through PX4 as a lockstep participant (module doc); the indices.

    Returns ``{"mission", "start_s", "t_s", "samples", "wall_s", "rtf", "lockstep": {...},
    "axes": {"x"|"y"|"z"|"yaw": indices}}``; MavsdkMissionError (one line) when the flight
    cannot start or ends early.
    """
    import mavsdk
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    reference = Reference(mission_from_name(mission))
    duration = reference.duration_s if duration_s is None else float(duration_s)
    url = connection or f"udpin://127.0.0.1:{API_PORT + instance}"
    law = sil_law()
    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    sdk = mavsdk.Mavsdk(cfg)
    proof: PingProof | None = None
    try:
        if sdk.add_any_connection(url) != mavsdk.ConnectionResult.SUCCESS:
            raise MavsdkMissionError(f"cannot open {url} (is another program on that port?)")
        system = sdk.first_autopilot(30.0)
        if system is None:
            raise MavsdkMissionError(f"no autopilot on {url} within 30 s: start it first "
                                     "(quadsil up --autopilot px4)")
        tel, action = Telemetry(system), Action(system)
        link = _Link(system, system.get_system_id())
        deadline = time.monotonic() + 60.0
        while not tel.health_all_ok():
            if time.monotonic() > deadline:
                raise MavsdkMissionError("the autopilot is not ready (position, home, "
                                         "armable) after 60 s")
            time.sleep(0.05)
        # Before the lockstep is joined (nothing waits for these): ODOMETRY at its full rate,
        # the streams nobody reads here off (each costs both ends time at --speed max).
        answer = link.command(SET_MESSAGE_INTERVAL, ODOMETRY_ID, ODOMETRY_INTERVAL_US)
        deadline = time.monotonic() + 10.0
        while "result" not in answer and time.monotonic() < deadline:
            time.sleep(0.01)
        if answer.get("result") != 0:
            raise MavsdkMissionError("the autopilot did not take SET_MESSAGE_INTERVAL for ODOMETRY "
                                     f"(MAV_RESULT {answer.get('result', 'none')})")
        for msg_id in NodeConfig().disable_streams:
            link.command(SET_MESSAGE_INTERVAL, msg_id, -1)
        if lockstep:
            participant = LockstepParticipant(instance, "mavsdk script", lockstep_port,
                                              timeout_s=LOCKSTEP_TIMEOUT_S, release=True,
                                              seen_timeout_s=LOCKSTEP_SEEN_TIMEOUT_S)
            proof = PingProof(participant, cfg.system_id, cfg.component_id, lambda f: f())
        flight = _Flight(link, law, reference, duration, int(round(start_at_s * 1e6)), proof)
        flight.run(lambda: tel.flight_mode() == FlightMode.OFFBOARD)
        if proof is not None:
            proof.close()  # leave: landing is not part of the lockstep
        link.proof = None
        if land:
            action.land()
            deadline = time.monotonic() + 600.0
            while tel.armed():
                if time.monotonic() > deadline:
                    raise MavsdkMissionError("still armed 600 s after the land command")
                time.sleep(0.05)
    finally:
        if proof is not None:
            proof.close()
        sdk.destroy()
    return flight.result(mission)


class _Flight:
    """The main thread's loop: one answer per ODOMETRY, from preflight to the mission's end."""

    def __init__(self, link: _Link, law: FlightSetpointLaw, reference: Reference,
                 duration_s: float, start_usec: int, proof: PingProof | None) -> None:
        self.link, self.law, self.reference, self.proof = link, law, reference, proof
        self.duration_s, self.start_usec = duration_s, start_usec
        self.times: list[float] = []
        self.errors: list[tuple[float, ...]] = []
        self.first_usec: int | None = None
        self.last_usec = -1
        self.started = False
        self.wall0 = self.wall1 = 0.0
        self.late_before = 0  # late releases before the mission (the join, PX4's start)

    def run(self, in_offboard) -> None:
        """From the first sample on every answer is proven (and the vehicle waits for it)."""
        mode = arm = None
        self.link.proof = proof = self.proof
        while not self.link.inbox.empty():  # queued during the setup: stale, not answered
            self.link.inbox.get_nowait()
        while True:
            try:
                name, fields = self.link.inbox.get(timeout=STALL_S)
            except queue.Empty:
                raise MavsdkMissionError(f"no ODOMETRY from PX4 for {STALL_S:g} s") from None
            if name == "PING":
                if proof is not None:
                    proof.on_ping(SimpleNamespace(**json.loads(fields)))
                continue
            sample = _odometry(fields)
            if sample is None or sample.time_usec <= self.last_usec:
                continue
            now = self.last_usec = sample.time_usec
            if self.first_usec is None:
                self.first_usec = now
                self._plan(now)
            if mode is None and now - self.first_usec >= PREFLIGHT_S * 1e6 \
                    and now >= self.start_usec - ARM_LEAD_S * 1e6:
                mode = self.link.command(DO_SET_MODE, 1, Px4Mode.OFFBOARD >> 16)
            if mode and mode["result"] != 0:
                raise MavsdkMissionError(f"OFFBOARD refused (MAV_RESULT {mode['result']})")
            if mode and arm is None:
                arm = self.link.command(ARM_DISARM, 1)
            if arm and arm["result"] != 0:
                raise MavsdkMissionError(f"arming refused (MAV_RESULT {arm['result']})")
            if self.link.proof is not None:
                proof.begin(now)
            if now >= self.start_usec and arm:
                if not self._step(sample, in_offboard):
                    if self.link.proof is not None:
                        proof.sent(_Ping(self.link), now)
                    return
            else:
                self._idle(sample)
            if self.link.proof is not None:
                proof.sent(_Ping(self.link), now)

    def _plan(self, now: int) -> None:
        """t = 0 at the planned instant, or the next whole second if PX4 is already past it."""
        lead = int((PREFLIGHT_S + ARM_LEAD_S) * 1e6)
        if now + lead > self.start_usec:
            planned, self.start_usec = self.start_usec, (now + lead) // 1_000_000 * 1_000_000 \
                + 1_000_000
            log.warning("the autopilot is at %.3f s, past the planned start %.3f s - %.1f s: "
                        "the mission starts at %.3f s (a later --start-at keeps it fixed)",
                        now * 1e-6,
                        planned * 1e-6, lead * 1e-6, self.start_usec * 1e-6)

    def _send_setpoint(self, time_usec: int, q_ned_frd, thrust: float) -> None:
        self.link.send("SET_ATTITUDE_TARGET", {
            "time_boot_ms": (time_usec // 1000) & 0xFFFFFFFF,
            "target_system": self.link.target_system, "target_component": 1,
            "type_mask": ATTITUDE_AND_THRUST, "q": [float(v) for v in q_ned_frd],
            "body_roll_rate": 0.0, "body_pitch_rate": 0.0, "body_yaw_rate": 0.0,
            "thrust": float(thrust), "thrust_body": [0.0, 0.0, 0.0]},
            self.link.target_system, 1)

    def _idle(self, sample: StateSample) -> None:
        """Level at the current heading, zero thrust: proof of life before the mission."""
        q = frames.quat_enu_flu_to_ned_frd_wxyz(
            *frames.quat_from_euler_zyx_wxyz(0.0, 0.0, float(sample.x12[S_PSI])))
        self._send_setpoint(sample.time_usec, q, 0.0)

    def _step(self, sample: StateSample, in_offboard) -> bool:
        """Answer one mission sample; False once the mission is over."""
        if not self.started:
            self.started = True
            self.law.start(sample.x12)
            self.wall0 = time.perf_counter()
            if self.proof is not None:
                self.late_before = self.proof.participant.late_releases
        t = (sample.time_usec - self.start_usec) * 1e-6
        r = self.reference.vector(t)
        sp = self.law.update(t, sample.x12, r)
        q = frames.quat_enu_flu_to_ned_frd_wxyz(*frames.quat_from_euler_zyx_wxyz(*sp.attitude_rad))
        self._send_setpoint(sample.time_usec, q, sp.thrust_norm)
        self.times.append(t)
        self.errors.append(tracking_errors(sample.x12, r))
        if len(self.times) % 125 == 0 and not in_offboard():
            raise MavsdkMissionError(f"PX4 left OFFBOARD at t = {t:.2f} s")
        if t >= self.duration_s - 1e-9:
            self.wall1 = time.perf_counter()
            return False
        return True

    def result(self, mission: str) -> dict:
        t, e = np.array(self.times), np.array(self.errors)
        if t.size < 2:
            raise MavsdkMissionError("too few ODOMETRY samples in the mission")
        wall = self.wall1 - self.wall0
        stats = {"joined": False}
        proof = self.proof
        if proof is not None:
            p = proof.participant
            stats = {"joined": p.answers > 0, "answers": p.answers, "echoes": proof.echoes,
                     "late_releases": p.late_releases,
                     "late_releases_in_mission": p.late_releases - self.late_before}
            if proof.echoes == 0:
                log.warning("the autopilot echoed none of the PINGs: flown outside the "
                            "lockstep")
        return {"mission": mission, "start_s": self.start_usec * 1e-6, "t_s": float(t[-1]),
                "samples": int(t.size), "wall_s": wall,
                "rtf": float(t[-1]) / wall if wall > 0 else math.inf, "lockstep": stats,
                "axes": {name: indices_of_signal(t, e[:, k])
                         for k, name in enumerate(TRACKED_AXES)}}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Fly the circle through PX4 (or the embedded "
                                 "autopilot) with MAVSDK, as a lockstep participant.")
    ap.add_argument("--instance", type=int, default=0, help="vehicle instance 0..9 (API port "
                    "14540+i, participant port 4560+i; default 0)")
    ap.add_argument("--connection", default=None, help="MAVSDK connection URL (default "
                    "udpin://127.0.0.1:14540+instance)")
    ap.add_argument("--start-at", type=float, default=20.0, help="PX4 seconds of the mission's "
                    "t = 0 (default 20; the same at every speed)")
    ap.add_argument("--duration", type=float, default=None, help="mission seconds")
    ap.add_argument("--no-land", action="store_true", help="end in the air (the vehicle "
                    "hovers on PX4's offboard-loss failsafe)")
    ap.add_argument("--no-lockstep", action="store_true", help="do not join the lockstep "
                    "(the setpoints race PX4's steps)")
    ap.add_argument("--json", default=None, help="write the result here")
    args = ap.parse_args(argv)
    name = "mavsdk_lockstep_circle"
    problem = None
    if not 0 <= args.instance <= 9:
        problem = f"--instance {args.instance} is not 0..9 (PX4's API ports 14540..14549)"
    elif args.connection is not None and not CONNECTION_URL.match(args.connection):
        problem = (f"--connection {args.connection!r} is not a MAVSDK connection URL "
                   "(e.g. udpin://127.0.0.1:14540)")
    elif not (args.start_at >= ARM_LEAD_S + PREFLIGHT_S and math.isfinite(args.start_at)):
        problem = f"--start-at {args.start_at:g} is not a time of at least 1.5 s"
    elif args.duration is not None and not (args.duration > 0 and math.isfinite(args.duration)):
        problem = f"--duration {args.duration:g} is not a positive number of seconds"
    if problem:
        print(f"{name}: {problem}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.INFO)
    try:
        result = fly_lockstep("circle", args.instance, args.connection, args.start_at,
                              args.duration, not args.no_land, not args.no_lockstep)
    except MavsdkMissionError as exc:
        print(f"{name}: {exc}", file=sys.stderr)
        return 1
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=1)
    ls = result["lockstep"]
    print(f"{name}: circle from {result['start_s']:.3f} s for {result['t_s']:.2f} s "
          f"({result['samples']} samples) in {result['wall_s']:.1f} s wall "
          f"({result['rtf']:.2f}x real time); lockstep: "
          + (f"{ls['echoes']} answers proven, {ls['late_releases']} late releases "
             f"({ls['late_releases_in_mission']} in the mission)"
             if ls["joined"] else "not joined"))
    for axis, idx in result["axes"].items():
        print(f"  {axis}: IAE {format_value(idx['iae'])}  ISE {format_value(idx['ise'])}  "
              f"max {format_value(idx['max'])}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
