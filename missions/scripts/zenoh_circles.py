"""Fly N circles at once over Zenoh, one per vehicle (v0 .. v<N-1>), with asyncio.

    python -m quadsil.missions.scripts.zenoh_circles --vehicles 4

One client session is shared by all vehicles; each mission is waited for on its own
vehicle's simulated clock. Prints one line per vehicle, its end state or why it failed, and
exits 1 if any failed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
from pathlib import Path

from quadsil.bridge.zenoh.client import Vehicle
from quadsil.bridge.zenoh.session import (
    DEFAULT_ENDPOINT,
    SessionMode,
    open_session,
)
from quadsil.control.number_text import format_value


async def _fly_all(
    names: list[str], session, duration_s: float | None, start_at_s: float | None = None
) -> list[dict | BaseException]:
    params = {} if duration_s is None else {"duration_s": float(duration_s)}
    if start_at_s is not None:
        params["start_at_s"] = float(start_at_s)
    vehicles = [Vehicle(n, session=session, timeout_s=10.0) for n in names]
    try:
        flights = (v.afly("circle", **params) for v in vehicles)
        return list(await asyncio.gather(*flights, return_exceptions=True))
    finally:
        for v in vehicles:
            v.close()


def run_all(vehicles: int = 4, connect: str = DEFAULT_ENDPOINT, duration_s: float | None = None,
            names: list[str] | None = None,
            start_at_s: float | None = None) -> list[dict | BaseException]:
    """Fly a circle on each vehicle concurrently; per vehicle its final status, or the
    exception (MissionError, TimeoutError, ...) that ended its flight. ``start_at_s``: the
    vehicle time of every mission's t = 0 (a flight that repeats exactly, see
    docs/telemetry.md)."""
    names = names or [f"v{i}" for i in range(vehicles)]
    session = open_session(mode=SessionMode.CLIENT, connect=[connect])
    try:
        return asyncio.run(_fly_all(names, session, duration_s, start_at_s))
    finally:
        session.close()


def run(vehicles: int = 4, connect: str = DEFAULT_ENDPOINT, duration_s: float | None = None,
        names: list[str] | None = None) -> list[dict]:
    """Fly a circle on each vehicle concurrently; their final statuses (the first failure
    raised)."""
    outcomes = run_all(vehicles, connect, duration_s, names)
    for outcome in outcomes:
        if isinstance(outcome, BaseException):
            raise outcome
    return outcomes  # type: ignore[return-value]


def outcome_line(name: str, outcome: dict | BaseException) -> str:
    """One line: ``v0: completed at t = 37.12 s (4.8x real time), IAE x 0.02 ...``, or
    ``v2: failed: <reason>``."""
    if isinstance(outcome, BaseException):
        reason = str(outcome).removeprefix(f"{name}: ")
        return f"{name}: failed: {reason or type(outcome).__name__}"
    iae = "  ".join(
        f"{axis} {format_value(idx['iae'])}" for axis, idx in (outcome.get("indices") or {}).items()
        if isinstance(idx, dict) and isinstance(idx.get("iae"), (int, float))
    )
    line = f"{name}: {outcome['state']} at t = {float(outcome['t']):.2f} s"
    factor = outcome.get("real_time_factor")
    if isinstance(factor, (int, float)):
        line += f" ({format_value(factor)}x real time)"
    return f"{line}, IAE {iae}" if iae else line


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=4)
    ap.add_argument("--zenoh-connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                    help=f"the quadsil session (default {DEFAULT_ENDPOINT})")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--start-at", type=float, default=None, metavar="S",
                    help="vehicle time (s) of each mission's t = 0, for flights that repeat "
                    "exactly (default: as soon as each vehicle is armed)")
    ap.add_argument("--json", type=Path, default=None, help="write every final status here")
    a = ap.parse_args()
    names = [f"v{i}" for i in range(a.vehicles)]
    try:
        outcomes = run_all(a.vehicles, a.zenoh_connect, a.duration, names, a.start_at)
    except Exception as exc:  # no session: one line, not a traceback
        raise SystemExit(f"zenoh_circles: {exc}") from None
    for name, outcome in zip(names, outcomes):
        print(outcome_line(name, outcome))
    if a.json is not None:
        finals = {
            n: o if isinstance(o, dict) else {"error": str(o)} for n, o in zip(names, outcomes)
        }
        a.json.write_text(json.dumps(finals, indent=1) + "\n")
    ok = all(isinstance(o, dict) and o.get("state") == "completed" for o in outcomes)
    raise SystemExit(0 if ok else 1)
