"""What the Zenoh example scripts share: fly one mission and print the outcome.

Each ``zenoh_<mission>.py`` is a thin wrapper around :func:`fly_mission`; copy one and
change the mission or its parameters. The vehicle must be up with its offboard node serving
``quadsil/<vehicle>/mission/*`` (docs/telemetry.md).
"""

from __future__ import annotations

import argparse
import logging
import sys

from quadsil.bridge.zenoh.client import (
    MissionError,
    Vehicle,
)
from quadsil.bridge.zenoh.session import DEFAULT_ENDPOINT
from quadsil.control.number_text import format_value

log = logging.getLogger(__name__)


def fly_mission(
    mission: str,
    vehicle: str = "v0",
    connect: str = DEFAULT_ENDPOINT,
    duration_s: float | None = None,
    session=None,
    timeout_s: float = 10.0,
) -> dict:
    """Fly ``mission`` on ``vehicle`` through the mission queryable; the final status.

    Progress is followed on the vehicle's own (simulated) clock; MissionError if the mission
    is refused or fails.
    """
    params = {} if duration_s is None else {"duration_s": float(duration_s)}
    with Vehicle(vehicle, connect=connect, session=session, timeout_s=timeout_s) as v:
        log.info("%s: flying %s", vehicle, mission)
        return v.fly(mission, **params)


def outcome_lines(mission: str, final: dict) -> list[str]:
    """What :func:`main` prints of a final status: its state and time, then IAE and ISE per
    axis (4 significant figures, control/number_text.py)."""
    lines = [f"{mission}: {final['state']} at t = {float(final['t']):.2f} s"]
    for axis, idx in (final.get("indices") or {}).items():
        lines.append(f"  {axis}: IAE {format_value(idx.get('iae'))}  "
                     f"ISE {format_value(idx.get('ise'))}")
    return lines


def main(mission: str, argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=f"Fly the {mission} mission over Zenoh.")
    ap.add_argument("--vehicle", default="v0")
    ap.add_argument("--zenoh-connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                    help=f"the quadsil session (default {DEFAULT_ENDPOINT})")
    ap.add_argument("--duration", type=float, default=None, help="mission seconds")
    args = ap.parse_args(argv)
    try:
        final = fly_mission(mission, args.vehicle, args.zenoh_connect, args.duration)
    except (MissionError, TimeoutError) as exc:
        print(f"{mission}: {exc}", file=sys.stderr)
        return 1
    print("\n".join(outcome_lines(mission, final)))
    return 0 if final["state"] == "completed" else 1
