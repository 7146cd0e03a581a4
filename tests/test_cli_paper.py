"""``quadsil paper``: the whole report, its checks, files and JSON."""

from __future__ import annotations

import json


def test_paper_report_reproduces_the_tables_and_writes_everything(run_cli, tmp_path):
    out = tmp_path / "paper"
    proc = run_cli("paper", "--out", str(out), "--json", str(tmp_path / "paper.json"),
                   timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    report = (out / "report.md").read_text()
    assert "FAIL" not in report
    assert report.count("- PASS") == 3
    for number in range(1, 17):
        assert f"## Table {number}:" in report
    assert "physical lower bound" in report and "RFBL tuned" in report
    assert "Table 7 misprint" in report
    runs = json.loads((tmp_path / "paper.json").read_text())
    columns = {(r["column"], r["controller"], r["mission"]) for r in runs}
    assert len(runs) == 30 and ("tuned", "rfbl", "spiral") in columns
    assert all(r["status"] == "completed" for r in runs)
    for name in ("tracking_step.png", "tracking_spiral.png", "control_square.png",
                 "disturbance_estimation.png"):
        assert (out / "figures" / name).stat().st_size > 0
    assert json.loads((out / "manifest.json").read_text())["ended"] == "completed"
    # the terminal gets the title and the checks, the report file the 200 lines of tables
    printed = proc.stdout.splitlines()
    assert printed[0] == "quadsil paper report: Tables 1-16 reproduced", printed[:2]
    assert sum(line.startswith("- PASS") for line in printed) == 3 and len(printed) == 5
    assert printed[-1].startswith(f"report: {out / 'report.md'}")
