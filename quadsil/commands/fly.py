"""``quadsil fly <mission>``: a controller flies a paper mission through real MAVLink.

Starts the vehicle (``quadsil vehicle``, HIL on TCP 127.0.0.1:4560+i) and the autopilot (the
embedded one, ``quadsil autopilot``, or PX4 SITL from ``QUADSIL_PX4_BUILD`` with
``--autopilot px4``) as processes, flies the mission with the offboard node (bridge/offboard/,
API link UDP 127.0.0.1:14540+i) in this process, stops every process it started (by pid; also
on Ctrl-C, SIGTERM or failure), and prints the SIL indices beside the offline run of the same
mission on the same airframe physics (sim/flight_runner.py) and the paper model's (sim/runner.py).
``--controller`` takes a built-in or a plug-in (quadsil/runtime/controller_options.py; the
offline runs fly the same plug-in, built anew); a plug-in that misbehaves in flight ends it
(status controller_failed, bridge/offboard/offboard_node.py).

``--speed``: ``max`` (lockstep, unpaced; the default), ``N`` (lockstep held at N x real time)
or ``realtime``. In lockstep the embedded autopilot waits for the node's answer to each
ODOMETRY (``--offboard-lockstep``), so a seed repeats at any speed; with PX4 the vehicle waits
for it as a lockstep participant (docs/lockstep-participants.md). A crash ends the
flight at its simulated time. The run directory holds manifest.json, timeseries.csv, link.tlog,
indices.json, PNG plots, the vehicle's run directory and the processes' logs.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import gc
import importlib
import math
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from quadsil.analysis.fly_report import comparison_table, sensor_floor
from quadsil.model.reference_layout import MISSION_NAMES
from quadsil.runtime import fly_telemetry
from quadsil.runtime.controller_options import add_controller_arguments, flight_controller
from quadsil.runtime.cpu_pinning import MissionPlacement, fly_cpus
from quadsil.runtime.errors import UsageError
from quadsil.runtime.fly_processes import (
    CrashWatch,
    lockstep_account,
    parse_params,
    process_commands,
    process_names,
    run_ended,
    vehicle_final,
)
from quadsil.runtime.forked import Forked, first_result
from quadsil.runtime.forked_command import ForkedCommand, fork_waiting, start_command
from quadsil.runtime.instance_ports import check_instance_ports, instance_number
from quadsil.runtime.progress_line import (
    FIRST_RUN,
    ProgressPoller,
    add_quiet_argument,
    elapsed_text,
    progress_wanted,
)
from quadsil.runtime.rundir import add_plot_argument
from quadsil.runtime.signing_options import add_signing_argument, signing_key_from
from quadsil.runtime.zenoh_options import (
    check_zenoh_endpoints,
    check_zenoh_reachable,
    telemetry_rates,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "fly", help="fly a paper mission through MAVLink (vehicle + autopilot + offboard node)"
    )
    p.add_argument("mission", help=f"one of {', '.join(MISSION_NAMES)}")
    add_controller_arguments(p)
    p.add_argument("--gains", default="auto",
                   help="paper (Table 18), tuned (physical model), sil (for a real inner "
                        "loop, control/sil_gains.py; rfbl only) or auto (default: sil for "
                        "rfbl, paper otherwise); the offline runs use the same")
    p.add_argument("--observer", default="auto",
                   help="auto (the paper's pairing), nhdo, ftdo or none")
    p.add_argument("--autopilot", choices=("embedded", "px4"), default="embedded",
                   help="the embedded autopilot or PX4 SITL from QUADSIL_PX4_BUILD")
    p.add_argument("--attitude-controller", choices=("px4", "rfbl"), default="px4",
                   help="the embedded autopilot's inner loop")
    p.add_argument("--estimator", choices=("ekf", "truth"), default="ekf",
                   help="the embedded autopilot's estimator")
    p.add_argument("--airframe", default="iris", help="flight airframe (iris, x500, mambo)")
    p.add_argument("--speed", default=None, help="max (lockstep, as fast as possible), N "
                   "(lockstep at N x real time) or realtime; default max (see the module doc)")
    p.add_argument("--disturbance", default="paper", metavar="SPEC",
                   help="disturbance on the vehicle and in the offline run (default paper)")
    p.add_argument("--feedforward", action="store_true",
                   help="feed the reference's velocity and acceleration forward")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="fly only the first S seconds of the mission")
    p.add_argument("--seed", type=int, default=0, help="vehicle sensor-noise seed")
    p.add_argument("--start-at", type=float, default=None, metavar="S",
                   help="autopilot time (s) of the mission's t = 0 (default 15: a fixed "
                        "instant, so a seed repeats; later if the autopilot is ready later)")
    p.add_argument("--instance", type=instance_number, default=0,
                   help="vehicle instance i, 0..99 (ports +i; default 0)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR", help="run directory")
    p.add_argument("--json", type=Path, default=None, metavar="FILE",
                   help="write mission, controller, sim_s, wall_s, the SIL and offline "
                        "indices and the sensors' floor per axis (sensor_floor) as one JSON "
                        "object")
    add_plot_argument(p, default=True)
    add_quiet_argument(p)
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="an autopilot parameter set before it boots (repeatable): the "
                        "embedded autopilot reads it from the run's params/ directory, PX4 "
                        "SITL gets it as PX4_PARAM_NAME (e.g. COM_ARMABLE=0 denies arming)")
    p.add_argument("--ready-timeout", type=float, default=60.0, metavar="S",
                   help="wall seconds to wait, once the autopilot sends its state, for its "
                        "pre-arm checks to pass (SYS_STATUS pre-arm bit)")
    p.add_argument("--connect-timeout", type=float, default=60.0, metavar="S",
                   help="wall seconds to wait for the autopilot and a valid position")
    p.add_argument("--pin-cpus", action="store_true",
                   help="for the mission, the vehicle and the embedded autopilot on one CPU and "
                        "the offboard node on another (quicker on a quiet host with two CPUs; "
                        "leave it off when other work shares them; bench/README.md)")
    add_signing_argument(p)
    fly_telemetry.add_arguments(p, security=True)
    p.set_defaults(func=run)


def parse_speed(text: str) -> float | None:
    """'max' -> None (unpaced lockstep), 'realtime' -> 0.0, 'N' -> N (lockstep at N x)."""
    t = str(text).strip().lower()
    if t == "max":
        return None
    if t in ("realtime", "real-time", "rt"):
        return 0.0
    try:
        value = float(t)
    except ValueError:
        raise UsageError(f"--speed wants max, realtime or a number, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise UsageError(f"--speed must be positive, got {text!r}")
    return value


def shifted_spec(text: str, t0_s: float) -> str:
    """The disturbance spec ``text`` (mission time) as a spec in vehicle time, where the
    mission's t = 0 is the vehicle's ``t0_s``: harmonic phases move by -W t0 and step times
    by +t0, so the vehicle feels d_mission(t_vehicle - t0) and the SIL run meets the same
    disturbance as the offline run."""
    from quadsil.model.paper_model import AXIS_NAMES
    from quadsil.vehicle.disturbances import (
        KIND_CONST,
        KIND_HARMONIC,
        KIND_STEP,
        parse_disturbance_spec,
    )

    table = parse_disturbance_spec(text).table
    terms = []
    for axis, name in enumerate(AXIS_NAMES):
        for kind, a, b, c in table[axis].tolist():
            if kind == KIND_CONST:
                terms.append(f"{name}=const:{a!r}")
            elif kind == KIND_STEP:
                terms.append(f"{name}=step:{a!r}@{b + t0_s!r}")
            elif kind == KIND_HARMONIC:
                phase = math.remainder(c - b * t0_s, 2.0 * math.pi)
                terms.append(f"{name}=harmonic:{a!r}:{b!r}:{phase!r}")
    return ",".join(terms) or "none"




@dataclasses.dataclass
class _Plan:
    """What a fly run flies, decided and validated before anything starts."""

    speed: float | None
    signing_key: bytes | None
    offline_cfg: Any  # the paper model's configuration (sim/runner.py)
    flight_cfg: Any  # the flight model's configuration (sim/flight_runner.py)
    start_at_s: float | None
    vehicle_disturbance: str
    out: Path
    node_cfg: Any
    run_dir: Any
    controller: Any  # the checked --controller (runtime/controller_options.py)
    #: the airframe whose sensors' floor the report shows (None: --estimator truth, no floor)
    floor_airframe: str | None
    #: --pin-cpus: (the vehicle's and autopilot's CPU, the node's CPU) for the mission
    pinned_cpus: tuple[int, int] | None = None


@dataclasses.dataclass
class _Outcome:
    """How the flight ended, as the manifest and the report tell it."""

    status: str
    ended: str
    failure: str
    final: dict
    write_errors: list[str]
    total_wall: float
    lockstep: dict | None  # the lockstep holder's account (fly_processes.lockstep_account)


def run(args: argparse.Namespace) -> int:
    plan = _prepare(args)
    gc.freeze()  # what exists now stays out of every collection: no page copied for it
    offline_runs = _OfflineRuns(plan)  # forked now, before any thread runs
    # The vehicle and the autopilot: copies of this process too, forked before any socket or
    # thread, that skip the interpreter's start-up and inherit their kernels loaded here;
    # forked after the comparison's copies, they close the pipe ends they inherit from them
    # (forked_command.py)
    children = fork_waiting(process_names(args), commands=process_names(args))
    try:
        _check_zenoh_peer(args, plan)  # a session opened: only now, after the forks
        flight = _Flight(args, plan, on_mission_done=offline_runs.mission_done,
                         children=children)
        flight.bind()
        flight.fly()
        if flight.node is None:  # a signal while the node was being built
            return _stopped_before_the_node(plan, flight)
        outcome = _land(plan, flight)
        plots = _Plots(args, plan, outcome)
        summary, offline = _compare(args, plan, flight, outcome, plots, offline_runs)
    finally:
        offline_runs.cancel()  # not wanted after all, or already in (then a no-op)
        for child in children.values():  # never given its command (a failure before it)
            child.cancel()
    _write_results(args, plan, outcome, summary, offline, plots)
    return _report(args, plan, flight, outcome, summary, offline)


class _OfflineRuns:
    """The offline runs of the comparison (:func:`_fly_offline`; they need only the plan), in
    two copies of this process: one on CPU time the flight leaves idle (SCHED_IDLE, from now
    on: it slows the lockstep processes by none of theirs), one at normal priority from the
    end of the mission on, let go only if the first has not finished by then (an idle copy
    starves on a machine kept busy otherwise); the first result in is the comparison's."""

    def __init__(self, plan: _Plan) -> None:
        self.early = Forked(_fly_offline, plan, background=True, idle=True)
        self.late = Forked(_fly_offline, plan, background=True, gated=True)

    def mission_done(self) -> None:
        """The mission's last sample is flown: the normal-priority copy starts, unless the
        idle one has its result in."""
        if self.early.done():
            self.late.cancel()
        else:
            self.late.go()

    def result(self) -> tuple[Any, Any, str | None, dict | None]:
        return first_result([self.early, self.late])

    def cancel(self) -> None:
        """Both copies stopped by pid (no-ops once the result is in)."""
        self.early.cancel()
        self.late.cancel()


