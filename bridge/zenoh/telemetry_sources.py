"""Step hooks that feed a :class:`TelemetryPublisher` from quadsil's processes.

Each process already calls a hook after every step; these build the topics it knows, lazily
(nothing is built for a topic that is not due or has no subscriber):

* the vehicle (``HilServer(on_step=...)``): ``truth`` and ``actuators`` (the commands the
  physics applied), on the vehicle's simulated clock;
* the embedded autopilot (``Autopilot.on_step``): ``state``, ``status``, ``setpoint`` (its
  own cascade, source "autopilot") and events on arming, mode and failsafe changes, on the
  autopilot's clock (HIL_SENSOR time in lockstep, the same simulated time);
* the offboard node publishes ``reference``, ``setpoint`` (source "offboard") and
  ``tracking`` itself (bridge/zenoh/offboard.py).

With PX4 there is no embedded autopilot hook: ``state``/``status`` come from what the
offboard node sees on the API link, and whatever PX4 does not tell is not published.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.telemetry import TelemetryPublisher


def chain(*hooks: Callable[..., None] | None) -> Callable[..., None]:
    """One hook calling several (None entries skipped), e.g. a logger and telemetry."""
    active = [h for h in hooks if h is not None]

    def hook(*args: Any) -> None:
        for h in active:
            h(*args)

    return hook


def vehicle_step_hook(pub: TelemetryPublisher, vehicle) -> Callable[..., None]:
    """``HilServer`` on_step(time_usec, frame, commands, armed) -> truth, actuators."""

    def hook(time_usec: int, _frame, commands, armed: bool) -> None:
        t = time_usec * 1e-6
        pub.publish(ts.Topic.TRUTH, t, lambda: ts.truth_from_vehicle(vehicle.truth()))
        pub.publish(
            ts.Topic.ACTUATORS,
            t,
            lambda: ts.Actuators(motors=tuple(float(c) for c in commands), armed=bool(armed)),
        )

    return hook


class _AutopilotWatch:
    """Remembers armed/mode/failsafe to turn their changes into events."""

    def __init__(self) -> None:
        self.armed: bool | None = None
        self.mode: int | None = None
        self.failsafe: bool | None = None


def autopilot_step_hook(pub: TelemetryPublisher) -> Callable[[Any], None]:
    """``Autopilot.on_step(autopilot)`` -> state, status, setpoint, events.

    The snapshot is taken only when one of its topics is due; the events come from the
    commander's armed/mode/failsafe flags, read every step.
    """
    watch = _AutopilotWatch()
    def hook(ap) -> None:
        core = ap.core
        t = core.time_usec * 1e-6
        commander = core.commander
        _events(pub, watch, t, bool(commander.armed), int(commander.mode), bool(commander.failsafe))
        snap: list = []

        def snapshot():
            if not snap:
                snap.append(core.snapshot())
            return snap[0]

        pub.publish(ts.Topic.STATE, t, lambda: ts.state_from_snapshot(snapshot()))
        pub.publish(ts.Topic.STATUS, t, lambda: ts.status_from_snapshot(snapshot()))
        pub.publish(ts.Topic.SETPOINT, t, lambda: ts.setpoint_from_snapshot(snapshot()))

    return hook


def _events(
    pub: TelemetryPublisher, watch: _AutopilotWatch, t: float, armed: bool, mode: int, fs: bool
) -> None:
    if watch.armed is not None and armed != watch.armed:
        pub.event(t, "armed" if armed else "disarmed")
    if watch.mode is not None and mode != watch.mode:
        pub.event(t, "mode", ts.mode_name(mode), data={"custom_mode": mode})
    if watch.failsafe is not None and fs != watch.failsafe:
        pub.event(
            t,
            "failsafe",
            "failsafe on" if fs else "failsafe off",
            ts.Severity.WARNING if fs else ts.Severity.INFO,
        )
    watch.armed, watch.mode, watch.failsafe = armed, mode, fs
