"""The offboard node behind the Zenoh mission interface (an adapter around
:mod:`quadsil.bridge.offboard.offboard_node`).

:class:`OffboardMissionService` implements
:class:`~quadsil.bridge.zenoh.mission_service.MissionHandler`: every accepted ``start`` flies
the mission with a fresh :class:`~quadsil.bridge.offboard.offboard_node.OffboardNode`
(connect, OFFBOARD, arm, mission, land) in a worker thread, on the API link's UDP port
(14540+i), bound once and lent to each node. ``stop`` aborts through the node's
``abort_check`` (the autopilot's offboard-loss failsafe takes over). States: ``starting``,
``running``, then ``completed`` or ``failed`` (with the node's reason).

:class:`TelemetryNode` also publishes ``reference``, ``setpoint`` (source "offboard") and
``tracking`` on the autopilot's clock. The ``external`` mission
(``{"mission": "external", "duration_s": S}``) flies the samples received on ``reference/in``
(:class:`ExternalReference`), then lands like any mission.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from quadsil.bridge.offboard.offboard_node import (
    API_WAIT_S,
    FlightResult,
    NodeConfig,
    OffboardNode,
    Phase,
)
from quadsil.bridge.socket_timeouts import set_kernel_timeouts
from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.mission_service import (
    EXTERNAL,
    MissionState,
)
from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
from quadsil.missions.references import Reference, ReferenceSample
from quadsil.model.paper_model import AXIS_NAMES, S_PSI, S_X, S_XD, S_Y, S_YD, S_Z, S_ZD
from quadsil.model.reference_layout import (
    N_REF,
    R_AX,
    R_AZ,
    R_VX,
    R_VZ,
    R_X,
    R_YAW,
    R_YAWD,
    R_YAWDD,
    R_Z,
    Mission,
    mission_from_name,
)

log = logging.getLogger(__name__)

#: Parameters a start request may carry, with their checks.
MAX_DURATION_S = 600.0
MAX_START_AT_S = 1.0e6


#: Longest extrapolation of the latest external sample (its velocity and acceleration).
MAX_EXTRAPOLATION_S = 0.25
#: External samples kept (about 20 s at 50 Hz).
MAX_SAMPLES = 1000


class ExternalReference:
    """The reference of the ``external`` mission: samples from ``reference/in``.

    Sample times are the vehicle's simulated time (the ``t`` of its telemetry). At mission
    time t (vehicle time t0 + t) the reference is the latest sample at or before that time,
    extrapolated with its velocity and acceleration for at most
    :data:`MAX_EXTRAPOLATION_S`; before any sample applies, the first sample received (or,
    with none yet, the position where the mission started, on the ground). Filled from
    zenoh's thread, read from the node's: guarded by a lock.
    """

    def __init__(self, duration_s: float) -> None:
        self.duration_s = float(duration_s)
        self.name = EXTERNAL
        self._lock = threading.Lock()
        self._times: list[float] = []
        self._samples: list[ReferenceSample] = []
        #: Vehicle time (s) of mission t = 0, as the node defines it (set by the node).
        self.t0_fn: Callable[[], float | None] = lambda: None
        self.hold_enu_m = np.zeros(3)

    def add(self, sample: ReferenceSample) -> None:
        with self._lock:
            k = bisect.bisect_right(self._times, sample.t)
            self._times.insert(k, sample.t)
            self._samples.insert(k, sample)
            if len(self._times) > MAX_SAMPLES:
                del self._times[0], self._samples[0]

    def vector(self, t: float) -> np.ndarray:
        out = np.zeros(N_REF)
        now = (self.t0_fn() or 0.0) + t
        with self._lock:
            if not self._samples:
                out[R_X : R_Z + 1] = self.hold_enu_m
                return out
            k = bisect.bisect_right(self._times, now + 1e-9) - 1
            s = self._samples[max(k, 0)]
        dt = min(max(now - s.t, 0.0), MAX_EXTRAPOLATION_S) if k >= 0 else 0.0
        p, v, a = (np.asarray(x, dtype=float) for x in (s.pos_enu_m, s.vel_enu_m_s, s.acc_enu_m_s2))
        out[R_X : R_Z + 1] = p + v * dt + 0.5 * a * dt * dt
        out[R_VX : R_VZ + 1] = v + a * dt
        out[R_AX : R_AZ + 1] = a
        out[R_YAW] = s.yaw_rad + s.yaw_rate_rad_s * dt
        out[R_YAWD] = s.yaw_rate_rad_s + s.yaw_acc_rad_s2 * dt
        out[R_YAWDD] = s.yaw_acc_rad_s2
        return out

    #: A ReferenceSample from :meth:`vector`, built exactly as a paper mission's (the same
    #: function: it needs only ``vector``).
    at = Reference.at


class TelemetryNode(OffboardNode):
    """An OffboardNode that also publishes reference, setpoint and tracking."""

    def __init__(
        self,
        config: NodeConfig,
        publisher: TelemetryPublisher | None,
        external: ExternalReference | None = None,
        with_state: bool = False,
        **kw,
    ) -> None:
        super().__init__(config, **kw)
        self.publisher = publisher
        #: Also publish ``state`` and ``status`` from what the API link tells (ODOMETRY,
        #: HEARTBEAT): for PX4, where no embedded-autopilot hook publishes them.
        self.with_state = with_state
        self.mission_name = config.mission.name.lower()
        self.external = external
        if external is not None:
            self.reference = external
            self.mission_name = EXTERNAL
            external.t0_fn = lambda: None if self.t0_usec is None else self.t0_usec * 1e-6

    def _on_odometry(self, msg) -> None:
        before = self.last_sample
        super()._on_odometry(msg)
        sample = self.last_sample
        if not self.with_state or self.publisher is None or sample is None or sample is before:
            return
        t = sample.time_usec * 1e-6
        self.publisher.publish(ts.Topic.STATE, t, lambda: ts.state_from_sample(sample))
        self.publisher.publish(
            ts.Topic.STATUS,
            t,
            lambda: {"armed": bool(self.hb_armed), "mode": ts.mode_name(self.hb_mode)},
        )

    def _mission_step(self, sample) -> None:
        if self.external is not None and self.t0_usec is None:
            self.external.hold_enu_m = np.array(
                [sample.x12[S_X], sample.x12[S_Y], sample.x12[S_Z]]
            )
        super()._mission_step(sample)
        pub = self.publisher
        if pub is None or self.last_output is None or self.phase != Phase.MISSION:
            return  # nothing flown yet, or the controller failed on this sample
        t = sample.time_usec * 1e-6
        t_mission = self.t_mission
        pub.publish(
            ts.Topic.REFERENCE,
            t,
            lambda: ts.reference_from_sample(self.reference.at(t_mission), self.mission_name),
        )
        pub.publish(ts.Topic.SETPOINT, t, self._setpoint)
        pub.publish(ts.Topic.TRACKING, t, lambda: self._tracking(sample, t_mission))

    def _setpoint(self) -> ts.Setpoint:
        out = self.last_output
        q_ned_frd, thrust = self.last_setpoint or ((1.0, 0.0, 0.0, 0.0), math.nan)
        from quadsil.bridge import frames

        q = frames.quat_ned_frd_to_enu_flu(np.asarray(q_ned_frd, dtype=float))
        return ts.Setpoint(
            source="offboard",
            q_enu_flu=tuple(float(v) for v in q),
            thrust=float(thrust),
            thrust_n=float(out.thrust_n),
        )

    def _tracking(self, sample, t_mission: float) -> ts.Tracking:
        x = sample.x12
        ref = self.reference.at(t_mission)
        d = self._disturbance_at(sample.time_usec)
        return ts.tracking_from(
            ref,
            (x[S_X], x[S_Y], x[S_Z]),
            (x[S_XD], x[S_YD], x[S_ZD]),
            float(x[S_PSI]),
            d=None if np.all(np.isnan(d)) else d,
            d_hat=self.last_output.d_hat,
            channels=AXIS_NAMES,
        )


#: The truth topic's ``contact`` once the airframe has crashed (vehicle/ground.py ContactState).
CRASHED_CONTACT = "crashed"


class OffboardMissionService:
    """MissionHandler flying each mission with a fresh offboard node (module doc)."""

    def __init__(
        self,
        base: NodeConfig,
        publisher: TelemetryPublisher | None = None,
        hold_port: bool = True,
        speed: float | None = None,
    ) -> None:
        self.base = base
        #: The real-time factor the flights were asked for (``quadsil up --speed``; None: real
        #: time, infinity: as fast as the machine goes), reported beside the achieved one.
        self.speed = speed
        # One node now: it loads the controller's compiled kernels (not on the first start)
        # and, with ``hold_port``, binds the API link's port, which the service then holds
        # between flights so that no other process takes it. Without, each flight binds it
        # (and a MAVSDK script may use the port between flights).
        first = OffboardNode(dataclasses.replace(base, log_path=None, tlog_path=None))
        self._sock = None
        if hold_port:
            first.open()
            self._sock = first.sock
            first.sock = None
        self.publisher = publisher
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._node: TelemetryNode | None = None
        self._result: FlightResult | None = None
        self._stop_reason: str | None = None
        self._mission: str | None = None
        self._error: str | None = None
        self._external: ExternalReference | None = None
        self._t = 0.0
        #: Why the vehicle cannot fly any more (its truth said crashed), else None.
        self._crashed: str | None = None
        self._truth_sub = None

    # ------------------------------------------------------------------ handler
    def start(self, name: str, params: dict[str, Any]) -> None:
        external = None
        if name == EXTERNAL:
            if "duration_s" not in params:
                raise ValueError("the external mission needs duration_s (seconds)")
            # the paper mission only names the indices' settling axes; the reference is ours
            cfg = self._config(Mission.CIRCLE, params)
            external = ExternalReference(cfg.duration)
        else:
            cfg = self._config(mission_from_name(name), params)  # ValueError names choices
        with self._lock:
            if self._crashed is not None:
                raise ValueError(f"vehicle not ready: {self._crashed}")
            if self._thread is not None and self._thread.is_alive():
                raise ValueError(f"mission {self._mission} already running")
            # The node is built in the worker: loading its compiled kernels can take seconds
            # on a loaded machine, longer than a client waits for the reply.
            self._node, self._result, self._error = None, None, None
            self._stop_reason, self._mission = None, name
            self._external = external
            self._thread = threading.Thread(target=self._fly, args=(cfg,), daemon=True)
            self._thread.start()
        if self.publisher is not None:
            self.publisher.event(
                self._now(), "mission", f"{name} starting", data={"state": "starting"}
            )

    def _config(self, mission, params: dict[str, Any]) -> NodeConfig:
        # on demand: t = 0 as soon as OFFBOARD and arming are accepted, unless the request
        # names the vehicle time of t = 0 (start_at_s): then a flight repeats exactly
        changes: dict[str, Any] = {"mission": mission}
        if hasattr(self.base, "start_at_s"):
            changes["start_at_s"] = None
        for key, value in params.items():
            if key == "duration_s":
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError("duration_s must be a number")
                if not 0.0 < value <= MAX_DURATION_S:
                    raise ValueError(f"duration_s must be in (0, {MAX_DURATION_S:g}] s")
                changes["duration_s"] = float(value)
            elif key == "start_at_s":
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ValueError("start_at_s must be a number (vehicle seconds)")
                if not 0.0 < value <= MAX_START_AT_S:
                    raise ValueError(f"start_at_s must be in (0, {MAX_START_AT_S:g}] s")
                changes["start_at_s"] = float(value)
            elif key == "printed_circle":
                if not isinstance(value, bool):
                    raise ValueError("printed_circle must be true or false")
                changes["printed_circle"] = value
            else:
                raise ValueError(
                    f"unknown parameter {key!r} (duration_s, start_at_s, printed_circle)"
                )
        return dataclasses.replace(self.base, **changes)

    def watch_truth(self, session, vehicle: str) -> None:
        """Follow the vehicle's ground truth (``quadsil/<vehicle>/truth``): when its contact
        state says crashed, the flight in progress ends as failed with that reason and every
        later start is refused. The offboard node only knows the autopilot's estimate, which
        can look fine while the airframe spirals into the ground (a bad heading estimate)."""

        def on_truth(sample) -> None:
            try:
                msg = ts.decode(sample.payload.to_bytes())
            except ValueError:
                return
            if msg.get("contact") == CRASHED_CONTACT and self._crashed is None:
                reason = msg.get("crash_reason") or "crash"
                self._crashed = f"the vehicle crashed ({reason} at t = {msg.get('t', 0.0):.3f} s)"
                log.error("%s: %s", vehicle, self._crashed)
                self._stop_reason = self._stop_reason or self._crashed

        self._truth_sub = session.declare_subscriber(ts.topic_key(vehicle, ts.Topic.TRUTH),
                                                     on_truth)  # fmt: skip

    def abort(self, reason: str) -> None:
        """End a flight in progress (shutdown of the serving process)."""
        self._stop_reason = reason

    def stop(self) -> None:
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                raise ValueError("no mission running")
            self._stop_reason = "stopped by request"

    def status(self) -> dict[str, Any]:
        node, result, thread = self._node, self._result, self._thread
        out: dict[str, Any] = {"mission": self._mission, "t": self._now()}
        if thread is None:
            out["state"] = MissionState.IDLE.value
            return out
        if result is None and self._error is None:
            running = node is not None and node.phase >= Phase.MISSION
            if node is None:
                out["phase"] = "loading"
                return {**out, "state": MissionState.STARTING.value}
            out["state"] = (MissionState.RUNNING if running else MissionState.STARTING).value
            out["mission_t"] = node.t_mission
            out["phase"] = node.phase.name.lower()
            self._speed_fields(out, node.t_mission, node.mission_wall_start, None)
            if node.statustexts:
                out["statustext"] = node.statustexts[-1]
            return out
        if result is not None and result.ok and self._crashed is None:
            out["state"] = MissionState.COMPLETED.value
        else:
            out["state"] = MissionState.FAILED.value
        if result is not None:
            out["result"] = result.status.name.lower()
            out["reason"] = self._crashed or result.reason
            out["mission_t"] = result.sim_s
            out["indices"] = result.axes
            self._speed_fields(out, result.sim_s, 0.0, result.wall_s)
        else:
            out["reason"] = self._error
        return out

    def _speed_fields(self, out: dict[str, Any], mission_s: float, wall_start: float | None,
                      wall_s: float | None) -> None:
        """``speed`` (asked for: a factor, ``"max"`` or ``"realtime"``) and, once the mission
        has flown a while, ``real_time_factor``: mission seconds per wall second since t = 0."""
        s = self.speed
        out["speed"] = "realtime" if s is None else "max" if math.isinf(s) else s
        if wall_s is None and wall_start is not None:
            wall_s = time.perf_counter() - wall_start
        if wall_s is not None and wall_s > 0.0 and mission_s > 0.0:
            out["real_time_factor"] = round(mission_s / wall_s, 3)

    def external_reference(self, sample) -> None:
        ext = self._external
        th = self._thread
        if ext is None or th is None or not th.is_alive():
            raise ValueError("no external mission running")
        ext.add(sample)

    # ------------------------------------------------------------------ worker
    def _abort_check(self) -> str | None:
        return self._stop_reason

    def _now(self) -> float:
        node = self._node
        if node is not None and node.last_sample is not None:
            self._t = node.last_sample.time_usec * 1e-6
        return self._t

    def _fly(self, cfg: NodeConfig) -> None:
        try:
            node = TelemetryNode(
                cfg, self.publisher, self._external, abort_check=self._abort_check
            )
            if self._sock is not None:
                self._drain()
                node.sock = self._sock
            self._node = node
            result = node.fly()
        except Exception as exc:  # the service must survive a node bug
            log.exception("offboard flight failed")
            self._error = f"internal error: {exc}"
            result = None
        self._result = result
        state = "completed" if result is not None and result.ok and not self._crashed else "failed"
        reason = self._crashed or (result.reason if result is not None else self._error)
        log.info("mission %s %s %s", self._mission, state, reason or "")
        if self.publisher is not None:
            self.publisher.event(
                self._now(),
                "mission",
                f"{self._mission} {state}" + (f": {reason}" if reason else ""),
                ts.Severity.INFO if state == "completed" else ts.Severity.WARNING,
                {"state": state},
            )

    def _drain(self) -> None:
        """Drop datagrams left from the previous flight."""
        sock = self._sock
        if sock is None:
            return
        sock.setblocking(False)
        try:
            while True:
                sock.recv(65536)
        except OSError:
            pass
        finally:
            set_kernel_timeouts(sock, API_WAIT_S, API_WAIT_S)

    def close(self) -> None:
        """Release the API link's port (after the flight thread ended)."""
        if self._truth_sub is not None:
            self._truth_sub.undeclare()
            self._truth_sub = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def join(self, timeout_s: float | None = None) -> None:
        """Wait for the running flight's thread (shutdown)."""
        th = self._thread
        if th is not None:
            th.join(timeout_s)
