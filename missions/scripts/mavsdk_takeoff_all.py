"""Arm and take off every vehicle of a ``quadsil up`` through its own MAVSDK port, hold, land.

    python -m quadsil.missions.scripts.mavsdk_takeoff_all --first-instance 1 --vehicles 3
        [--altitude 2.5] [--hold 3]

Vehicle i is ``udpin://127.0.0.1:14540+i`` (instances 0..9: from 10 on PX4 and quadsil send
every API link to 14549), as with PX4's own multi-vehicle SITL. The vehicles go up together
(one thread each); prints each one's altitude reached and exits non-zero if one fails.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time

from quadsil.missions.scripts.mavsdk_common import MavsdkMissionError, _wait

#: Wall seconds an arming or takeoff that PX4 denies is tried again.
ARM_RETRY_S = 30.0


def takeoff_and_land(instance: int, altitude_m: float, hold_s: float) -> float:
    """Arm, take off to ``altitude_m``, hold ``hold_s`` (wall), land; the altitude reached."""
    import mavsdk
    from mavsdk.plugins.action import Action, ActionError
    from mavsdk.plugins.telemetry import Telemetry

    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    sdk = mavsdk.Mavsdk(cfg)
    url = f"udpin://127.0.0.1:{14540 + instance}"
    try:
        if sdk.add_any_connection(url) != mavsdk.ConnectionResult.SUCCESS:
            raise MavsdkMissionError(f"cannot open {url}")
        system = sdk.first_autopilot(60.0)
        if system is None:
            raise MavsdkMissionError(f"no autopilot on {url}")
        tel, action = Telemetry(system), Action(system)
        _wait(tel.health_all_ok, 120.0, "health (position, home, armable)")
        # PX4's own pre-arm checks may lag MAVSDK's health by a moment (heading estimate not
        # yet stable): an arming denied is tried again, for ARM_RETRY_S
        deadline = time.monotonic() + ARM_RETRY_S
        while True:
            try:
                action.set_takeoff_altitude(altitude_m)
                action.arm()
                action.takeoff()
                break
            except ActionError as exc:
                if time.monotonic() > deadline:
                    raise MavsdkMissionError(f"takeoff refused: {exc}") from None
                time.sleep(1.0)
        _wait(lambda: tel.position().relative_altitude_m > 0.9 * altitude_m, 120.0,
              f"{0.9 * altitude_m:.2f} m")  # fmt: skip
        time.sleep(hold_s)
        reached = float(tel.position().relative_altitude_m)
        action.land()
        _wait(lambda: not tel.in_air(), 300.0, "landed")
        return reached
    finally:
        sdk.destroy()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--first-instance", type=int, default=0, help="first vehicle (default 0)")
    ap.add_argument("--vehicles", type=int, default=1, help="how many (default 1)")
    ap.add_argument("--altitude", type=float, default=2.5, help="takeoff altitude, m (2.5)")
    ap.add_argument("--hold", type=float, default=3.0, help="wall seconds at altitude (3)")
    args = ap.parse_args(argv)
    instances = range(args.first_instance, args.first_instance + args.vehicles)
    if not (args.vehicles >= 1 and args.first_instance >= 0 and instances[-1] <= 9
            and args.altitude > 0):
        print("mavsdk_takeoff_all: instances 0..9 (each its own API port 14540+i) and a "
              "positive --altitude", file=sys.stderr)
        return 2
    results: dict[int, float | str] = {}

    def fly(i: int) -> None:
        try:
            results[i] = takeoff_and_land(i, args.altitude, args.hold)
        except MavsdkMissionError as exc:
            results[i] = str(exc)

    threads = [threading.Thread(target=fly, args=(i,)) for i in instances]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for i in instances:
        r = results.get(i, "no result")
        print(f"vehicle {i}: " + (f"reached {r:.2f} m, landed" if isinstance(r, float) else r),
              file=sys.stdout if isinstance(r, float) else sys.stderr)
    return 0 if all(isinstance(results.get(i), float) for i in instances) else 1


if __name__ == "__main__":
    raise SystemExit(main())
