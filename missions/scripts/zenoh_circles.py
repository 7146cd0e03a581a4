"""Fly N circles at once over Zenoh, one per vehicle (v0 .. v<N-1>), with asyncio.

    python -m quadsil.missions.scripts.zenoh_circles --vehicles 4

One client session is shared by all vehicles; each mission is waited for on its own
vehicle's simulated clock.
"""

from __future__ import annotations

import argparse
import asyncio

from quadsil.bridge.zenoh.client import Vehicle
from quadsil.bridge.zenoh.session import (
    DEFAULT_ENDPOINT,
    SessionMode,
    open_session,
)


async def _fly_all(names: list[str], session, duration_s: float | None) -> list[dict]:
    params = {} if duration_s is None else {"duration_s": float(duration_s)}
    vehicles = [Vehicle(n, session=session, timeout_s=10.0) for n in names]
    try:
        return list(await asyncio.gather(*(v.afly("circle", **params) for v in vehicles)))
    finally:
        for v in vehicles:
            v.close()


def run(vehicles: int = 4, connect: str = DEFAULT_ENDPOINT, duration_s: float | None = None,
        names: list[str] | None = None) -> list[dict]:
    """Fly a circle on each vehicle concurrently; their final statuses."""
    names = names or [f"v{i}" for i in range(vehicles)]
    session = open_session(mode=SessionMode.CLIENT, connect=[connect])
    try:
        return asyncio.run(_fly_all(names, session, duration_s))
    finally:
        session.close()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vehicles", type=int, default=4)
    ap.add_argument("--connect", default=DEFAULT_ENDPOINT)
    ap.add_argument("--duration", type=float, default=None)
    a = ap.parse_args()
    for final in run(a.vehicles, a.connect, a.duration):
        print(f"{final['vehicle']}: {final['state']} at t = {final['t']:.2f} s")
