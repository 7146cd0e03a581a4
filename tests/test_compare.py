"""``quadsil compare`` through the real CLI: a built-in (kernel) and plug-ins (run_plugin)
on one short mission and scenario, each with and without its observer."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

from test_controller_interface import _example_installed

TESTS = str(Path(__file__).resolve().parent)  # campaign_plugins, for the CLI's process
#: The example package's LQR beside them where it is installed (CI installs it): a plug-in
#: without an observer field, flown once.
EXAMPLE = ",lqr" if _example_installed() else ""


def _observer_row(report: str, label: str) -> list[str]:
    section = report.split("## The observer's contribution")[1].split("## Indices")[0]
    rows = [line for line in section.splitlines() if line.startswith(f"| {label} |")]
    assert len(rows) == 1, section
    return [cell.strip() for cell in rows[0].strip("|").split("|")][1:]


def test_compare_report_tables_and_observer_numbers(run_cli, tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (TESTS, os.environ.get("PYTHONPATH")) if p))
    monkeypatch.setenv("QUADSIL_PROGRESS", "1")  # the progress line (stderr is no terminal)
    out = tmp_path / "cmp"
    proc = run_cli("compare", "--controllers",
                   f"rfbl,campaign_plugins:PdAccel{EXAMPLE}",
                   "--missions", "circle", "--scenarios", "steps", "--duration", "6",
                   "--workers", "1", "--controller-param", "pdaccel.kp=5", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    n = 5 if EXAMPLE else 4
    assert f"[{n}/{n}] runs done" in proc.stderr
    assert "sum IAE with" in proc.stdout and "## Indices" not in proc.stdout  # a summary only
    report = (out / "report.md").read_text()
    for heading in ("## Controllers", "## Scenarios", "## The observer's contribution",
                    "### steps: circle, x axis", "### steps: circle, z axis"):
        assert heading in report
    assert "| pdaccel | `campaign_plugins:PdAccel` | run_plugin | kp=5 | with / without |" \
        in report
    assert "| rfbl | `rfbl` | kernel | defaults | with / without |" in report
    cells = _observer_row(report, "pdaccel")
    numbers = [re.fullmatch(r"(\S+) / (\S+) \((\S+)\)", c) for c in cells]
    assert all(numbers), cells
    x_with, x_without, x_ratio = (float(v) for v in numbers[0].groups())
    assert x_with < x_without and x_ratio < 0.8  # the steps at 5 s: the observer cancels them
    # (that the kernel and the interface's offline path fly the paper's RFBL to the same
    # numbers is tests/test_plugin_sim.py's)
    runs = json.loads((out / "runs.json").read_text())
    expected = [(c, o) for c in ("rfbl", "pdaccel") for o in ("with", "without")]
    if EXAMPLE:
        expected.append(("lqr", "no observer switch"))
        assert "| lqr | `lqr` | run_plugin | defaults | no observer switch |" in report
    assert sorted((r["controller"], r["observer"]) for r in runs) == sorted(expected)
    assert all(r["status"] == "completed" and r["scenario"] == "steps" for r in runs)
    assert (out / "figures" / "circle_steps.png").stat().st_size > 0
    assert json.loads((out / "manifest.json").read_text())["ended"] == "completed"


def test_unknown_controller_is_one_line_and_exit_2(run_cli, tmp_path):
    proc = run_cli("compare", "--controllers", "rfbl,nosuch", "--missions", "circle",
                   "--out", str(tmp_path / "cmp"))
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "'nosuch'" in proc.stderr
    assert not (tmp_path / "cmp").exists()
