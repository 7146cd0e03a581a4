"""``quadsil paper``: reproduce the paper's Tables 1-16 and write the report (the terminal
gets its checks; the tables are in the report file)."""

from __future__ import annotations

import argparse
from pathlib import Path

from quadsil.analysis.paper_report import (
    format_report,
    run_all,
    summaries,
    write_figures,
)
from quadsil.runtime.progress_line import add_quiet_argument
from quadsil.runtime.run_signals import stoppable_run
from quadsil.runtime.rundir import (
    RunDirectory,
    write_json_atomic,
    write_text_atomic,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("paper", help="reproduce the paper's Tables 1-16 side by side")
    parser.add_argument("--out", type=Path, default=Path("runs/paper"), metavar="DIR",
                        help="run directory for the report, figures and runs (default: runs/paper)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="write every run's result as a JSON list")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_quiet_argument(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    config = {"tables": "1-16", "reading": "paper"}
    with stoppable_run("paper", lambda: RunDirectory(args.out, "paper", config)) as run_dir:
        results = run_all(show_progress=not args.quiet)
    report = format_report(results)
    write_text_atomic(args.out / "report.md", report)
    runs = summaries(results)
    run_dir.write_json("runs.json", runs)
    if args.json:
        write_json_atomic(args.json, runs)
    if not args.no_figures:
        write_figures(results, args.out / "figures")
    run_dir.finish("completed", runs=len(runs))
    print(report_summary(report))
    print(f"report: {args.out / 'report.md'} ({len(report.splitlines())} lines: Tables 1-16 "
          "side by side with the published values, peaks, the cells that differ and why)")
    return 0


def report_summary(report: str) -> str:
    """What the terminal gets of the report: its title and the checks' verdicts."""
    lines = report.splitlines()
    checks = [line for line in lines if line.startswith(("- PASS", "- FAIL"))]
    return "\n".join([lines[0].lstrip("# "), *checks])