def _check_zenoh_peer(args: argparse.Namespace, plan: _Plan) -> None:
    """UsageError if nothing answers at ``--zenoh-connect`` (runtime/zenoh_options.py), the
    run directory then finished as failed."""
    if not args.zenoh:
        return
    try:
        check_zenoh_reachable(args, "--zenoh-connect",
                              check_zenoh_endpoints(args, "--zenoh-listen", "--zenoh-connect"))
    except UsageError as exc:
        plan.run_dir.finish("failed", reason=str(exc))
        raise


def _stopped_before_the_node(plan: _Plan, flight: _Flight) -> int:
    """The manifest and the one line of a run stopped before its node was built."""
    ended = run_ended(flight.signals, None, flight.lost, {})
    signum = flight.signals[0] if flight.signals else signal.SIGINT
    reason = f"stopped by {signal.Signals(signum).name}"
    plan.run_dir.finish(ended, reason=reason, flight="failed")
    sys.stderr.write(f"quadsil: fly {reason}; run directory {plan.out} ({ended})\n")
    return 128 + signum


def _prepare(args: argparse.Namespace) -> _Plan:
    """Check the options, build the offline and node configurations, open the run directory."""
    from quadsil.bridge.offboard.offboard_node import NodeConfig
    from quadsil.runtime.offline_runs import default_out_dir, make_config, make_flight_config
    from quadsil.runtime.rundir import RunDirectory
    from quadsil.vehicle.disturbances import parse_disturbance_spec
    from quadsil.vehicle.flight_vehicle import FLIGHT_AIRFRAMES, flight_airframe

    if args.speed is None:
        args.speed = "max"
    speed = parse_speed(args.speed)
    if args.autopilot == "px4" and (args.attitude_controller != "px4"
                                    or args.estimator != "ekf"):
        raise UsageError("--attitude-controller and --estimator choose the embedded "
                         "autopilot's loops; PX4 SITL flies its own (mc_att_control, EKF2)")
    if args.pin_cpus:
        if args.autopilot != "embedded":
            raise UsageError("--pin-cpus places the embedded autopilot's processes; PX4 SITL "
                             "runs threads of its own: pin a PX4 run with taskset instead")
        pinned = fly_cpus(args.instance)  # UsageError with fewer than two CPUs, before anything
    else:
        pinned = None
    signing_key = signing_key_from(args)
    if signing_key is not None and args.autopilot != "embedded":
        raise UsageError("--signing-key works with the embedded autopilot only (PX4 SITL needs "
                         "its key provisioned with SETUP_SIGNING)")
    for option in ("connect_timeout", "ready_timeout"):
        value = getattr(args, option)
        if not (value > 0 and math.isfinite(value)):
            raise UsageError(f"--{option.replace('_', '-')} must be a positive number of "
                             f"seconds, got {value!r}")
    args.params = parse_params(getattr(args, "param", None) or [], args.autopilot, args.instance)
    if args.airframe not in FLIGHT_AIRFRAMES:
        raise UsageError(f"unknown airframe {args.airframe!r} "
                         f"(choose from {', '.join(FLIGHT_AIRFRAMES)})")
    if args.zenoh:
        telemetry_rates(args, {})  # a bad --telemetry-rate, before anything
        check_zenoh_endpoints(args, "--zenoh-listen", "--zenoh-connect")
    ctl = flight_controller(args)
    if ctl.kind is None and (args.gains != "auto" or args.observer != "auto"
                             or args.feedforward):
        raise UsageError(f"--gains, --observer and --feedforward configure the paper's "
                         f"controllers; give {ctl.spec} its parameters with --controller-param")
    # a plug-in of its own flies the same mission; the configurations below are the checks
    # and, for the paper's controllers, the offline comparison
    law = ctl.kind.name.lower() if ctl.kind is not None else "rfbl"
    if args.gains == "auto":  # the Table 18 gains limit-cycle on a real inner loop
        from quadsil.control.laws import controller_from_name
        from quadsil.control.sil_gains import auto_gains_name

        args.gains = auto_gains_name(controller_from_name(law))
    # The offline configuration validates mission, controller, observer, disturbance, duration.
    offline_cfg = make_config(
        mission=args.mission, controller=law, observer=args.observer,
        gains=args.gains, feedforward=args.feedforward, disturbance=args.disturbance,
        duration_s=args.duration, log_every=4,
    )  # fmt: skip
    # The offline run on the same airframe physics (flight model, PX4-like inner loop).
    flight_cfg = make_flight_config(
        mission=args.mission, controller=law, observer=args.observer,
        gains=args.gains, feedforward=args.feedforward, disturbance=args.disturbance,
        duration_s=args.duration, airframe=args.airframe,
    )  # fmt: skip
    start_at_s = NodeConfig().start_at_s if args.start_at is None else args.start_at
    if not (start_at_s > 0 and math.isfinite(start_at_s)):
        raise UsageError(f"--start-at must be a positive number of seconds, got {start_at_s!r}")
    vehicle_disturbance = shifted_spec(args.disturbance, start_at_s or 0.0)
    spec = parse_disturbance_spec(vehicle_disturbance)  # the node logs d in vehicle time
    out = args.out or default_out_dir(f"fly-{args.mission}-{ctl.label}")
    out = Path(out)
    node_cfg = NodeConfig(
        mission=offline_cfg.mission,
        observer=offline_cfg.observer,
        gains=flight_cfg.gains,  # what the flight-model run flies (per-airframe limits)
        observer_gains=flight_cfg.observer_gains,
        options=flight_cfg.options,
        airframe=flight_airframe(args.airframe),
        instance=args.instance,
        duration_s=offline_cfg.duration,
        start_at_s=start_at_s,
        disturbance=spec,
        log_path=out / "timeseries.csv",
        tlog_path=out / "link.tlog",
        connect_timeout_s=args.connect_timeout,
        ready_timeout_s=args.ready_timeout,
        controller_deadline=speed == 0.0,  # real time: the autopilot does not wait
        # PX4: the node joins the vehicle's lockstep (docs/lockstep-participants.md)
        lockstep_participant=args.autopilot == "px4" and speed != 0.0,
        **ctl.node_fields(),
    )
    # the vehicle's, the autopilot's (embedded or PX4) and the node's ports, once every value
    # is checked (a bad value is the cause to name first) and before anything is written
    check_instance_ports(args.instance, 1, "--instance", node=True)
    paper = ctl.kind is not None
    run_dir = RunDirectory(out, "fly", {
        "mission": args.mission, **ctl.manifest,
        "observer": node_cfg.observer if paper else None,
        "gains": offline_cfg.gains_label if paper else None, "autopilot": args.autopilot,
        "attitude_controller": args.attitude_controller, "estimator": args.estimator,
        "airframe": args.airframe, "speed": args.speed, "disturbance": args.disturbance,
        "feedforward": args.feedforward, "duration_s": offline_cfg.duration,
        "seed": args.seed, "instance": args.instance, "observer_model": node_cfg.reading,
        "mission_start_autopilot_s": start_at_s, "vehicle_disturbance": vehicle_disturbance,
        "autopilot_params": args.params,
        "pin_cpus": None if pinned is None else {"vehicle_autopilot": pinned[0],
                                                 "node": pinned[1]},
    })  # fmt: skip
    return _Plan(speed, signing_key, offline_cfg, flight_cfg, start_at_s, vehicle_disturbance,
                 out, node_cfg, run_dir, ctl,
                 args.airframe if args.estimator == "ekf" else None, pinned)


