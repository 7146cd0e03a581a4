"""``quadsil up``: vehicle(s) + autopilot(s) (embedded or PX4), up until Ctrl-C or SIGTERM.

Starts N ``quadsil vehicle`` processes (instance i listens on TCP 127.0.0.1:4560+i) and N
``quadsil autopilot`` processes connected to them, prints the MAVLink ports for ground
stations and scripts, and stays up: in real time by default, in lockstep at most N x real
time with ``--speed N`` (``max``: as fast as the machine goes). A vehicle whose vehicle or
autopilot process dies is taken down alone (its other process stopped, one line said); on
Ctrl-C/SIGTERM, or when no vehicle is left, it stops every process it started, by pid.

Zenoh telemetry is on by default (``--no-zenoh`` turns it off): every vehicle publishes
``quadsil/v<i>/truth`` and ``actuators``, every autopilot ``state``, ``status`` and ``events``,
on one loopback mesh (tcp/127.0.0.1:7447 unless ``--zenoh-connect``). ``--missions zenoh``
also serves the Zenoh mission interface (``quadsil/v<i>/mission/*``) from this process, one
offboard mission service per vehicle, which binds UDP 14540+i only while a mission flies; the
default ``--missions none`` leaves 14540+i to MAVSDK scripts. Its missions fly ``--controller``
(a built-in or a plug-in, as ``quadsil fly`` takes it; checked before anything starts).
``--autopilot px4``: PX4 SITL instead of the embedded autopilot, one instance per vehicle in
lockstep with it (quadsil/runtime/px4_up.py).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from quadsil.model.port_layout import (
    GCS_REMOTE_PORT,
    api_local_port,
    api_remote_port,
    gcs_local_port,
    hil_port,
)
from quadsil.runtime.controller_options import add_controller_arguments, flight_controller
from quadsil.runtime.errors import UsageError
from quadsil.runtime.forked_command import fork_commands, start_command
from quadsil.runtime.instance_ports import MAX_INSTANCE, check_instance_ports, instance_number
from quadsil.runtime.per_process import describe, parse_per_process, per_process_for
from quadsil.runtime.processes import parse_priority, raise_priority, stop_all
from quadsil.runtime.px4_up import (
    PX4_REPORT_RATES,
    Px4Fleet,
    check_px4_options,
    vehicle_clock_args,
)
from quadsil.runtime.realtime_report import (
    DeadlineReports,
    format_lines,
    report_path,
)
from quadsil.runtime.signing_options import add_signing_argument, signing_key_from
from quadsil.runtime.zenoh_options import (
    MISSION_RATES,
    add_telemetry_rate_argument,
    add_zenoh_security_arguments,
    check_zenoh_endpoints,
    check_zenoh_reachable,
    open_zenoh,
    telemetry_rate_args,
    telemetry_rates,
    zenoh_endpoint_syntax,
    zenoh_security,
    zenoh_security_args,
)

log = logging.getLogger(__name__)

MAX_VEHICLES = 32
DEFAULT_EP = "tcp/127.0.0.1:7447"


def default_params_dir() -> Path:
    """Where parameters persist per instance: $QUADSIL_PARAMS_DIR or ~/.quadsil/params."""
    env = os.environ.get("QUADSIL_PARAMS_DIR")
    return Path(env) if env else Path.home() / ".quadsil" / "params"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("up", help="start vehicle(s) and autopilot(s) for a GCS or a script")
    p.add_argument("--vehicles", type=int, default=1, help="number of vehicles (instances 0..N-1)")
    p.add_argument(
        "--autopilot", choices=("embedded", "px4"), default="embedded",
        help="embedded (default): quadsil's autopilot; px4: PX4 SITL from $QUADSIL_PX4_BUILD, "
             "one instance per vehicle, in lockstep with its vehicle (1x real time, or --speed)",
    )  # fmt: skip
    p.add_argument(
        "--speed",
        type=_lockstep_speed,
        default=None,
        metavar="N|max",
        help="lockstep at most N x real time, or max (as fast as the machine goes); "
        "default: real time, wall-clock paced",
    )
    p.add_argument(
        "--realtime", action="store_true",
        help="real time on the wall clock (the default without --speed), said explicitly",
    )  # fmt: skip
    p.add_argument(
        "--report-interval", type=float, default=10.0, metavar="S",
        help="real time: print every vehicle's missed deadlines every S seconds (0: only at "
             "exit; default 10)",
    )  # fmt: skip
    p.add_argument(
        "--deadline-dir", type=Path, default=None, metavar="DIR",
        help="real time: where each vehicle writes its deadline statistics every second "
             "(DIR/vehicle-<i>.json; default: a temporary directory removed at exit)",
    )  # fmt: skip
    p.add_argument(
        "--per-process", type=parse_per_process, default=None, metavar="K|auto",
        help="real time: host K vehicles in one process and their K autopilots in another "
             "(one wake-up per step for K; each keeps its logs, Zenoh telemetry and signing; "
             "python -m quadsil.runtime.swarm_host); default auto: one process each up to "
             "one vehicle per CPU, then ceil(N / CPUs) per process, at most 4",
    )  # fmt: skip
    p.add_argument(
        "--priority", type=parse_priority, default=None, metavar="fifo:N|nice:N",
        help="real time: once a vehicle and its autopilot are in their loops, run them with "
             "SCHED_FIFO priority N (1..99) or nice N (-20..19), so that other work on the "
             "machine delays their steps less (needs root or CAP_SYS_NICE; default: unchanged)",
    )  # fmt: skip
    p.add_argument(
        "--first-instance", type=instance_number, default=0,
        help="instance of the first vehicle, 0..99 (ports +I; default 0)"
    )
    p.add_argument("--airframe", default="iris", help="airframe of every vehicle (iris, x500, ...)")
    p.add_argument("--estimator", choices=("ekf", "truth"), default="ekf",
                   help="the autopilots' estimator: ekf (default) or truth")
    p.add_argument("--attitude-controller", choices=("px4", "rfbl"), default="px4",
                   help="the autopilots' inner loop: px4 (default) or rfbl")
    p.add_argument("--seed", type=int, default=0, help="seed of the first vehicle (then +1 each)")
    p.add_argument("--params-dir", type=Path, default=None, help="default: ~/.quadsil/params")
    p.add_argument(
        "--out", type=Path, default=None, help="vehicle run directories (default: no logs)"
    )
    p.add_argument(
        "--no-zenoh", dest="zenoh", action="store_false",
        help="no Zenoh telemetry (default: on, loopback mesh at tcp/127.0.0.1:7447)",
    )  # fmt: skip
    p.add_argument(
        "--zenoh-connect", type=zenoh_endpoint_syntax, default=None, metavar="ENDPOINT",
        help="join the Zenoh session at ENDPOINT (tcp/127.0.0.1:PORT: a router, a script's "
             "peer session) instead of meshing at 7447",
    )  # fmt: skip
    add_telemetry_rate_argument(p)
    add_zenoh_security_arguments(p)
    p.add_argument(
        "--missions", choices=("none", "zenoh"), default="none",
        help="zenoh: serve quadsil/v<i>/mission/* here (binds UDP 14540+i while a mission "
             "flies); none (default): leave 14540+i to MAVSDK scripts",
    )  # fmt: skip
    add_controller_arguments(p)
    add_signing_argument(p)
    p.set_defaults(func=run)


def _vehicle_of(name: str) -> int | None:
    """The instance of a process named ``vehicle i`` or ``autopilot i``; None for a host of
    several (``--per-process``), whose exit stops everything."""
    kind, _, instance = name.partition(" ")
    return int(instance) if kind in ("vehicle", "autopilot") and instance.isdigit() else None


def _lockstep_speed(text: str) -> float:
    """``--speed``: a positive real-time factor, or ``max`` (infinity: unpaced lockstep)."""
    if text.strip().lower() == "max":
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants a number or max, got {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be positive, got {text!r}")
    return value


def _hosted(args: argparse.Namespace) -> bool:
    """Real-time vehicles with the embedded autopilot: the runs a swarm host can hold."""
    return args.speed is None and args.autopilot != "px4"


def _commands(args: argparse.Namespace) -> list[tuple[str, list[str]]]:
    """The processes to start, named: a vehicle and an autopilot per instance, or with
    ``--per-process K`` groups of K of each in a swarm host (quadsil/runtime/swarm_host.py)."""
    verbosity = ["-v"] * int(getattr(args, "verbose", 0) or 0)
    params_dir = args.params_dir or default_params_dir()
    first = args.first_instance
    instances = range(first, first + args.vehicles)
    vehicles = [_vehicle_args(args, i) for i in instances]
    autopilots = [] if args.autopilot == "px4" else [  # PX4 SITL: Px4Fleet (runtime/px4_up.py)
        _autopilot_args(args, i, params_dir) for i in instances]
    k = per_process_for(getattr(args, "per_process", None), args.vehicles, _hosted(args))
    if k <= 1:
        py = [sys.executable, "-m", "quadsil", *verbosity]
        return ([(f"vehicle {i}", [*py, "vehicle", *a]) for i, a in zip(instances, vehicles)]
                + [(f"autopilot {i}", [*py, "autopilot", *a])
                   for i, a in zip(instances, autopilots)])
    host = [sys.executable, "-m", "quadsil.runtime.swarm_host", *verbosity]
    out = []
    for what, lists in (("vehicles", vehicles), ("autopilots", autopilots)):
        for g in range(0, len(lists), k):
            last = min(first + g + k, first + args.vehicles) - 1
            out.append((f"{what} {first + g}..{last}",
                        [*host, what, json.dumps(lists[g:g + k])]))
    return out


def _vehicle_args(args: argparse.Namespace, i: int) -> list[str]:
    """``quadsil vehicle`` arguments of instance ``i``."""
    veh = ["--airframe", args.airframe, "--instance", str(i)]
    veh += ["--seed", str(args.seed + i - args.first_instance)]
    if args.autopilot == "px4":
        veh += vehicle_clock_args(args.speed)
    elif args.speed is None:
        veh += ["--realtime"]
        if getattr(args, "deadline_dir", None) is not None:
            veh += ["--deadline-report", str(report_path(args.deadline_dir, i))]
    elif math.isinf(args.speed):
        veh += ["--lockstep"]
    else:
        veh += ["--lockstep", "--speed", f"{args.speed:g}"]
    veh += ["--out", str(args.out / f"vehicle-{i}")] if args.out else ["--no-log"]
    return veh + _zenoh_args(args)


def _autopilot_args(args: argparse.Namespace, i: int, params_dir: Path) -> list[str]:
    """``quadsil autopilot`` arguments of instance ``i``."""
    ap = ["--instance", str(i), "--airframe", args.airframe]
    ap += ["--estimator", args.estimator, "--attitude-controller", args.attitude_controller]
    ap += ["--params-dir", str(params_dir)]
    if args.speed is not None and not math.isinf(args.speed):
        # The vehicle steps in lockstep as fast as answers come; the autopilot holds its
        # answers to keep simulated time at N x real time.
        ap += ["--pace", f"{args.speed:g}"]
    if args.speed is not None:
        # In lockstep a program may join it (docs/lockstep-participants.md): the autopilot,
        # where the answers are used, holds its steps for them
        ap += ["--participants"]
    if args.speed is not None and args.missions == "zenoh":
        # The mission service's offboard nodes answer each ODOMETRY before the vehicle
        # steps on, so a mission flies the same at any speed and load.
        ap += ["--offboard-lockstep"]
    ap += _zenoh_args(args)
    if getattr(args, "signing_key", None) is not None:
        ap += ["--signing-key", str(args.signing_key)]
    return ap


def _zenoh_args(args: argparse.Namespace) -> list[str]:
    """``--zenoh`` or ``--zenoh-connect ENDPOINT`` for a child (none with ``--no-zenoh``)."""
    if not getattr(args, "zenoh", False):
        return []
    ep = getattr(args, "zenoh_connect", None)
    return ((["--zenoh-connect", ep] if ep else ["--zenoh"]) + telemetry_rate_args(args)
            + zenoh_security_args(args))



class _Missions:
    """The Zenoh mission interface of every vehicle, served from this process."""

    def __init__(self, instances: range, airframe: str, connect: str | None = None,
                 rates: dict | None = None, speed: float | None = None,
                 controller: dict | None = None, security=None,
                 allow_remote: bool = False) -> None:
        from quadsil.bridge.offboard.offboard_node import NodeConfig
        from quadsil.bridge.zenoh.mission_service import MissionServer
        from quadsil.bridge.zenoh.offboard import OffboardMissionService
        from quadsil.bridge.zenoh.session import open_process_session
        from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
        from quadsil.bridge.zenoh.telemetry_schema import vehicle_name
        from quadsil.vehicle.flight_vehicle import flight_airframe

        self.session = open_process_session(connect=connect, allow_remote=allow_remote,
                                            security=security)
        self.parts: list = []
        frame = flight_airframe(airframe)
        for i in instances:
            # the offboard node publishes what it alone knows; the rest is the processes'
            pub = TelemetryPublisher(self.session, vehicle_name(i), rates or MISSION_RATES)
            # no update budget (NodeConfig.controller_deadline): the nodes of every vehicle
            # share this process, and its wall clock would time their turns, not the law
            base = NodeConfig(instance=i, airframe=frame, **(controller or {}))
            svc = OffboardMissionService(base, pub, hold_port=False, speed=speed)
            svc.watch_truth(self.session, vehicle_name(i))
            self.parts.append((pub, svc, MissionServer(self.session, vehicle_name(i), svc)))

    def close(self) -> None:
        for _pub, svc, _server in self.parts:
            svc.abort("quadsil up is stopping")
        for pub, svc, server in self.parts:
            svc.join(10.0)
            svc.close()
            server.close()
            pub.close()
        self.session.close()



def run(args: argparse.Namespace) -> int:
    if not 1 <= args.vehicles <= MAX_VEHICLES:
        raise UsageError(f"--vehicles must be between 1 and {MAX_VEHICLES}")
    if not 0 <= args.first_instance <= MAX_INSTANCE + 1 - args.vehicles:
        raise UsageError(f"instances must stay within 0..{MAX_INSTANCE}")
    if args.speed is not None and not args.speed > 0:
        raise UsageError("--speed must be positive")
    if args.realtime and args.speed is not None:
        raise UsageError("--realtime and --speed contradict each other (--speed is lockstep)")
    if not args.report_interval >= 0:
        raise UsageError("--report-interval must be >= 0 seconds")
    hosted = _hosted(args)
    if args.per_process is not None and args.per_process > 1 and not hosted:
        raise UsageError("--per-process K > 1 hosts real-time vehicles and embedded "
                         "autopilots; drop --speed (or --autopilot px4), or --per-process")
    args.per_process_given = args.per_process
    args.per_process = per_process_for(args.per_process, args.vehicles, hosted)
    px4_build = check_px4_options(args) if args.autopilot == "px4" else None
    signing_key_from(args)  # a bad key file: a one-line error before anything starts
    controller = flight_controller(args)  # a bad --controller, likewise
    if args.missions != "zenoh" and (controller.spec != "rfbl" or args.controller_param
                                     or args.controller_params):
        raise UsageError("--controller flies the missions of --missions zenoh; without them "
                         "the offboard client is yours")
    if args.signing_key is not None and args.missions == "zenoh":
        raise UsageError("--signing-key does not work with --missions zenoh yet (its offboard "
                         "node does not sign)")
    if args.zenoh_connect and not args.zenoh:
        raise UsageError("--zenoh-connect and --no-zenoh contradict each other")
    if args.zenoh:
        telemetry_rates(args, {})  # a bad --telemetry-rate: one line before anything starts
        security = check_zenoh_endpoints(args, "--zenoh-connect")
        check_zenoh_reachable(args, "--zenoh-connect", security)
    # in lockstep (and always under PX4) the holder takes participants on UDP 4560+i
    check_instance_ports(args.first_instance, args.vehicles, "--first-instance",
                         participants=args.speed is not None or args.autopilot == "px4")
    stop = {"flag": False}

    def _on_signal(signum, _frame) -> None:
        stop["flag"] = True

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    procs: list[tuple[str, subprocess.Popen]] = []
    missions = fleet = None
    code = 0
    reports, tmp = _deadline_reports(args) if px4_build is None else (None, None)
    next_report = time.monotonic() + args.report_interval
    prioritised: set[int] = set()
    cmds = _commands(args)
    # copies of this process that skip a new interpreter's start-up (forked_command.py)
    children = fork_commands(cmds)
    try:
        for name, cmd in cmds:
            procs.append((name, start_command(cmd, None, children.pop(name, None))[0]))
        if px4_build is not None:
            fleet = _start_px4(args, px4_build, procs)
        if args.missions == "zenoh":
            first = args.first_instance
            missions = _Missions(range(first, first + args.vehicles), args.airframe,
                                 args.zenoh_connect, telemetry_rates(args, MISSION_RATES),
                                 args.speed, controller.node_fields(), zenoh_security(args),
                                 args.allow_remote)
        clock = (
            "PX4 SITL in lockstep at 1x real time" if fleet is not None and args.speed is None
            else "real time" if args.speed is None
            else "lockstep, as fast as the machine goes" if math.isinf(args.speed)
            else f"lockstep at most {args.speed:g}x"
        )  # fmt: skip
        print(f"quadsil up: {args.vehicles} x {args.airframe}, {clock}", flush=True)
        if args.vehicles > 1 and hosted:
            print(f"  {describe(args.per_process_given, args.per_process)}", flush=True)
        for i in range(args.first_instance, args.first_instance + args.vehicles):
            print(
                f"  vehicle {i} (system id {i + 1}): GCS udp 127.0.0.1:{GCS_REMOTE_PORT} "
                f"(from {gcs_local_port(i)}), API udp 127.0.0.1:{api_remote_port(i)} "
                f"(from {api_local_port(i)}), HIL tcp 127.0.0.1:{hil_port(i)}",
                flush=True,
            )
        if args.zenoh:
            print(f"  Zenoh telemetry: quadsil/v<i>/** on {args.zenoh_connect or DEFAULT_EP}"
                  + (", missions quadsil/v<i>/mission/*" if missions else ""), flush=True)
        print("  Ctrl-C to stop", flush=True)
        down: set[str] = set()  # processes of vehicles that are down (stopped or exited)
        while not stop["flag"]:
            for name, p in procs:
                rc = None if name in down else p.poll()
                if rc is None:
                    continue
                code = 1
                lost = _vehicle_of(name)
                rest = [n for n, _ in procs if n not in down and _vehicle_of(n) != lost]
                if lost is None or not rest:
                    print(f"quadsil up: {name} exited with code {rc}; stopping", flush=True)
                    stop["flag"] = True
                    break
                # one vehicle down: stop its other process, the others fly on
                peers = [(n, q) for n, q in procs if _vehicle_of(n) == lost and n != name]
                stop_all(peers)
                down.update([name, *(n for n, _ in peers)])
                print(f"quadsil up: {name} exited with code {rc}; vehicle {lost} is down, "
                      f"{len({_vehicle_of(n) for n in rest})} vehicle(s) go on", flush=True)
            if reports is not None and args.priority and len(prioritised) < len(procs) // 2:
                _prioritise_running(procs, reports, prioritised, args)
            due = args.report_interval > 0 and time.monotonic() >= next_report
            if reports is not None and due:
                next_report += args.report_interval
                _print_report(f"deadlines over the last {args.report_interval:g} s",
                              reports.interval())
            time.sleep(0.2)
    finally:
        for child in children.values():  # never given its command (a failure before it)
            child.cancel()
        if missions is not None:
            missions.close()
        if fleet is not None:
            fleet.stop()
        stop_all(procs)
        for s, h in old.items():
            signal.signal(s, h)
        if reports is not None:  # the vehicles wrote their final figures when they stopped
            _print_report("deadlines since start", reports.totals())
        if tmp is not None:
            tmp.cleanup()
    print("quadsil up: stopped", flush=True)
    return code


def _start_px4(args: argparse.Namespace, build, procs: list) -> Px4Fleet:
    """PX4 SITL for every vehicle, and with Zenoh a reporter of what each one says."""
    session = None
    if args.zenoh:
        session = open_zenoh(args.zenoh_connect or "", args)
    from quadsil.bridge.px4.sitl import Px4SitlError

    fleet = Px4Fleet(build, args, session, telemetry_rates(args, PX4_REPORT_RATES))
    try:
        fleet.start(procs)
    except (Px4SitlError, OSError) as exc:
        fleet.stop()  # its console is in --out/px4-<i>.log (with --out)
        raise UsageError(f"PX4 SITL: {str(exc).splitlines()[0]}") from None
    return fleet


def _deadline_reports(args: argparse.Namespace):
    """Real time: (the reader of the vehicles' deadline files, the temporary directory or
    None); lockstep: (None, None). Sets ``args.deadline_dir`` for :func:`_commands`."""
    if args.speed is not None:
        return None, None
    tmp = None
    if args.deadline_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="quadsil-up-deadlines-")
        args.deadline_dir = Path(tmp.name)
    args.deadline_dir.mkdir(parents=True, exist_ok=True)
    first = args.first_instance
    return DeadlineReports(args.deadline_dir, range(first, first + args.vehicles)), tmp


def _prioritise_running(procs, reports: DeadlineReports, done: set[int], args) -> None:
    """``--priority`` for the processes whose vehicles report (in their loops by then: a
    vehicle reports a second after its autopilot connected), each once."""
    k = max(1, args.per_process)
    first = args.first_instance
    n_groups = len(procs) // 2
    for g in range(n_groups):
        instances = range(first + g * k, min(first + (g + 1) * k, first + args.vehicles))
        if g in done or any(reports.read(i) is None for i in instances):
            continue
        done.add(g)
        raise_priority([procs[g], procs[n_groups + g]], args.priority)


def _print_report(title: str, summaries: dict) -> None:
    print(f"quadsil up: {title} (a step misses when the autopilot's answer is not in by the "
          f"next step):", flush=True)
    for line in format_lines(summaries):
        print(f"  {line}", flush=True)
