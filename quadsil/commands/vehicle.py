"""``quadsil vehicle``: the simulated airframe alone, serving PX4's simulator link.

``quadsil vehicle --airframe iris --instance 0 --lockstep`` listens on TCP 127.0.0.1:4560,
which PX4 SITL's ``simulator_mavlink`` (``PX4_SIM_MODEL=none_iris``) connects to. It logs to
its run directory ``manifest.json`` (airframe, seed, instance, mode, home, disturbance,
versions; rewritten at the end with the link statistics, ``"ended"``: ``stopped``,
``max_steps``, ``diverged`` or ``crashed``, a ``reason`` in words and ``ended_utc``) and
numbered npz chunks: ``steps_NNNNN`` (one row per HIL step: truth, IMU as sent, commands
applied next), ``mag_``, ``baro_``, ``gps_`` (one row per new sample). A full chunk is written
atomically, and the chunk being filled is rewritten once a second of wall time, so a run killed
with SIGKILL keeps all but its last second; a chunk that cannot be written stops recording, not
the flight. A state that stops being finite (or leaves the ground's limits) ends the run as
``diverged``. ``--inject-nan-at S`` (tests, default ``$QUADSIL_INJECT_NAN_AT``) sets the state
to NaN at S s of simulated time.
"""

from __future__ import annotations

import argparse
import logging
import signal

from quadsil.runtime.vehicle_run import VehicleRun, add_vehicle_arguments, check_vehicle_args
from quadsil.runtime.zenoh_options import open_zenoh

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "vehicle",
        help="run the simulated vehicle alone on the HIL link (for PX4 SITL)",
        description=__doc__.splitlines()[0].replace("``", ""),
    )
    add_vehicle_arguments(p)
    p.set_defaults(func=run)


def load_kernels() -> None:
    """The compiled kernels a vehicle loads when it is built (physics, sensors, disturbance,
    HIL packers; the same code for every airframe), loaded into this process: a parent about
    to fork the copies that run ``quadsil vehicle`` (runtime/forked_command.py) lets them
    inherit the loaded code instead of each loading its own."""
    from quadsil.bridge.simulator_link.hil_messages import HilEncoder
    from quadsil.vehicle.disturbances import parse_disturbance_spec
    from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe

    spec = parse_disturbance_spec("paper")
    spec.at(1.0)
    HilEncoder(FlightVehicle(FlightVehicleConfig(airframe=flight_airframe("iris")),
                             disturbance=spec), 1)


def run(args: argparse.Namespace) -> int:
    check_vehicle_args(args)
    session = open_zenoh(args.zenoh, args)
    try:
        vr = VehicleRun(args, session)
        vr.bind()
        stopped_by, server = vr.stopped_by, vr.server
        finishing = False

        def _on_signal(signum, _frame):
            if finishing:  # the run has ended (e.g. diverged): its logs are being written
                log.info("signal %d while writing the run's logs: finishing them first", signum)
                return
            log.info("signal %d: stopping", signum)
            stopped_by.append(signal.Signals(signum).name)
            server.stop()

        old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        print(f"quadsil vehicle: {vr.vehicle.config.airframe.name} on 127.0.0.1:{server.port} "
              f"({args.mode}), {vr.where()}", flush=True)
        result = None
        try:
            result = server.run()
        finally:
            # the handler stays through the final write: a stop that comes now (quadsil fly
            # stops everything once it sees the vehicle crash) must not cut the logs short
            finishing = True
            try:
                vr.finish(result)
            finally:
                for s, h in old.items():
                    signal.signal(s, h)
    finally:
        if session is not None:
            session.close()
    vr.print_summary()
    return 1 if vr.watch.diverged else 0
