"""The example controller package (examples/lqr-controller), installed as a user installs it,
flies where the built-ins fly: the five paper missions offline, and ``quadsil sim`` by its
entry-point name with a parameter from the command line recorded in the manifest.

Skipped, with the install command, when the package is not installed (CI installs it).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from test_controller_interface import needs_example

from quadsil.control import registry
from quadsil.model.reference_layout import Mission
from quadsil.sim.plugin_runner import run_plugin
from quadsil.sim.runner import RunConfig, run_offline

pytestmark = [needs_example]


@pytest.mark.parametrize("mission", list(Mission))
def test_lqr_flies_every_paper_mission(mission):
    controller = registry.build(registry.resolve("lqr"))
    # the first 8 s of each (the spiral's 60 s would cost 5 s of the suite's budget)
    result = run_plugin(RunConfig(mission=mission, plugin="lqr", duration_s=8.0), controller)
    paper = run_offline(RunConfig(mission=mission, duration_s=8.0))  # RFBL+NHDO
    assert result.status == "completed", result.status
    for axis in ("x", "y", "z"):
        # tracks as a softer position loop does: within 2.5 x the RMS error of RFBL+NHDO
        # (measured: 0.3-2.2 x over the first 10 s of the five missions)
        ratio = result.axes[axis]["rms"] / paper.axes[axis]["rms"]
        assert ratio < 2.5, (mission, axis, ratio)
    assert result.peaks["tilt_deg"] < 45.0


def test_quadsil_sim_by_entry_point_name(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "quadsil", "sim", "circle", "--controller", "lqr",
         "--controller-param", "q_pos_xy=9", "--duration", "4", "--out", str(out),
         "--json", str(tmp_path / "r.json")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result = json.loads((tmp_path / "r.json").read_text())
    assert result["controller"] == "lqr" and result["status"] == "completed", result
    manifest = json.loads((out / "manifest.json").read_text())
    text = json.dumps(manifest)
    assert '"lqr"' in text and "q_pos_xy" in text and "9.0" in text, manifest
