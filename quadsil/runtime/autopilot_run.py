"""The embedded autopilot of ``quadsil autopilot`` arguments: its options, the
:class:`~quadsil.autopilot.process.Autopilot` with its ports open, its Zenoh telemetry.
``quadsil autopilot`` runs one (quadsil/commands/autopilot.py); ``quadsil up --per-process K``
hosts K in one process (quadsil/runtime/swarm_host.py), built by the same code.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from quadsil.runtime.errors import UsageError
from quadsil.runtime.instance_ports import in_use_message, instance_number, taken_port
from quadsil.runtime.signing_options import add_signing_argument, signing_key_from
from quadsil.runtime.zenoh_options import add_zenoh_argument, telemetry_rates

#: Zenoh topics of the autopilot: state, status and events (module bridge/telemetry_sources).
AUTOPILOT_RATES = {"setpoint": 0.0, "truth": 0.0, "actuators": 0.0, "reference": 0.0,
                   "tracking": 0.0}
#: The start of the autopilot's last line with ``--offboard-lockstep`` or ``--participants``:
#: the lockstep's account follows as JSON (the vehicle's manifest ``lockstep_participants``
#: has the same under PX4)
LOCKSTEP_LINE = "autopilot {instance}: lockstep participants "


def lockstep_account(log_text: str, instance: int) -> dict | None:
    """The lockstep account an autopilot printed in ``log_text`` (None if it printed none)."""
    head = LOCKSTEP_LINE.format(instance=instance)
    for line in reversed(log_text.splitlines()):
        if line.startswith(head):
            try:
                account = json.loads(line[len(head):])
            except ValueError:
                return None
            return account if isinstance(account, dict) else None
    return None


def add_autopilot_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``quadsil autopilot`` (one spelling wherever an autopilot is started)."""
    p.add_argument("--instance", type=instance_number, default=0,
                   help="vehicle instance I, 0..99 (ports +I; default 0)")
    p.add_argument("--estimator", choices=("ekf", "truth"), default="ekf",
                   help="ekf: estimate from the sensors (default); truth: the vehicle's state")
    p.add_argument("--attitude-controller", choices=("px4", "rfbl"), default="px4",
                   help="the inner loop: PX4's attitude/rate loops (default) or the RFBL")
    p.add_argument(
        "--airframe", default="iris", help="airframe the vehicle flies (hover thrust, geometry)"
    )
    p.add_argument(
        "--params-dir", type=Path, default=None, help="where parameters persist (default: none)"
    )
    p.add_argument(
        "--pace",
        type=float,
        default=None,
        metavar="N",
        help="in lockstep, run simulated time at most N x real time (default: as fast as the "
        "vehicle steps)",
    )
    p.add_argument(
        "--hil-port",
        type=int,
        default=None,
        metavar="PORT",
        help="the vehicle's TCP port on 127.0.0.1 (default 4560+I)",
    )
    p.add_argument(
        "--offboard-lockstep",
        action="store_true",
        help="in lockstep, wait (at most 1 s wall per sample) for the offboard client's answer "
        "to each ODOMETRY on the API link, so that offboard flights repeat bit for bit; off "
        "by default (PX4 has no such wait); see autopilot/mavlink/offboard.py",
    )
    p.add_argument("--wait-for-client", action="store_true",
                   help="connect to the vehicle (whose clock starts with the first answer) only "
                        "once a client was heard on the API link, so that a client that is slow "
                        "to start cannot move a flight planned in autopilot time (quadsil fly "
                        "sets it with the embedded autopilot)")
    p.add_argument("--participants", action="store_true",
                   help="lockstep: let programs join the lockstep on UDP 127.0.0.1:4560+I and "
                        "hold each step until they answered (docs/lockstep-participants.md; "
                        "quadsil up sets it in lockstep)")
    add_signing_argument(p)
    add_zenoh_argument(p)


def build_autopilot(args: argparse.Namespace):
    """The :class:`~quadsil.autopilot.process.Autopilot` of ``quadsil autopilot`` arguments,
    its ports open; a value it cannot run with or a port taken is a one-line UsageError."""
    if args.pace is not None and not args.pace > 0:
        raise UsageError("--pace must be positive")
    if args.hil_port is not None and not 1 <= args.hil_port <= 65535:
        raise UsageError("--hil-port must be between 1 and 65535")
    signing_key = signing_key_from(args)
    from quadsil.autopilot.process import Autopilot

    try:
        return Autopilot(
            instance=args.instance,
            estimator=args.estimator,
            attitude_controller=args.attitude_controller,
            params_dir=args.params_dir,
            airframe=args.airframe,
            pace=args.pace,
            hil_port=args.hil_port,
            signing_key=signing_key,
            offboard_lockstep=args.offboard_lockstep,
            participants=args.participants,
            wait_for_client=args.wait_for_client,
        )
    except OSError as exc:
        taken = taken_port(args.instance, vehicle=False, participants=args.participants)
        if taken is not None:
            raise UsageError(in_use_message(args.instance, *taken, "--instance")) from exc
        raise UsageError(f"cannot open the autopilot's ports: {exc}") from exc


def publish_telemetry(ap, session, args: argparse.Namespace):
    """The autopilot's Zenoh telemetry on ``session`` (its step hook); the publisher, to
    close at the end."""
    from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
    from quadsil.bridge.zenoh.telemetry_schema import vehicle_name
    from quadsil.bridge.zenoh.telemetry_sources import autopilot_step_hook

    # setpoint 0: the offboard node owns it; truth and actuators are the vehicle's
    zp = TelemetryPublisher(session, vehicle_name(args.instance),
                            telemetry_rates(args, AUTOPILOT_RATES))
    ap.on_step = autopilot_step_hook(zp)
    return zp