class _Flight:
    """The processes and the offboard node of one run: started, flown, stopped by pid."""

    def __init__(self, args: argparse.Namespace, plan: _Plan,
                 on_mission_done: Callable[[], None] | None = None,
                 children: dict[str, ForkedCommand] | None = None) -> None:
        self.args, self.plan = args, plan
        self.on_mission_done = on_mission_done
        self.children = children if children is not None else {}  # forked, waiting
        self.tel = fly_telemetry.FlyTelemetry(args)  # Zenoh telemetry (runtime/fly_telemetry.py)
        self.node = None  # built by build_node, while the processes start
        self.sock = None  # the API port, bound by bind before anything starts
        self.procs: list[tuple[str, subprocess.Popen | ForkedCommand]] = []
        self._progress_origin: tuple[float, float] | None = None
        self.px4 = None
        self.logs: list = []
        self.crash_watch = CrashWatch(plan.out / "vehicle.log")
        self.signals: list[int] = []  # the signals that ended the run (the first one counts)
        self.stopping = False
        self.result = None
        self.plotting_import: threading.Thread | None = None  # started when the flight ends
        self.failure = ""
        self.lost: set[str] = set()
        self.wall0 = 0.0
        self.placement = (MissionPlacement(plan.pinned_cpus)
                          if plan.pinned_cpus is not None else None)

    def bind(self) -> None:
        """Bind the API port first: a busy port fails before anything starts (the node,
        built later, takes the socket over)."""
        from quadsil.bridge.offboard.offboard_node import bind_api_port
        from quadsil.model.port_layout import api_remote_port

        cfg = self.plan.node_cfg
        port = api_remote_port(cfg.instance)
        try:
            self.sock = bind_api_port(cfg.host, port)
        except OSError as exc:
            self.plan.run_dir.finish("failed", reason=f"cannot bind 127.0.0.1:{port}: {exc}")
            raise UsageError(f"cannot bind the API port 127.0.0.1:{port}: {exc}") from None

    def build_node(self):
        """The offboard node on the bound API port: its controller built and its kernels
        loaded (seconds on a first run), its logs opened."""
        self.node = self.tel.node(self.plan.node_cfg, signing_key=self.plan.signing_key)
        self.node.abort_check = self._abort_check
        self.node.on_mission_done = self._mission_done
        if self.placement is not None:
            self.node.on_mission_start = self._mission_start
        sock, self.sock = self.sock, None
        self.node.open(sock)
        return self.node

    def _mission_start(self) -> None:
        """--pin-cpus: the vehicle and the autopilot together on one CPU, the node on another."""
        self.placement.pin({name: p.pid for name, p in self.procs
                            if name in ("vehicle", "autopilot")})

    def _mission_done(self) -> None:
        if self.placement is not None:
            self.placement.release()  # landing and the offline comparison: any CPU
        if self.on_mission_done is not None:
            self.on_mission_done()

    def _abort_check(self) -> str | None:
        crash = self.crash_watch.poll()
        if crash:
            return f"the vehicle crashed ({crash})"
        for name, p in self.procs:
            rc = p.poll()
            if rc is not None:
                return f"the {name} process exited with code {rc}"
        if self.px4 is not None and not self.px4.running():
            return f"PX4 SITL exited with code {self.px4.process.returncode}"
        return None

    def _on_term(self, signum, _frame) -> None:
        self.signals.append(signum)
        if len(self.signals) == 1 and not self.stopping:
            raise KeyboardInterrupt  # once: a second signal must not cut the clean-up short

    def _progress_text(self) -> str | None:
        """``autopilot t = 18.2 s, mission 3.2 / 20 s, 4.1x real time, phase mission``."""
        node, sample = self.node, self.node.last_sample
        if sample is None:
            wall = time.perf_counter() - self.wall0
            return f"waiting for the autopilot, {wall:.0f} s ({FIRST_RUN})"
        t = sample.time_usec * 1e-6
        now = time.perf_counter()
        if self._progress_origin is None:
            self._progress_origin = (t, now)
        t0, wall0 = self._progress_origin
        rate = f", {(t - t0) / (now - wall0):.1f}x real time" if now - wall0 > 1.0 else ""
        mission = (f", mission {node.t_mission:.1f} / {node.cfg.duration:g} s"
                   if node.phase >= 2 else "")
        return f"autopilot t = {t:.1f} s{mission}{rate}, phase {node.phase.name.lower()}"

    def fly(self) -> None:
        """Start the processes, fly the mission, stop everything (also on a signal)."""
        from quadsil.runtime.processes import stop_all

        # Ctrl-C and SIGTERM end the flight the same way: stop everything, write the run
        # directory (SIGINT explicitly: a shell may start background jobs with SIGINT ignored).
        old_handlers = {s: signal.signal(s, self._on_term) for s in (signal.SIGTERM,
                                                                     signal.SIGINT)}
        self.wall0 = time.perf_counter()
        try:
            self.tel.open()
            self._start_processes()
            # the node is built while the processes start (interpreters, imports, kernels)
            with ProgressPoller(elapsed_text(f"preparing the offboard node ({FIRST_RUN})"),
                                progress_wanted(self.args.quiet)):
                self.build_node()
            if not self.failure:
                a = self.args
                print(f"quadsil fly: {a.mission} with {self.plan.controller.label} on "
                      f"{a.airframe}, "
                      f"{a.autopilot} autopilot, speed {a.speed}; run directory {self.plan.out}",
                      flush=True)
                with ProgressPoller(self._progress_text, progress_wanted(a.quiet)):
                    self.result = self.node.fly()
        except KeyboardInterrupt:
            self.failure = "interrupted"
        except SystemError as exc:
            # numba, boxing a compiled function's result, can turn the KeyboardInterrupt that
            # _on_term raised meanwhile into a SystemError caused by it: the same interrupt
            if not isinstance(exc.__cause__, KeyboardInterrupt):
                raise
            self.failure = "interrupted"
        finally:
            self.stopping = True
            if self.placement is not None:  # a mission cut short: its CPUs back as well
                self.placement.release()
            if self.args.plot and not self.signals:
                # matplotlib, imported while this thread waits for the processes to stop
                self.plotting_import = threading.Thread(
                    target=importlib.import_module, args=("quadsil.runtime.plots",),
                    name="import plots", daemon=True)
                self.plotting_import.start()
            # the processes that exited before we stopped them
            self.lost = {name for name, p in self.procs if p.poll() is not None}
            if self.node is not None:
                self.node.close()
            if self.sock is not None:  # the node was never built
                self.sock.close()
            self.tel.close()
            if self.px4 is not None:
                with contextlib.suppress(Exception):
                    self.px4.stop()
            stop_all(self.procs)
            for fh in self.logs:
                fh.close()
            for signum, handler in old_handlers.items():
                signal.signal(signum, handler)

    def _start_processes(self) -> None:
        """The vehicle and embedded autopilot processes, or PX4 SITL (its failure: one line)."""
        args, plan = self.args, self.plan
        out = plan.out
        for name, cmd in self.tel.commands(process_commands(args, out, plan.speed,
                                                             plan.vehicle_disturbance)):
            proc, fh = start_command(cmd, out / f"{name}.log", self.children.pop(name, None))
            if fh is not None:
                self.logs.append(fh)  # closed by fly()
            self.procs.append((name, proc))
        if args.autopilot == "px4":
            from quadsil.bridge.px4.sitl import (
                Px4SitlError,
                start_px4_sitl,
            )
            from quadsil.runtime.px4_up import inner_loop_params

            try:  # the embedded autopilot's inner loop, under the user's --param
                self.px4 = start_px4_sitl(instance=args.instance, airframe=args.airframe,
                                          run_dir=out,
                                          params={**inner_loop_params(), **(args.params or {})})
                # started; readiness (pre-arm checks) is the node's to wait for, as with the
                # embedded autopilot, so a denied arming reads the same
                self.px4.wait_started(timeout_s=args.connect_timeout)
            except (Px4SitlError, OSError) as exc:
                # one line here; PX4's last output is in px4-<i>.log of the run directory
                msg = str(exc).splitlines()[0].removesuffix("; last output:")
                self.failure = f"PX4 SITL: {msg}"


