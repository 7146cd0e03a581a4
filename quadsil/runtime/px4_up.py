"""``quadsil up --autopilot px4``: N PX4 SITL instances, each flying its quadsil vehicle.

Instance i: ``quadsil vehicle --instance i --lockstep --participants --quiet-boot S`` on TCP
4560+i (paced to ``--speed`` x real time, 1x by default: PX4 paces nothing in lockstep), PX4
SITL ``-i i`` with its own links (GCS 18570+i -> 14550, API 14580+i -> 14540+i, as PX4's
multi-vehicle SITL), the airframe's MPC_THR_HOVER and the embedded autopilot's inner-loop
gains, its console and working directory in ``--out``/px4-i (a temporary directory without
``--out``). With Zenoh the vehicles publish their truth and one
:class:`~quadsil.bridge.px4.report_link.Px4Reporter` per instance what PX4 reports.
"""

from __future__ import annotations

import argparse
import math
import subprocess
from pathlib import Path

from quadsil.runtime.errors import UsageError

#: Topics of a PX4 instance's reporter: what PX4 estimates and says of itself.
PX4_REPORT_RATES = {"setpoint": 0.0, "truth": 0.0, "actuators": 0.0, "reference": 0.0,
                    "tracking": 0.0}
#: Wall seconds a PX4 instance gets to start (its console says it is ready).
PX4_START_TIMEOUT_S = 120.0
#: Simulated seconds of quiet boot under PX4 (``quadsil vehicle --quiet-boot``): PX4's clock
#: runs at real-time pace but no sensor data goes out, so every module has started before the
#: first sample and EKF2 starts on the same sample every run (why 6 s: docs/px4-behaviour.md).
PX4_QUIET_BOOT_S = 6.0


def check_px4_options(args: argparse.Namespace):
    """The PX4 build (``QUADSIL_PX4_BUILD``) for ``--autopilot px4``; UsageError in one line
    for options the embedded autopilot alone has."""
    from quadsil.bridge.px4.sitl import Px4Airframe, Px4Build, Px4SitlError

    given = [o for o, on in (("--realtime", args.realtime), ("--per-process", args.per_process > 1),
                             ("--missions zenoh", args.missions == "zenoh"),
                             ("--signing-key", args.signing_key is not None),
                             ("--estimator truth", args.estimator != "ekf"),
                             ("--attitude-controller rfbl", args.attitude_controller != "px4"))
             if on]  # fmt: skip
    if given:
        raise UsageError(f"{given[0]} is for the embedded autopilot; with --autopilot px4 the "
                         "vehicle holds PX4 in lockstep at --speed N (default 1x real time)")
    try:
        Px4Airframe.for_vehicle(args.airframe)
        return Px4Build.from_env()
    except (Px4SitlError, ValueError) as exc:
        raise UsageError(str(exc).splitlines()[0]) from None


def inner_loop_params() -> dict[str, float]:
    """The PX4 parameters of the inner loop the embedded autopilot and the offline flight
    model fly, which quadsil gives PX4 as an airframe file would: ``MC_ROLL_P``/``MC_PITCH_P``
    and the rate loop's D-term filter ``IMU_DGYRO_CUTOFF`` (PX4 main's defaults differ; what
    that costs: docs/px4-behaviour.md, "Inner loop")."""
    from quadsil.autopilot.flight.attitude_control import AttitudeGains
    from quadsil.autopilot.flight.rate_control import RateGains

    att, rate = AttitudeGains(), RateGains()
    return {"MC_ROLL_P": att.p[0], "MC_PITCH_P": att.p[1],
            "IMU_DGYRO_CUTOFF": rate.dgyro_cutoff_hz}


def vehicle_clock_args(speed: float | None) -> list[str]:
    """A vehicle's clock under PX4: lockstep, paced to ``speed`` x (None: 1x, inf: unpaced),
    open to lockstep participants (a script that joins is waited for, as fly's node is),
    with a quiet boot of ``PX4_QUIET_BOOT_S``."""
    clock = ["--lockstep", "--participants", "--quiet-boot", f"{PX4_QUIET_BOOT_S:g}"]
    if speed is not None and math.isinf(speed):
        return clock
    return [*clock, "--pace", f"{1.0 if speed is None else speed:g}"]


class Px4Fleet:
    """The PX4 instances of one ``up`` run and their reporters; stopped by pid."""

    def __init__(self, build, args: argparse.Namespace, session=None, rates=None) -> None:
        self.build, self.args, self.session, self.rates = build, args, session, rates
        self.sitl: dict[int, object] = {}
        self.reporters: list = []

    def start(self, procs: list[tuple[str, subprocess.Popen]]) -> None:
        """Start PX4 for every instance (its process joins ``procs`` as ``autopilot i``) and,
        once each has started, its report link."""
        from quadsil.bridge.px4.sitl import start_px4_sitl

        first = self.args.first_instance
        for i in range(first, first + self.args.vehicles):
            run_dir = Path(self.args.out) if self.args.out else None
            px4 = start_px4_sitl(instance=i, airframe=self.args.airframe, run_dir=run_dir,
                                 build=self.build, params=inner_loop_params())
            self.sitl[i] = px4
            procs.append((f"autopilot {i}", px4.process))
        for i, px4 in self.sitl.items():
            px4.wait_started(timeout_s=PX4_START_TIMEOUT_S)
            if self.session is not None:
                self._report(i, px4)

    def _report(self, i: int, px4) -> None:
        from quadsil.bridge.px4.report_link import Px4Reporter, start_report_link
        from quadsil.bridge.zenoh.telemetry import TelemetryPublisher

        reporter = Px4Reporter(i, TelemetryPublisher(self.session, f"v{i}", self.rates))
        self.reporters.append(reporter.start())
        start_report_link(self.build, i, px4.workdir)

    def stop(self) -> None:
        """Reporters closed, every PX4 stopped (SIGTERM, then SIGKILL: in lockstep PX4 may
        not finish once its vehicle is gone)."""
        for reporter in self.reporters:
            reporter.close()
        for px4 in self.sitl.values():
            px4.stop()
        if self.session is not None:
            self.session.close()
            self.session = None
