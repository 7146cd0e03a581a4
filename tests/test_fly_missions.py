"""The five paper missions fly end to end with RFBL+NHDO (``--gains sil``, the default) against
the embedded autopilot with sensor noise and the real estimator (``--estimator ekf``), full
length at ``--speed max``; the SIL IAE of every axis is within ``1.5 * offline + floor`` (yaw:
1.5x), offline being the same mission on the same flight physics (``quadsil fly --json``).

The floor (``sensor_floor`` in fly's JSON, vehicle/sensors/estimation_floor.py) is ``T E|n|``
of the best position estimate the vehicle's sensors allow, 0.18 m s horizontally and 0.17 m s
vertically over 20 s. Where an offline error is near or below it, 1.5x alone is a statement
about the noise's seed, not the loop: over seeds 0-4 the circle's y is 1.18-1.92x offline, the
spiral's y 1.96-2.59x and z 3.85-5.56x, while every axis well above the floor stays at
0.99-1.36x (bench/README.md, "SIL/offline over seeds"; largest cell 0.86 of the bound).

The spiral's first 20 s are also flown with the kinematically consistent output (``--param
QS_EKF_KIN_OUT=1``): within the same bound (``test_spiral_consistent_output``); the default's
spiral y and z keep their seed-0 regression
bounds (``SPIRAL_REGRESSION``). The flights run two at a time (a lockstep flight is the same
at any load, and one flight keeps about one core busy).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from test_fly import _finish, _instance_free, _start_fly, _wait_ports_released

#: One xdist worker takes the whole module, so the flights' fixture runs once (spread over
#: two workers, each of them flew all six).
pytestmark = [pytest.mark.e2e, pytest.mark.xdist_group("fly-missions")]

MISSIONS = ("step", "circle", "eight", "square", "spiral")
AXES = ("x", "y", "z", "yaw")
RATIO = 1.5
#: SIL/offline of the default spiral's y and z, held to the seed-0 measurement as a regression
#: bound (y 1.96, z 3.85; before the estimator's velocity aiding, output predictor and
#: vertical tuning: 3.14 and 5.51); see the module doc.
SPIRAL_REGRESSION = {"y": 2.3, "z": 4.5}
#: The spiral flown with the estimator's kinematically consistent output (module doc), its
#: first CONSISTENT_S seconds (the suite's time budget; the full 60 s over seeds is in
#: bench/README.md, "SIL/offline over seeds").
SPIRAL_CONSISTENT = "spiral-consistent"
CONSISTENT_S = 20.0
#: Each flight: (mission, extra quadsil fly arguments).
FLIGHTS = {m: (m,) for m in MISSIONS}
FLIGHTS[SPIRAL_CONSISTENT] = ("spiral", "--param", "QS_EKF_KIN_OUT=1", "--duration",
                             str(CONSISTENT_S))
#: Flights at once, and the instances they may use.
CONCURRENT = 2
INSTANCES = (7, 8, 9, 6, 3, 4, 2, 1)
FLY_TIMEOUT_S = 420.0


def _fly_all(root: Path) -> dict[str, tuple[int, str, str, Path]]:
    """Every mission flown (spiral first, CONCURRENT at a time): {mission: (exit code,
    stdout, stderr, its directory)}. A flight that found one of its instance's ports taken
    (exit 2 before anything flew) is flown again on another instance."""
    queue = ["spiral", SPIRAL_CONSISTENT, "step", "circle", "eight", "square"]
    tries = dict.fromkeys(queue, 0)
    running: dict[int, tuple[str, object, Path]] = {}
    done: dict[str, tuple[int, str, str, Path]] = {}
    deadline = time.monotonic() + FLY_TIMEOUT_S
    try:
        while queue or running:
            while queue and len(running) < CONCURRENT:
                free = [i for i in INSTANCES if i not in running and _instance_free(i)]
                if not free:
                    break
                mission = queue.pop(0)
                tries[mission] += 1
                d = root / mission
                d.mkdir(exist_ok=True)
                name, *extra = FLIGHTS[mission]
                running[free[0]] = (mission, _start_fly(d, free[0], name, "--speed", "max",
                                                        "--no-zenoh", *extra), d)  # fmt: skip
            assert time.monotonic() < deadline, f"flights not done in {FLY_TIMEOUT_S} s"
            for i, (mission, proc, d) in list(running.items()):
                if proc.poll() is None:
                    continue
                del running[i]
                out, err = _finish(proc, 30)
                _wait_ports_released(i)
                taken = "Address already in use" in err or "is in use" in err
                if proc.returncode == 2 and taken and tries[mission] < 3:
                    queue.insert(0, mission)
                else:
                    done[mission] = (proc.returncode, out, err, d)
            time.sleep(0.05)
    finally:
        for _mission, proc, _d in running.values():
            proc.kill()
            proc.wait()
    return done


@pytest.fixture(scope="module")
def flights(tmp_path_factory) -> dict[str, tuple[int, str, str, Path]]:
    return _fly_all(tmp_path_factory.mktemp("missions"))


@pytest.mark.parametrize("mission", MISSIONS)
def test_mission_sil_within_1_5x_of_offline_plus_the_sensor_floor(flights, mission):
    ratios, out = _ratios(flights, mission)
    fits = _fits(flights, mission)
    assert all(fits.values()), (mission, fits, ratios, out)
    if mission == "spiral":
        assert all(ratios[a] <= b for a, b in SPIRAL_REGRESSION.items()), (ratios, out)


def test_spiral_consistent_output(flights):
    """With ``QS_EKF_KIN_OUT=1`` the spiral's first 20 s are within the same bound (over the
    full 60 s and seeds 0-4 its y and z are closer to offline than the default output's:
    y 1.35-1.77 against 1.96-2.59, z 0.94-2.71 against 3.85-5.56; bench/README.md)."""
    ratios, out = _ratios(flights, SPIRAL_CONSISTENT)
    fits = _fits(flights, SPIRAL_CONSISTENT)
    assert all(fits.values()), (fits, ratios, out)


def _fits(flights, flight: str) -> dict[str, tuple[bool, float, float]]:
    """Per axis: (SIL IAE <= 1.5 offline + floor, SIL IAE, that bound) from fly.json."""
    _, _, _, d = flights[flight]
    s = json.loads((d / "fly.json").read_text())
    floor = s["sensor_floor"]
    assert set(floor) == {"x", "y", "z"} and all(v > 0 for v in floor.values()), floor
    out = {}
    for a in AXES:
        sil = s["sil"][a]["iae"]
        bound = RATIO * s["offline"][a]["iae"] + floor.get(a, 0.0)
        out[a] = (sil <= bound, sil, bound)
    return out


def _ratios(flights, flight: str) -> tuple[dict[str, float], str]:
    """SIL/offline IAE per axis of one completed flight, and its printed table."""
    code, out, err, d = flights[flight]
    assert code == 0, f"{out}\n{err}"
    s = json.loads((d / "fly.json").read_text())
    assert s["status"] == "completed" and s["offline_status"] == "completed", s["reason"]
    assert s["sim_s"] == pytest.approx(60.0 if flight == "spiral" else 20.0, abs=0.01)
    return {a: s["sil"][a]["iae"] / s["offline"][a]["iae"] for a in AXES}, out


def test_spiral_height_is_sensor_bound(flights):
    """No estimator can put both the estimate-based and the truth-based spiral z within 1.5x:
    the least sum of the two SIL IAE the sensors allow (T E|n| of the optimal filter, what
    fly reports as the floor) exceeds twice 1.5x the offline IAE. The consistent output can
    bring the estimate-based z close to offline (1.22x with seed 0); the truth then carries
    the sensors' error."""
    code, out, err, d = flights["spiral"]
    assert code == 0, f"{out}\n{err}"
    s = json.loads((d / "fly.json").read_text())
    floor, offline_z = s["sensor_floor"]["z"], s["offline"]["z"]["iae"]
    assert floor > 2 * RATIO * offline_z, (floor, offline_z)
