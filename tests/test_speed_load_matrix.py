"""The same flights at any speed, load and number of vehicles: the full matrix.

For V in {1, 4, 8} vehicles, ``quadsil up --vehicles V --speed S --missions zenoh`` with S in
{2, 5, max}, on the machine as it is and with both cores kept busy (tests/load_harness.py),
and the four-circles script (missions/scripts/zenoh_circles.py) flying a circle on every
vehicle from the same vehicle time: every circle completes, and each vehicle's tracking
indices are identical across the six runs, bit for bit.

Eighteen ``up`` runs take about a quarter of an hour on 2 cores, more than the suite's budget
leaves, so the matrix is deselected by default (pyproject's ``addopts``) and run by hand:
``python -m pytest -m matrix tests/test_speed_load_matrix.py``. The suite keeps its two
cheaper cases (tests/test_zenoh_fly_command.py): one vehicle at 5x idle against 200x busy,
and four vehicles with one autopilot killed.
"""

from __future__ import annotations

import contextlib

import pytest
from load_harness import busy_cores
from up_harness import running_up, wait_mission_server_idle

from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.session import free_tcp_port, loopback_endpoint, open_session

pytestmark = [pytest.mark.e2e, pytest.mark.matrix]

SPEEDS = (2.0, 5.0, "max")
MISSION_S = 6.0
#: Vehicle time of every circle's t = 0: later than eight mission servers are idle at max.
START_AT_S = 60.0


def _fly_all(tmp_path, n: int, speed: float | str) -> list:
    from quadsil.missions.scripts import zenoh_circles

    tmp_path.mkdir()
    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    try:
        extra = ("--missions", "zenoh", "--zenoh-connect", endpoint)
        with running_up(tmp_path, n, speed, extra=extra) as (first, proc, _children):
            names = [ts.vehicle_name(i) for i in range(first, first + n)]
            for name in names:
                wait_mission_server_idle(session, name, proc, timeout_s=180.0)
            outcomes = zenoh_circles.run_all(connect=endpoint, duration_s=MISSION_S,
                                             names=names, start_at_s=START_AT_S)  # fmt: skip
            print(f"{n} vehicles at {speed}:")
            print("\n".join(zenoh_circles.outcome_line(a, o) for a, o in zip(names, outcomes)))
            return outcomes
    finally:
        session.close()


@pytest.mark.parametrize("n", [1, 4, 8])
def test_every_circle_the_same_at_any_speed_and_load(tmp_path, n):
    runs: dict[tuple[str, str], list] = {}
    for load in ("idle", "busy"):
        with busy_cores(2) if load == "busy" else contextlib.nullcontext():
            for speed in SPEEDS:
                runs[(load, str(speed))] = _fly_all(tmp_path / f"{load}-{speed}", n, speed)
    for key, outcomes in runs.items():
        for k, o in enumerate(outcomes):
            assert isinstance(o, dict) and o["state"] == "completed", (key, k, o)
            assert o["mission_t"] == pytest.approx(MISSION_S), (key, k, o)
    reference = runs[("idle", str(SPEEDS[0]))]
    for key, outcomes in runs.items():
        for k, (o, ref) in enumerate(zip(outcomes, reference)):
            assert o["indices"] == ref["indices"], (key, k)