def _land(plan: _Plan, flight: _Flight) -> _Outcome:
    """How the run ended (crash, signal, lost process, write errors), written to the manifest
    provisionally before the offline comparison runs (which takes a while)."""
    total_wall = time.perf_counter() - flight.wall0
    result, failure, signals = flight.result, flight.failure, flight.signals
    status = result.status.value if result is not None else "failed"
    if result is not None and not result.ok:
        failure = f"{result.status.value}: {result.reason}"
    final = vehicle_final(plan.out)
    if final.get("contact") == "crashed":
        crash = final.get("crash_reason", "crashed")
        if flight.crash_watch.seen:  # the flight stopped at the crash: say it once
            failure = f"the vehicle crashed ({flight.crash_watch.seen}); everything stopped"
        else:
            failure = f"the vehicle crashed ({crash})" + (f"; {failure}" if failure else "")
        status = "crashed"
    ended = run_ended(signals, result, flight.lost, final)
    if signals:
        failure = f"stopped by {signal.Signals(signals[0]).name}"
    node = flight.node
    write_errors = [f.error for f in (node.csv, node.tlog) if f is not None and f.error]
    write_errors += final.get("log_errors") or []
    for err in write_errors:
        plan.run_dir.note_write_error(err)
    if write_errors:
        status_of_data = f"run directory incomplete ({'; '.join(write_errors)})"
        failure = f"{failure}; {status_of_data}" if failure else status_of_data
        if ended == "completed":
            ended = "write error"
    lockstep = lockstep_account(plan.out, plan.node_cfg.instance)
    plan.run_dir.finish(ended, provisional=True, reason=failure, flight=status,
                        total_wall_s=total_wall, vehicle_final=final,
                        lockstep_participants=lockstep)
    return _Outcome(status, ended, failure, final, write_errors, total_wall, lockstep)


