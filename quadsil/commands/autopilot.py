"""``quadsil autopilot``: the embedded PX4-compatible autopilot for one vehicle instance.

Connects to the vehicle's HIL port (TCP 127.0.0.1:4560+I) like PX4 SITL and serves the GCS
(UDP 18570+I -> 14550) and API (UDP 14580+I -> 14540+I) links. Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import json
import logging
import signal

from quadsil.model.port_layout import (
    GCS_REMOTE_PORT,
    api_local_port,
    api_remote_port,
    gcs_local_port,
)
from quadsil.runtime.autopilot_run import (
    AUTOPILOT_RATES,
    LOCKSTEP_LINE,
    add_autopilot_arguments,
    build_autopilot,
    publish_telemetry,
)
from quadsil.runtime.zenoh_options import open_zenoh, telemetry_rates

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("autopilot", help="run the embedded PX4-compatible autopilot")
    add_autopilot_arguments(p)
    p.set_defaults(func=run)


def load_kernels() -> None:
    """The compiled kernels an autopilot loads when it is built (estimator, attitude and rate
    control, allocation, the HIL_ACTUATOR_CONTROLS packer), loaded into this process: a parent
    about to fork the copies that run ``quadsil autopilot`` (runtime/forked_command.py) lets
    them inherit the loaded code instead of each loading its own."""
    from quadsil.autopilot.flight.core import FlightCore
    from quadsil.bridge.simulator_link.hil_codec import HilEncoder

    FlightCore(None)
    HilEncoder(1)


def run(args: argparse.Namespace) -> int:
    ap = build_autopilot(args)
    zs = zp = None
    try:
        if args.zenoh is not None:
            telemetry_rates(args, AUTOPILOT_RATES)  # a bad --telemetry-rate before the session
        zs = open_zenoh(args.zenoh, args)
    except BaseException:
        ap.close()
        raise
    if zs is not None:
        zp = publish_telemetry(ap, zs, args)

    def _stop(signum, _frame) -> None:
        log.info("signal %d: stopping", signum)
        ap.stop()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    print(
        f"autopilot {args.instance}: HIL tcp 127.0.0.1:{ap.hil.port}, "
        f"GCS udp {gcs_local_port(args.instance)}->{GCS_REMOTE_PORT}, API udp "
        f"{api_local_port(args.instance)}->{api_remote_port(args.instance)}",
        flush=True,
    )
    endpoint = ap.endpoint if ap.offboard_lockstep or ap.participants else None
    try:
        ap.run()
    finally:
        if zp is not None:
            zp.close()
        if zs is not None:
            zs.close()
    if endpoint is not None:  # the account, as the vehicle's manifest has it under PX4
        print(f"{LOCKSTEP_LINE.format(instance=args.instance)}"
              f"{json.dumps(endpoint.lockstep_summary())}", flush=True)
    achieved = ap.pace.achieved() if ap.pace is not None else None
    if achieved is not None:
        held = "held" if ap.pace.held else "could not hold"
        print(f"autopilot {args.instance}: {achieved:.3g}x real time ({held} at most "
              f"{ap.pace.speed:g}x)", flush=True)
    return 0
