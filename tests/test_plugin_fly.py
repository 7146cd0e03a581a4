"""``quadsil fly --controller SPEC``: plug-in controllers through the offboard node.

The plug-ins are the example package (examples/lqr-controller, installed as ``lqr``) and
tests/plugin_examples/pd.py (a PD position controller and a variant that misbehaves on
purpose), imported in ``quadsil fly``'s process from PYTHONPATH. The e2e flights
are short and in lockstep (``--speed max``) except the real-time overrun's; each starts
``quadsil fly`` on a free instance through test_fly.py's helpers and checks the ports are
released afterwards.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from test_controller_interface import needs_example
from test_fly import _finish, _free_instance, _start_fly, _wait_ports_released
from test_fly_px4 import _run_fly, _wait_instance_free, px4_build  # noqa: F401 - a fixture
from worker_instances import px4_instance

from quadsil.bridge.offboard.controller_budget import UpdateBudget
from quadsil.cli import main
from quadsil.control.plugin import ControllerError

TESTS = Path(__file__).resolve().parent
PD = "plugin_examples.pd:PdPosition"
FAULTY = "plugin_examples.pd:Faulty"


@pytest.fixture
def plugins_importable(monkeypatch):
    """tests/ on the PYTHONPATH of the processes the test starts."""
    path = os.environ.get("PYTHONPATH", "")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(p for p in (str(TESTS), path) if p))


# ----------------------------------------------------------------------------- pieces


def test_update_budget_rule():
    period = 0.004
    ok = UpdateBudget("c")
    for k in range(1000):  # one overrun in 20, and one of 20 periods: a busy machine
        ok.check(k * period, 0.08 if k == 510 else 0.006 if k % 20 == 0 else 0.001, period)
    assert ok.overruns == 51 and ok.max_ratio == pytest.approx(20.0)
    large = UpdateBudget("slowpoke")
    with pytest.raises(ControllerError, match=r"controller slowpoke took 110\.0 ms .*25 x"):
        large.check(1.0, 0.110, period)
    repeated = UpdateBudget("c")
    for k in range(9):
        repeated.check(k * period, 0.005, period)
    with pytest.raises(ControllerError, match="overran the 4.0 ms control period in 10 of"):
        repeated.check(1.0, 0.005, period)


@pytest.mark.parametrize("args, cause", [
    (["--controller", "nosuch"], "unknown controller 'nosuch'"),
    (["--controller", "plugin_examples.pd:Nope"], "has no 'Nope'"),
    (["--controller", PD, "--controller-param", "kp_z=fast"], "parameter kp_z = 'fast'"),
    (["--controller", PD, "--controller-param", "gain=1"], "has no parameter 'gain'"),
    (["--controller", PD, "--gains", "paper"], "give plugin_examples.pd:PdPosition its"),
    (["--controller", "rfbl", "--controller-param", "observer=none"], "one of the paper's"),
])
def test_bad_controller_is_one_line_before_anything(tmp_path, capsys, args, cause):
    run = tmp_path / "run"
    code = main(["fly", "circle", *args, "--instance", "9", "--out", str(run)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and cause in err[0], err
    assert err[0].startswith("quadsil: error:")
    assert not run.exists()  # nothing started, no run directory


def test_controller_options_file_then_pairs(tmp_path):
    import argparse

    from quadsil.control.laws import ControllerKind
    from quadsil.runtime.controller_options import flight_controller

    toml = tmp_path / "pd.toml"
    toml.write_text("kp_z = 6.0\nkd_z = 2.5\n")
    args = argparse.Namespace(controller=PD, controller_param=["kd_z=3.5"],
                              controller_params=toml)
    ctl = flight_controller(args)
    assert ctl.kind is None and ctl.plugin == PD and ctl.name == "pd_position"
    assert ctl.manifest["controller_params"] == {"kp_xy": 1.5, "kd_xy": 2.0, "kp_z": 6.0,
                                                 "kd_z": 3.5}
    assert ctl.node_fields() == {"plugin": PD, "plugin_params": (("kd_z", "3.5"),),
                                 "plugin_params_file": toml}
    short = flight_controller(argparse.Namespace(controller="PDFL", controller_param=[],
                                                 controller_params=None))
    assert short.plugin is None and short.kind is ControllerKind.PDFL  # flown as before
    by_import = flight_controller(argparse.Namespace(
        controller="quadsil.control.builtin:Rfbl", controller_param=[], controller_params=None))
    assert by_import.kind is ControllerKind.RFBL and by_import.plugin is not None


# ----------------------------------------------------------------------------- flights


def _fly(tmp_path: Path, *args: str, timeout_s: float = 120.0) -> tuple[int, str, str, dict]:
    i = _free_instance()
    proc = _start_fly(tmp_path, i, "circle", "--no-zenoh", *args)
    out, err = _finish(proc, timeout_s)
    _wait_ports_released(i)
    assert (tmp_path / "run" / "manifest.json").exists(), f"{out}\n{err}"
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    return proc.returncode, out, err, manifest


@pytest.mark.e2e
@needs_example
def test_fly_the_example_package_with_its_offline_comparison(tmp_path, monkeypatch):
    """The installed example (examples/lqr-controller, entry point ``lqr``) flies SIL and the
    same controller flies the offline comparison; the progress line (forced: stderr is not a
    terminal here) shows the autopilot's time and the phase (its words before the first
    sample: test_cli_first_hour.py)."""
    monkeypatch.setenv("QUADSIL_PROGRESS", "1")
    rc, out, err, manifest = _fly(tmp_path / "lqr", "--controller", "lqr", "--duration", "3",
                                  "--speed", "max", "--controller-param", "q_pos_z=16")
    assert rc == 0, f"{out}\n{err}"
    assert manifest["ended"] == "completed"
    cfg = manifest["config"]
    assert cfg["controller"] == "lqr" and cfg["controller_origin"].startswith("entry point")
    assert cfg["controller_params"]["q_pos_z"] == 16.0 and cfg["controller_params"]["r"] == 1.0
    summary = json.loads((tmp_path / "lqr" / "fly.json").read_text())
    assert summary["status"] == "completed" and summary["sim_s"] == pytest.approx(3.0, abs=0.01)
    assert summary["offline_status"] == "completed" and summary["paper"] is not None
    data = np.genfromtxt(tmp_path / "lqr" / "run" / "timeseries.csv", delimiter=",", names=True)
    late = data[(data["phase"] == 2) & (data["t_s"] > 2.5)]
    assert len(late) > 100 and np.max(np.abs(late["err_z"])) < 0.3  # up and holding height
    assert "lqr" in out
    # drawn every 0.5 s of wall time; which phases a line catches depends on the host's speed
    # (the time before the mission can pass between two lines at max speed)
    lines = err.splitlines()  # (text mode turned the carriage returns into line ends)
    assert any(line.startswith("autopilot t = ") and ", phase " in line for line in lines), err


@pytest.mark.e2e
@pytest.mark.parametrize("mode, speed, cause", [
    # a NaN or a wrong shape is refused by the same check (checked_update) as an exception,
    # and ends the flight the same way (tests/test_controller_interface.py, the sim tests)
    ("raise", "max", "raised RuntimeError in update at t = 0.5"),
    # real time: the autopilot's truth estimator is ready in about 3 s of wall time (its
    # EKF in about 11), so the mission can start at 4 s instead of the default 15 s
    ("slow", "realtime --estimator truth --start-at 4", "overran the"),
])
def test_fly_misbehaving_plugin_ends_the_flight(tmp_path, plugins_importable, monkeypatch,
                                                mode, speed, cause):
    realtime = speed.startswith("realtime")
    if realtime:  # the progress line of a real-time flight (forced: stderr is no terminal)
        monkeypatch.setenv("QUADSIL_PROGRESS", "1")
    rc, out, err, manifest = _fly(
        tmp_path, "--controller", FAULTY, "--controller-param", f"mode={mode}",
        "--controller-param", "after_s=0.5", "--duration", "1", "--speed", *speed.split(),
    )
    lines = err.strip().splitlines()
    if realtime:  # the progress lines first, drawn every 0.5 s: time, factor about 1, phase
        progress, lines = lines[:-1], lines[-1:]
        rates = [float(x.split(", ")[-2].split("x")[0]) for x in progress
                 if x.startswith("autopilot t = ") and "x real time" in x]
        assert rates and all(0.5 < r < 1.5 for r in rates), progress
    assert rc == 1 and len(lines) == 1, err
    assert lines[0].startswith("quadsil: fly failed: controller_failed: controller faulty ")
    assert cause in lines[0] and "failsafe took over" in lines[0], lines[0]
    assert "Traceback" not in err
    # the run directory is complete: manifest ended with reason and time, logs readable
    run = tmp_path / "run"
    assert manifest["ended"] == "controller_failed" and manifest["ended_utc"]
    assert cause in manifest["reason"] and manifest["flight"] == "controller_failed"
    summary = json.loads((run / "indices.json").read_text())
    assert summary["status"] == "controller_failed" and 0.5 <= summary["sim_s"] < 1.0
    data = np.genfromtxt(run / "timeseries.csv", delimiter=",", names=True)
    mission, after = data[data["phase"] == 2], data[data["phase"] == 4]
    assert len(mission) > 50 and np.all(mission["t_s"] < 1.0)
    assert len(after) > 0 and np.all(np.isnan(after["sp_thrust_norm"]))  # no setpoints
    assert (run / "link.tlog").stat().st_size > 0
    assert (run / "vehicle" / "manifest.json").exists()


@pytest.mark.e2e
@pytest.mark.px4
@pytest.mark.usefixtures("px4_build")  # skips without QUADSIL_PX4_BUILD
@needs_example
def test_fly_plugin_through_px4(tmp_path):
    """The example package's LQR flies the circle's first seconds through PX4's own loops
    (paced at 2x, as test_fly_px4.py)."""
    i = px4_instance()
    rc, out, err = _run_fly(tmp_path, i, "circle", "--controller", "lqr", "--duration", "6",
                            "--speed", "2")
    run = tmp_path / "run"
    px4_log = (run / f"px4-{i}.log").read_text(errors="replace")
    assert rc == 0, f"{out}\n{err}\nPX4:\n{px4_log[-3000:]}"
    _wait_instance_free(i)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == "completed" and manifest["config"]["controller"] == "lqr"
    assert manifest["config"]["autopilot"] == "px4"
    assert "Armed by external command" in px4_log and "Disarmed by landing" in px4_log
    data = np.genfromtxt(run / "timeseries.csv", delimiter=",", names=True)
    late = data[(data["phase"] == 2) & (data["t_s"] > 3.0)]
    assert len(late) > 200 and np.max(np.abs(late["err_z"])) < 0.4