class _Plots:
    """The run's PNG figures (analysis/fly_report.py): the disturbance's, which needs no
    offline run, drawn while the offline runs fly; the tracking figure once they are in."""

    def __init__(self, args: argparse.Namespace, plan: _Plan, outcome: _Outcome) -> None:
        self.out, self.outcome = plan.out, outcome
        self.wanted = bool(args.plot) and (plan.out / "timeseries.csv").exists()
        self.rows = None
        self.title = ""

    def _failed(self, exc: Exception) -> None:
        self.wanted = False
        print(f"quadsil fly: plots not written: {exc}", file=sys.stderr)

    def first(self) -> None:
        """The mission's rows read and the disturbance figure written."""
        from quadsil.analysis.fly_report import disturbance_plot, mission_rows, run_title

        if not self.wanted or self.outcome.write_errors:
            return
        try:
            self.rows = mission_rows(self.out / "timeseries.csv")
            self.title = run_title(self.out)
            if self.rows is not None:
                disturbance_plot(self.rows, self.out, self.title)
        except (OSError, ValueError) as exc:
            self._failed(exc)

    def rest(self, offline: Any) -> None:
        """The tracking figure, SIL against ``offline``."""
        from quadsil.analysis.fly_report import tracking_plot

        if not self.wanted or self.rows is None or self.outcome.write_errors:
            return
        try:
            tracking_plot(self.rows, offline, self.out, self.title)
        except (OSError, ValueError) as exc:
            self._failed(exc)


