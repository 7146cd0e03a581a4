"""``quadsil sim`` end to end: files written, one-line errors, divergence handled."""

from __future__ import annotations

import json

import pytest


def test_sim_writes_its_run_directory_and_json(run_cli, tmp_path):
    out = tmp_path / "run"
    proc = run_cli("sim", "circle", "--out", str(out), "--plot", "--json", str(tmp_path / "r.json"))
    assert proc.returncode == 0, proc.stderr
    assert "IAE" in proc.stdout and "yaw" in proc.stdout
    for name in ("manifest.json", "timeseries.csv", "indices.json", "trajectory_3d.png",
                 "tracking.png", "control_effort.png", "disturbance.png"):
        assert (out / name).stat().st_size > 0, name
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["ended"] == "completed"
    assert manifest["config"]["mission"] == "circle"
    assert manifest["config"]["disturbance"] == "paper"
    result = json.loads((tmp_path / "r.json").read_text())
    assert set(result) >= {"mission", "controller", "model", "gains", "observer", "axes", "wall_s"}
    assert result["model"] == "paper" and result["gains"] == "paper" and result["observer"] is True
    assert set(result["axes"]) == {"x", "y", "z", "yaw"}
    assert result["axes"]["x"]["iae"] == pytest.approx(1.045, rel=0.02)
    assert result["axes"]["z"]["ts"] == pytest.approx(0.5803, rel=0.02)
    assert result["axes"]["x"]["ts"] is None
    header = (out / "timeseries.csv").read_text().splitlines()[0].split(",")
    assert {"t_s", "truth_x", "ref_x", "cmd_fz_n", "d_x", "dhat_x"} <= set(header)


@pytest.mark.parametrize(
    "args, word",
    [
        (("sim", "loop"), "'loop'"),
        (("sim", "circle", "--controller", "nosuch"), "'nosuch'"),
        (("sim", "circle", "--disturbance", "x=wave:1"), "'wave'"),
        (("sim", "circle", "--dt", "-0.001"), "-0.001"),
        (("sim", "circle", "--dt", "0"), "positive"),
        (("sim", "circle", "--model", "euler"), "'euler'"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(run_cli, args, word):
    proc = run_cli(*args)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and word in lines[0] and "Traceback" not in proc.stderr


def test_diverging_run_stops_cleanly_and_keeps_what_it_has(run_cli, tmp_path):
    out = tmp_path / "div"
    proc = run_cli("sim", "step", "--dt", "0.4", "--out", str(out))
    assert proc.returncode == 1
    assert "diverged at t =" in proc.stderr and "Traceback" not in proc.stderr
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["ended"] == "diverged"
    assert manifest["t_end_s"] < 20.0
    assert len((out / "timeseries.csv").read_text().splitlines()) > 2
