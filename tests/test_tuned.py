"""The tuned RFBL+NHDO configuration (control/tuned.py) and the step-cell lower bound
(quadsil/analysis/lower_bound.py): the tuned step cells against the bound."""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest

from quadsil.analysis.lower_bound import (
    STEP_MISSIONS,
    BoundProblem,
    climb_bound,
    compute_step_lower_bounds,
    solve,
    step_lower_bounds,
)
from quadsil.control.rfbl import RfblGains, braking_velocity
from quadsil.control.tuned import tuned_config
from quadsil.model.paper_model import ModelReading
from quadsil.model.reference_layout import Mission
from quadsil.sim.runner import (
    RunConfig,
    run_batch,
    run_offline,
)
from quadsil.vehicle.airframes.mambo import MAMBO

PUBLISHED = json.loads(resources.files("quadsil").joinpath("data", "paper_tables.json").read_text())
RFBL = PUBLISHED["tables"]["rfbl"]
#: Step cells must be within this factor of the joint lower bound.
STEP_FACTOR = 1.10
#: The lower bounds of the lower_bound.py docstring (joint formulation, no preview).
DOC_BOUNDS = {
    "step": {"per_axis": (1.683, 1.215), "joint": (1.959, 1.484), "sum": 3.443},
    "square": {"per_axis": (2.158, 1.437), "joint": (2.158, 1.437), "sum": 3.595},
}


@pytest.fixture(scope="module")
def tuned_runs() -> dict[Mission, object]:
    runs = {}
    for mission in Mission:
        gains, options, nhdo = tuned_config(mission, MAMBO)
        runs[mission] = run_offline(
            RunConfig(mission=mission, reading=ModelReading.PHYSICAL, gains=gains,
                      gains_label="tuned", options=options, nhdo=nhdo, disturbance="paper",
                      log_every=0)
        )
    return runs


def _published_cells(mission: Mission) -> list[tuple[str, float]]:
    return [(axis, cell["iae"]) for axis, cell in RFBL[mission.name.lower()].items()]


@pytest.mark.parametrize("mission", list(Mission), ids=lambda m: m.name.lower())
def test_tuned_meets_targets(tuned_runs: dict, mission: Mission) -> None:
    result = tuned_runs[mission]
    assert result.status == "completed"
    checked = 0
    for axis, published in _published_cells(mission):
        iae = result.axes[axis]["iae"]
        if mission in STEP_MISSIONS and axis in ("x", "y"):
            bound = step_lower_bounds(mission)["joint"][axis]
            assert iae <= STEP_FACTOR * bound, (mission, axis, iae, bound)
        else:
            assert iae <= published, (mission, axis, iae, published)
        checked += 1
    assert checked >= 3
    if mission in STEP_MISSIONS:
        total = result.axes["x"]["iae"] + result.axes["y"]["iae"]
        bound = step_lower_bounds(mission)["joint"]["sum"]
        # the vehicle obeys the bound's constraint (acc_h_max), so it cannot beat it
        assert bound <= total <= STEP_FACTOR * bound


@pytest.mark.parametrize("mission", list(Mission), ids=lambda m: m.name.lower())
def test_tuned_respects_limits(tuned_runs: dict, mission: Mission) -> None:
    peaks = tuned_runs[mission].peaks
    assert peaks["thrust_min_n"] >= 0.0
    assert peaks["tilt_deg"] <= 60.0 + 0.5  # the attitude tracks a clipped, filtered setpoint
    _, options, _ = tuned_config(mission, MAMBO)
    assert peaks["thrust_max_n"] <= options.thrust_max_n + 1e-9
    assert math.isfinite(peaks["torque_max_nm"])