def _compare(args: argparse.Namespace, plan: _Plan, flight: _Flight, outcome: _Outcome,
             plots: _Plots, runs: _OfflineRuns) -> tuple[dict, Any]:
    """The offline runs' results (cancelled after a signal: out promptly) and the run's
    summary."""
    result, node, ctl = flight.result, flight.node, plan.controller
    skip = ("stopped by a signal" if flight.signals
            else "the controller failed in flight" if outcome.status == "controller_failed"
            else None)  # fmt: skip
    shown = ProgressPoller(elapsed_text(f"flying the offline comparison ({FIRST_RUN})"),
                           progress_wanted(args.quiet) and skip is None)
    if skip is not None:
        runs.cancel()
    if flight.plotting_import is not None:
        flight.plotting_import.join()
    with shown:  # this process draws the figure that needs no offline run meanwhile
        plots.first()
        offline, paper, skip, sigmas = (runs.result() if skip is None
                                        else (None, None, skip, None))
    summary = {
        "mission": args.mission,
        "controller": ctl.spec,
        "controller_class": ctl.manifest["controller_class"],
        "status": outcome.status,
        "ended": outcome.ended,
        "reason": outcome.failure,
        "sim_s": result.sim_s if result else 0.0,
        "wall_s": result.wall_s if result else 0.0,
        "total_wall_s": outcome.total_wall,
        "hover_thrust": node.thrust_model.hover,
        "sil": result.axes if result else node.indices(),
        "offline": offline.axes if offline else None,
        "offline_model": "flight",
        "offline_status": offline.status if offline else f"not run ({skip})",
        "paper": paper.axes if paper else None,
        # the sensors' floor where the autopilot estimates from them (not --estimator truth)
        "sensor_floor": (sensor_floor(args.airframe, result.sim_s, sigmas)
                         if result and plan.floor_airframe and result.sim_s > 0 else None),
    }
    return summary, offline


