"""One process hosting several real-time vehicles or several autopilots (``quadsil up
--realtime --per-process K`` starts these; see :mod:`quadsil.bridge.simulator_link.realtime_host`).

    python -m quadsil.runtime.swarm_host vehicles ARGS_JSON
    python -m quadsil.runtime.swarm_host autopilots ARGS_JSON

``ARGS_JSON`` is a JSON list with one argument list per hosted vehicle (of ``quadsil vehicle
--realtime``) or autopilot (of ``quadsil autopilot``), parsed by that command's own parser,
so each one is what its own process would be: its ports, seed, run directory with logs and
manifest, deadline report, Zenoh telemetry, signing. The vehicles of one process share one
Zenoh session, as do the autopilots (the first one's Zenoh options open it). Stops on
SIGINT/SIGTERM; a vehicle whose state diverged stops alone, the others go on.
"""

from __future__ import annotations

import argparse
import gc
import json
import logging
import signal
import sys
import threading

from quadsil.runtime.errors import UsageError

log = logging.getLogger(__name__)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m quadsil.runtime.swarm_host",
                                description=__doc__.replace("``", ""))
    p.add_argument("-v", "--verbose", action="count", default=0)
    p.add_argument("what", choices=("vehicles", "autopilots"))
    p.add_argument("args_json", metavar="ARGS_JSON",
                   help="a JSON list of the hosted ones' argument lists")
    return p


def command_args(command: str, args_json: str) -> list[argparse.Namespace]:
    """Each argument list of ``args_json`` parsed as ``quadsil <command>`` would."""
    from quadsil.runtime.autopilot_run import add_autopilot_arguments
    from quadsil.runtime.vehicle_run import add_vehicle_arguments

    lists = json.loads(args_json)
    if not (isinstance(lists, list) and lists
            and all(isinstance(a, list) and all(isinstance(x, str) for x in a) for a in lists)):
        raise UsageError("ARGS_JSON must be a non-empty JSON list of argument lists")
    parser = argparse.ArgumentParser(prog=f"quadsil {command}")
    (add_vehicle_arguments if command == "vehicle" else add_autopilot_arguments)(parser)
    parsed = []
    for a in lists:
        ns = parser.parse_args(a)
        ns.argv = [command, *a]  # what its manifest records as its command
        parsed.append(ns)
    return parsed


def _vehicles(all_args: list[argparse.Namespace]) -> int:
    from quadsil.bridge.simulator_link.hil_server import ServerStop
    from quadsil.bridge.simulator_link.realtime_host import RealtimeHost
    from quadsil.runtime.vehicle_run import VehicleRun
    from quadsil.runtime.zenoh_options import open_zenoh

    if any(a.mode != "realtime" for a in all_args):
        raise UsageError("a swarm host's vehicles run --realtime")
    session = open_zenoh(all_args[0].zenoh, all_args[0])
    runs: list[VehicleRun] = []
    try:
        for a in all_args:
            runs.append(VehicleRun(a, session))
        host = RealtimeHost([r.server for r in runs])
        stopped_by: list[str] = []

        def stop(signum, _frame) -> None:
            stopped_by.append(signal.Signals(signum).name)
            host.stop()

        _on_signals(stop)
        _freeze_garbage()
        for r in runs:
            r.bind()
        airframes = sorted({a.airframe for a in all_args})
        print(f"swarm host: {len(runs)} x {'/'.join(airframes)} (realtime) on 127.0.0.1:"
              f"{runs[0].server.port}..{runs[-1].server.port}", flush=True)
        try:
            host.run()
        finally:
            for r in runs:
                r.stopped_by.extend(stopped_by)
                r.finish(ServerStop.STOPPED)
    finally:
        if session is not None:
            session.close()
    for r in runs:
        r.print_summary(f"quadsil vehicle {r.manifest['instance']}")
    return 1 if any(r.watch.diverged for r in runs) else 0


def _autopilots(all_args: list[argparse.Namespace]) -> int:
    from quadsil.bridge.simulator_link.realtime_host import run_autopilots
    from quadsil.runtime.autopilot_run import build_autopilot, publish_telemetry
    from quadsil.runtime.zenoh_options import open_zenoh

    aps, publishers = [], []
    session = None
    try:
        for a in all_args:
            aps.append(build_autopilot(a))
        session = open_zenoh(all_args[0].zenoh, all_args[0])
        if session is not None:
            publishers = [publish_telemetry(ap, session, a) for ap, a in zip(aps, all_args)]
        stop = threading.Event()
        _on_signals(lambda *_: stop.set())
        _freeze_garbage()
        first, last = all_args[0].instance, all_args[-1].instance
        print(f"swarm host: {len(aps)} autopilots, instances {first}..{last}", flush=True)
        run_autopilots(aps, stop)
    finally:
        for ap in aps:
            ap.close()
        for zp in publishers:
            zp.close()
        if session is not None:
            session.close()
    return 0


def _freeze_garbage() -> None:
    """Everything built so far (K vehicles or autopilots) out of the collector's way: a full
    collection of a process hosting several of them otherwise pauses it for many ms."""
    gc.collect()
    gc.freeze()


def _on_signals(handler) -> None:
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, handler)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 1),
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")  # fmt: skip
    try:
        if args.what == "vehicles":
            return _vehicles(command_args("vehicle", args.args_json))
        return _autopilots(command_args("autopilot", args.args_json))
    except (UsageError, ValueError) as exc:
        print(f"swarm host: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