def test_cached_bounds_match_docstring() -> None:
    for mission in STEP_MISSIONS:
        cached = step_lower_bounds(mission)
        doc = DOC_BOUNDS[mission.name.lower()]
        assert cached["per_axis"]["x"] == pytest.approx(doc["per_axis"][0], abs=2e-3)
        assert cached["per_axis"]["y"] == pytest.approx(doc["per_axis"][1], abs=2e-3)
        assert cached["joint"]["x"] == pytest.approx(doc["joint"][0], abs=2e-3)
        assert cached["joint"]["y"] == pytest.approx(doc["joint"][1], abs=2e-3)
        assert cached["joint"]["sum"] == pytest.approx(doc["sum"], abs=2e-3)
        # sharing the budget cannot help
        assert cached["joint"]["x"] >= cached["per_axis"]["x"] - 1e-6
        assert cached["joint"]["y"] >= cached["per_axis"]["y"] - 1e-6


def test_lp_reproduces_per_axis_bounds() -> None:
    """The per-axis LPs solved afresh (about 1 s each at 10 ms) give the documented values."""
    for mission in STEP_MISSIONS:
        doc = DOC_BOUNDS[mission.name.lower()]["per_axis"]
        for axis, value in zip(("x", "y"), doc):
            assert solve(mission, (axis,), (1.0,))[axis] == pytest.approx(value, abs=2e-3)


def test_lp_joint_square_coarse_grid() -> None:
    """The joint LP on a 20 ms grid (a few seconds) agrees with the cached 10 ms value."""
    result = compute_step_lower_bounds(Mission.SQUARE, BoundProblem(dt_s=0.02, polygon_sides=16))
    assert result["joint"]["sum"] == pytest.approx(DOC_BOUNDS["square"]["sum"], rel=2e-3)


def test_climb_bound_coarse_grid() -> None:
    """The 3-D first-segment bound (docstring: 1.853 on 10 ms / 64-gon) on a coarse grid,
    whose coarser polygons relax it slightly; and it is above the altitude-holding x + y."""
    coarse = BoundProblem(dt_s=0.02, polygon_sides=16)
    result = climb_bound(Mission.STEP, coarse)
    assert 0.985 * 1.853 <= result["sum"] <= 1.853 + 2e-3
    flat = solve(Mission.STEP, ("x", "y"), (1.0, 1.0), coarse, t_end_s=5.0)
    assert result["x"] + result["y"] >= flat["x"] + flat["y"] - 1e-6


def test_lp_no_drag_single_step_is_bang_bang() -> None:
    """Without drag and disturbance, from rest, the optimum of a step of D is bang-bang with
    IAE = D sqrt(D / a_max) per step; the multi-step x steps are 2, 1, 2 m."""
    problem = BoundProblem(drag_x_1_s=0.0, dist_amp_m_s2=0.0)
    a = problem.a_max_m_s2
    expected = sum(d * math.sqrt(d / a) for d in (2.0, 1.0, 2.0))
    assert solve(Mission.STEP, ("x",), (1.0,), problem)["x"] == pytest.approx(expected, rel=5e-3)


def test_braking_velocity_is_c1_and_stops_on_target() -> None:
    c, a, kb = 15.0, 15.3, 1.07
    e = np.linspace(-3.0, 3.0, 6001)
    w = np.array([braking_velocity(x, c, a, kb)[0] for x in e])
    dw = np.array([braking_velocity(x, c, a, kb)[1] for x in e])
    assert np.all(np.abs(np.diff(w)) < 1e-3 * c * 1.01)  # continuous
    assert np.allclose(np.gradient(w, e)[1:-1], dw[1:-1], atol=0.05)  # dw/de matches
    assert np.all(w * e <= 0.0)  # always towards the target
    # beyond the linear zone, braking from w at a + kb |w| stops within |e| (+ the offset)
    u = abs(braking_velocity(2.0, c, a, kb)[0])
    stop = u / kb - a / kb**2 * math.log1p(kb * u / a)
    assert stop == pytest.approx(2.0, abs=0.05)


def test_paper_reading_unchanged() -> None:
    """The default gains and options keep the paper's law exactly (RFBL, paper reading)."""
    assert all(v == 0.0 for v in RfblGains().a_brake)
    [step] = run_batch([RunConfig(mission=Mission.STEP, log_every=0)])
    expected = {"x": 1.8089, "y": 1.3673, "z": 0.6874, "yaw": 0.1357}
    for axis, value in expected.items():
        assert step.axes[axis]["iae"] == pytest.approx(value, abs=1e-4)
