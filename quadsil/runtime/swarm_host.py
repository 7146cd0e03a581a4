"""One process hosting several real-time vehicles or several autopilots (``quadsil up
--realtime --per-process K`` starts these; see :mod:`quadsil.bridge.simulator_link.realtime_host`).

    python -m quadsil.runtime.swarm_host vehicles --first I --count K [--airframe A] [--seed S]
        [--deadline-dir DIR]
    python -m quadsil.runtime.swarm_host autopilots --first I --count K [--airframe A]
        [--estimator ekf|truth] [--attitude-controller px4|rfbl] [--params-dir DIR]

Vehicle i listens on TCP 127.0.0.1:4560+i (seed S + i - I) and writes its deadline
statistics to DIR/vehicle-<i>.json every second and at exit; autopilot i connects to it and
serves UDP 18570+i / 14580+i, as ``quadsil vehicle --realtime`` and ``quadsil autopilot``
do. Not here (yet): time-series logs, Zenoh telemetry, signing. Stops on SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import sys
import threading
from pathlib import Path

from quadsil.runtime.realtime_report import report_path

log = logging.getLogger(__name__)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m quadsil.runtime.swarm_host",
                                description=__doc__.replace("``", ""))
    p.add_argument("-v", "--verbose", action="count", default=0)
    sub = p.add_subparsers(dest="what", required=True)
    for what in ("vehicles", "autopilots"):
        q = sub.add_parser(what)
        q.add_argument("--first", type=int, required=True)
        q.add_argument("--count", type=int, required=True)
        q.add_argument("--airframe", default="iris")
        if what == "vehicles":
            q.add_argument("--seed", type=int, default=0)
            q.add_argument("--deadline-dir", type=Path, default=None)
        else:
            q.add_argument("--estimator", choices=("ekf", "truth"), default="ekf")
            q.add_argument("--attitude-controller", choices=("px4", "rfbl"), default="px4")
            q.add_argument("--params-dir", type=Path, default=None)
    return p


def _vehicles(args: argparse.Namespace) -> int:
    import json
    import os

    from quadsil.bridge.deadlines import format_summary, summary
    from quadsil.bridge.simulator_link.hil_server import (
        ClockMode,
        HilConfig,
        HilServer,
    )
    from quadsil.bridge.simulator_link.realtime_host import RealtimeHost
    from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe

    airframe = flight_airframe(args.airframe)
    servers = []
    for i in range(args.first, args.first + args.count):
        seed = args.seed + i - args.first
        vehicle = FlightVehicle(FlightVehicleConfig(airframe=airframe, seed=seed))
        servers.append(HilServer(vehicle, HilConfig(instance=i, mode=ClockMode.REALTIME)))

    def writer(path: Path):
        def write(stats: dict) -> None:
            tmp = path.with_name("." + path.name + ".tmp")
            tmp.write_text(json.dumps(stats))
            os.replace(tmp, path)

        return write

    if args.deadline_dir is not None:
        args.deadline_dir.mkdir(parents=True, exist_ok=True)
        for s in servers:
            s.on_deadline_report = writer(report_path(args.deadline_dir, s.config.instance))
    host = RealtimeHost(servers)
    _on_signals(host.stop)
    _freeze_garbage()
    for s in servers:
        s.bind()
    print(f"swarm host: {args.count} x {args.airframe} (realtime) on 127.0.0.1:"
          f"{servers[0].port}..{servers[-1].port}", flush=True)
    try:
        host.run()
    finally:
        for s in servers:
            if s.on_deadline_report is not None:
                s.on_deadline_report(s.deadlines.to_json())
    for s in servers:
        print("quadsil " + format_summary(f"vehicle {s.config.instance}",
                                          summary(s.deadlines.to_json())), flush=True)
    return 0


def _autopilots(args: argparse.Namespace) -> int:
    from quadsil.autopilot.process import Autopilot
    from quadsil.bridge.simulator_link.realtime_host import run_autopilots

    aps = []
    try:
        for i in range(args.first, args.first + args.count):
            aps.append(Autopilot(i, args.estimator, args.attitude_controller,
                                 params_dir=args.params_dir, airframe=args.airframe))
    except OSError as exc:
        for ap in aps:
            ap.close()
        print(f"swarm host: cannot open the autopilots' ports: {exc}", file=sys.stderr)
        return 2
    stop = threading.Event()
    _on_signals(stop.set)
    _freeze_garbage()
    print(f"swarm host: {args.count} autopilots, instances {args.first}.."
          f"{args.first + args.count - 1}", flush=True)
    run_autopilots(aps, stop)
    return 0


def _freeze_garbage() -> None:
    """Everything built so far (K vehicles or autopilots) out of the collector's way: a full
    collection of a process hosting several of them otherwise pauses it for many ms."""
    gc.collect()
    gc.freeze()


def _on_signals(stop) -> None:
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: stop())


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 1),
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")  # fmt: skip
    if args.first < 0 or args.count < 1 or args.first + args.count > 100:
        print("swarm host: instances must be within 0..99", file=sys.stderr)
        return 2
    return _vehicles(args) if args.what == "vehicles" else _autopilots(args)


if __name__ == "__main__":
    sys.exit(main())
