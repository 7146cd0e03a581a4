"""The SIL processes with Zenoh telemetry, for the end-to-end Zenoh tests.

    python tests/zenoh_sil_harness.py vehicle   --instance I --connect EP
    python tests/zenoh_sil_harness.py autopilot --instance I --connect EP --params-dir D
    python tests/zenoh_sil_harness.py offboard  --instance I --connect EP

Each is the real part (HilServer + FlightVehicle in lockstep, the embedded Autopilot loop,
the offboard node behind the mission server) with a TelemetryPublisher on its step hook,
exactly the lines proposed for the ``--zenoh`` option of ``quadsil vehicle`` / ``autopilot``
/ ``fly``. Each runs until SIGTERM.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
from pathlib import Path

from zenoh_harness import started, wait_until

HARNESS = Path(__file__).resolve()
REPO = HARNESS.parents[1]


def harness_cmd(role: str, instance: int, connect: str, *extra: str) -> list[str]:
    cmd = [sys.executable, str(HARNESS), role, "--instance", str(instance)]
    return [*cmd, "--connect", connect, *extra]


@contextlib.contextmanager
def sil_processes(session, endpoint: str, params, instances, pace: str | None = None):
    """Start vehicle, autopilot and offboard harness processes for each instance; yields the
    vehicle names once every mission server answers. A process that exits early (another
    program took one of its ports between the check and the bind) fails the attempt."""
    from quadsil.bridge.zenoh.client import (
        NoServerError,
        Vehicle,
    )

    extra = () if pace is None else ("--pace", pace)
    with contextlib.ExitStack() as stack:
        procs = []
        for i in instances:
            procs.append(stack.enter_context(started(harness_cmd("vehicle", i, endpoint))))
            procs.append(
                stack.enter_context(
                    started(
                        harness_cmd(
                            "autopilot", i, endpoint, "--params-dir", str(params / str(i)), *extra
                        )
                    )
                )
            )
            procs.append(stack.enter_context(started(harness_cmd("offboard", i, endpoint))))
        names = [f"v{i}" for i in instances]
        for name in names:
            v = Vehicle(name, session=session)

            def answers(v=v) -> bool:
                if any(p.poll() is not None for p in procs):
                    raise PortTakenError(f"a process of {instances} exited")
                try:
                    return v.status()["state"] == "idle"
                except NoServerError:
                    return False

            wait_until(answers, 90.0, f"{name}'s mission server", period_s=0.2)
        yield names


class PortTakenError(RuntimeError):
    """A harness process exited while starting (a port was taken)."""


def _vehicle(args, session, stop: threading.Event) -> None:
    from quadsil.bridge.simulator_link.hil_server import (
        ClockMode,
        HilConfig,
        HilServer,
    )
    from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
    from quadsil.bridge.zenoh.telemetry_sources import vehicle_step_hook
    from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe

    vehicle = FlightVehicle(FlightVehicleConfig(airframe=flight_airframe("iris"), seed=args.seed))
    pub = TelemetryPublisher(session, args.vehicle, {"truth": args.rate, "actuators": args.rate})
    server = HilServer(
        vehicle,
        HilConfig(instance=args.instance, mode=ClockMode.LOCKSTEP),
        on_step=vehicle_step_hook(pub, vehicle),
    )
    server.bind()
    threading.Thread(target=lambda: (stop.wait(), server.stop()), daemon=True).start()
    try:
        server.run()
    finally:
        server.close()
        pub.close()


def _autopilot(args, session, stop: threading.Event) -> None:
    from quadsil.autopilot.process import Autopilot
    from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
    from quadsil.bridge.zenoh.telemetry_sources import autopilot_step_hook

    ap = Autopilot(
        instance=args.instance, params_dir=args.params_dir, airframe="iris", pace=args.pace
    )
    # the offboard node owns "setpoint" in offboard flight
    pub = TelemetryPublisher(session, args.vehicle, {"state": args.rate, "setpoint": 0})
    ap.on_step = autopilot_step_hook(pub)
    threading.Thread(target=lambda: (stop.wait(), ap.stop()), daemon=True).start()
    try:
        ap.run()
    finally:
        pub.close()


def _offboard(args, session, stop: threading.Event) -> None:
    from quadsil.bridge.offboard.offboard_node import NodeConfig
    from quadsil.bridge.zenoh.mission_service import MissionServer
    from quadsil.bridge.zenoh.offboard import OffboardMissionService
    from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
    from quadsil.vehicle.flight_vehicle import flight_airframe

    pub = TelemetryPublisher(
        session,
        args.vehicle,
        {"reference": args.rate, "setpoint": args.rate, "tracking": args.rate},
    )
    service = OffboardMissionService(
        NodeConfig(instance=args.instance, airframe=flight_airframe("iris")), pub
    )
    server = MissionServer(session, args.vehicle, service)
    print("offboard: mission server up", flush=True)
    try:
        stop.wait()
        service.abort("shutting down")
        service.join(10.0)
        service.close()
    finally:
        server.close()
        pub.close()


def main() -> int:
    from quadsil.bridge.zenoh.session import open_process_session
    from quadsil.bridge.zenoh.telemetry_schema import vehicle_name

    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=("vehicle", "autopilot", "offboard"))
    ap.add_argument("--instance", type=int, required=True)
    ap.add_argument("--connect", required=True)
    ap.add_argument("--vehicle", default=None)
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--seed", type=int, default=1)
    # lockstep held at N x real time: the offboard node (another process, on a shared
    # 2-core machine) must answer every sample before COM_OF_LOSS_T of simulated time
    ap.add_argument("--pace", type=float, default=4.0)
    ap.add_argument("--params-dir", type=Path, default=None)
    args = ap.parse_args()
    args.vehicle = args.vehicle or vehicle_name(args.instance)
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    session = open_process_session(connect=args.connect)
    try:
        {"vehicle": _vehicle, "autopilot": _autopilot, "offboard": _offboard}[args.role](
            args, session, stop
        )
    finally:
        session.close()
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main())
