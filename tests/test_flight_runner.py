"""The offline flight-model run (sim/flight_runner.py) and ``quadsil sim --model flight``."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from quadsil.control.laws import ControllerKind
from quadsil.missions.references import Reference
from quadsil.model.paper_model import S_PHI, S_THETA, S_X, S_Y, S_Z
from quadsil.model.reference_layout import Mission
from quadsil.runtime.offline_runs import make_flight_config
from quadsil.sim.flight_runner import (
    FlightRunConfig,
    run_flight,
)


def _hover_reference(monkeypatch):
    """Every mission reference replaced by a hover 1 m above the origin."""

    def vector(self, t):  # noqa: ARG001 - the signature of Reference.vector
        r = np.zeros(12)
        r[2] = 1.0
        return r

    monkeypatch.setattr(Reference, "vector", vector)


def test_hover_holds(monkeypatch):
    _hover_reference(monkeypatch)
    cfg = make_flight_config("step", gains="sil", disturbance="none", duration_s=8.0)
    res = run_flight(cfg)
    assert res.status == "completed", res.reason
    late = res.t > 4.0
    assert np.max(np.abs(res.state[late, S_Z] - 1.0)) < 0.02
    assert np.max(np.abs(res.state[late, S_X])) < 0.02
    assert np.max(np.abs(res.state[late, S_Y])) < 0.02
    assert np.max(np.abs(res.state[late][:, [S_PHI, S_THETA]])) < math.radians(1.0)
    # hovering needs the hover thrust of the airframe file (iris 0.705)
    assert np.mean(res.setpoint[late, 3]) == pytest.approx(res.hover_thrust, abs=0.01)


def test_starts_on_the_ground_at_rest():
    res = run_flight(FlightRunConfig(mission=Mission.STEP, duration_s=0.5))
    assert res.t[0] == 0.0
    np.testing.assert_allclose(res.state[0], np.zeros(12), atol=1e-9)
    assert res.state[-1, S_Z] > 0.0  # the climb from the ground is part of the step


@pytest.mark.parametrize("mission", ["step", "circle", "eight", "square", "spiral"])
def test_missions_complete_with_sil_gains(mission):
    cfg = make_flight_config(mission, gains="sil")
    res = run_flight(cfg)
    assert res.status == "completed", res.reason
    assert res.t_end_s == pytest.approx(cfg.duration)
    assert res.peaks["tilt_deg"] <= 46.0  # the tilt clip (45 deg) plus the attitude loop
    assert np.all((res.setpoint[:, 3] >= 0.0) & (res.setpoint[:, 3] <= 1.0))
    for axis in ("x", "y", "z"):
        a = res.axes[axis]
        assert math.isfinite(a["iae"]) and a["max"] < 5.0
    # tracking is good enough to be a reference for SIL: z at its target after the climb
    z_err = np.abs(res.state[:, S_Z] - res.reference[:, 2])
    assert np.max(z_err[res.t > 0.6 * cfg.duration]) < 0.3


def test_deterministic():
    cfg = make_flight_config("square", gains="sil", duration_s=5.0)
    a, b = run_flight(cfg), run_flight(cfg)
    assert a.axes == b.axes
    np.testing.assert_array_equal(a.state, b.state)


def test_paper_gains_limit_cycle_reproduced_offline():
    """Table 18's super-twisting gains against the PX4-like inner loop: the x/y limit cycle
    seen in SIL is a property of the controller and the inner loop, not of the link — it is
    there offline on the flight model too, and the SIL gains remove it."""
    paper = run_flight(make_flight_config("circle", gains="paper"))
    sil = run_flight(make_flight_config("circle", gains="sil"))
    assert paper.axes["x"]["iae"] > 3.0 * sil.axes["x"]["iae"]


def test_controller_kind_and_rate():
    cfg = make_flight_config("circle", controller="pdfl", duration_s=2.0)
    assert cfg.controller == ControllerKind.PDFL
    res = run_flight(cfg)
    # one sample per controller update, 125 Hz as SIL's ODOMETRY
    assert np.allclose(np.diff(res.t), cfg.dt_s * cfg.controller_every)


def test_cli_sim_model_flight(tmp_path):
    out = tmp_path / "run"
    js = tmp_path / "r.json"
    res = subprocess.run(
        [sys.executable, "-m", "quadsil", "sim", "step", "--model", "flight", "--gains", "sil",
         "--duration", "3", "--out", str(out), "--json", str(js)],
        capture_output=True, text=True, timeout=120, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads(js.read_text())
    assert summary["model"] == "flight" and summary["airframe"] == "iris"
    assert summary["gains"] == "sil" and summary["status"] == "completed"
    assert set(summary["axes"]) == {"x", "y", "z", "yaw"}
    assert "flight model" in res.stdout and (out / "timeseries.csv").exists()
    bad = subprocess.run(
        [sys.executable, "-m", "quadsil", "sim", "step", "--model", "flight", "--airframe",
         "nope"], capture_output=True, text=True, timeout=60, stdin=subprocess.DEVNULL,
    )  # fmt: skip
    assert bad.returncode == 2 and "airframe" in bad.stderr