def _fly_offline(plan: _Plan) -> tuple[Any, Any, str | None, dict | None]:
    """The offline runs of the comparison: (flight model's, paper model's, why not run), and
    the sensors' floor per axis before its scaling to the flight's duration
    (analysis/fly_report.py ``sensor_floor_sigmas``; None without one)."""
    from quadsil.analysis.fly_report import sensor_floor_sigmas

    sigmas = sensor_floor_sigmas(plan.floor_airframe) if plan.floor_airframe else None
    return (*_offline_runs(plan), sigmas)


def _offline_runs(plan: _Plan) -> tuple[Any, Any, str | None]:
    """(flight model's offline run, paper model's, why they were not run)."""
    from quadsil.sim.flight_runner import run_flight
    from quadsil.sim.runner import run_offline

    ctl = plan.controller
    if ctl.kind is not None:
        return run_flight(plan.flight_cfg), run_offline(plan.offline_cfg), None
    # a plug-in of its own: the same controller offline, built anew
    from quadsil.control.plugin import ControllerError
    from quadsil.sim.plugin_runner import run_plugin

    record = {"plugin": ctl.spec, "plugin_params": ctl.params}
    try:
        offline = run_flight(dataclasses.replace(plan.flight_cfg, **record), ctl.build())
        paper = run_plugin(dataclasses.replace(plan.offline_cfg, **record), ctl.build())
    except ControllerError as exc:
        return None, None, f"the controller failed offline: {exc}"
    return offline, paper, None


def _write_results(args: argparse.Namespace, plan: _Plan, outcome: _Outcome, summary: dict,
                   offline: Any, plots: _Plots) -> None:
    """indices.json, ``--json``, the plots and the final manifest."""
    from quadsil.runtime.rundir import write_json_atomic

    run_dir, write_errors = plan.run_dir, outcome.write_errors
    try:
        run_dir.write_json("indices.json", summary)
    except OSError as exc:
        write_errors.append(f"indices.json: {exc.strerror or exc}")
        run_dir.note_write_error(write_errors[-1])
        print(f"quadsil fly: indices.json not written: {exc.strerror or exc}", file=sys.stderr)
    if args.json:
        write_json_atomic(args.json, summary)
    plots.rest(offline)
    try:
        run_dir.finish(outcome.ended, reason=outcome.failure, flight=outcome.status,
                       sim_s=summary["sim_s"], wall_s=summary["wall_s"],
                       total_wall_s=outcome.total_wall, vehicle_final=outcome.final,
                       lockstep_participants=outcome.lockstep)
    except OSError as exc:  # the provisional manifest stays (how the run ended)
        print(f"quadsil fly: manifest not completed: {exc.strerror or exc}", file=sys.stderr)


def _report(args: argparse.Namespace, plan: _Plan, flight: _Flight, outcome: _Outcome,
            summary: dict, offline: Any) -> int:
    """Print the SIL vs offline table and how the run ended; the exit code."""
    from quadsil.bridge.offboard.status import FlightStatus

    result, out, failure = flight.result, plan.out, outcome.failure
    if result is not None and result.samples and not flight.signals:
        rate = summary["sim_s"] / summary["wall_s"] if summary["wall_s"] > 0 else math.inf
        if offline is not None:
            print(comparison_table(summary["sil"], summary["offline"], summary["paper"],
                                   summary["sensor_floor"]))
            against = (f"offline: flight model ({args.airframe}, ideal state, no link), paper: "
                       "paper model; ")
        else:
            from quadsil.runtime.offline_runs import format_axes_table

            print(format_axes_table(summary["sil"]))
            against = f"offline: {summary['offline_status']}; "
        print(f"SIL: {summary['sim_s']:.2f} s flown in {summary['wall_s']:.2f} s wall "
              f"({rate:.1f}x real time), {outcome.total_wall:.1f} s with start-up and landing; "
              f"{against}hover thrust {flight.node.thrust_model.hover:.3f}")
        if summary["sensor_floor"] and offline is not None:
            print("floor: the least IAE(estimate) + IAE(truth) the sensors allow any "
                  "estimator; near or below it, SIL/offline measures the sensor noise")
    print(f"run directory: {out}")
    if flight.signals:
        sys.stderr.write(f"quadsil: fly {failure}; run directory {out} ({outcome.ended})\n")
        return 128 + flight.signals[0]
    if failure or (result is not None and result.status != FlightStatus.COMPLETED):
        sys.stderr.write(f"quadsil: fly failed: {failure}\n")
        return 1
    return 0
