"""``quadsil compare``: any set of controllers (built-ins and plug-ins) over the paper's
missions and disturbance scenarios, each with and without its observer; writes report.md,
runs.json and figures/ into the run directory and prints a short summary
(quadsil/analysis/comparison_report.py says what is flown how)."""

from __future__ import annotations

import argparse
from pathlib import Path

from quadsil.analysis.comparison_report import (
    MISSIONS,
    SCENARIOS,
    fly_all,
    format_report,
    format_summary,
    summaries,
    variants,
    write_figures,
)
from quadsil.control.registry import ControllerLookupError, build, resolve
from quadsil.runtime.errors import UsageError
from quadsil.runtime.offline_runs import RUNNER_MODELS, default_out_dir, make_config
from quadsil.runtime.progress_line import add_quiet_argument
from quadsil.runtime.run_signals import stoppable_run
from quadsil.runtime.rundir import RunDirectory, write_json_atomic, write_text_atomic
from quadsil.sim.campaign import resolve_controllers
from quadsil.vehicle.disturbances import DisturbanceSpecError, parse_disturbance_spec

DEFAULT_CONTROLLERS = "rfbl,pdfl,ismc,tsc,ftstc"


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("compare", help="compare controllers over the missions and "
                                            "disturbance scenarios, with/without observers")
    parser.add_argument("--controllers", default=DEFAULT_CONTROLLERS, metavar="SPECS",
                        help="comma-separated built-ins, entry points or package.module:Class "
                             f"(default {DEFAULT_CONTROLLERS})")
    parser.add_argument("--controller-param", action="append", default=[], metavar="NAME.K=V",
                        help="a parameter of controller NAME (K=V: of every controller with "
                             "a parameter K); repeatable")
    parser.add_argument("--missions", default="all", metavar="LIST",
                        help=f"comma-separated of {', '.join(MISSIONS)}, or all")
    parser.add_argument("--scenarios", default="all", metavar="LIST",
                        help=f"comma-separated of {', '.join(SCENARIOS)}, or all")
    parser.add_argument("--scenario", action="append", default=[], metavar="NAME=SPEC",
                        help="an extra scenario by disturbance spec (terms separated by ';'), "
                             "e.g. 'wind=x=const:1;y=const:-1'; repeatable")
    parser.add_argument("--model", default="paper", choices=RUNNER_MODELS,
                        help="paper (eq. 2, the paper's reading) or physical (eq. 1)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="fly every mission S seconds (default: each mission's duration)")
    parser.add_argument("--workers", type=int, default=2,
                        help="worker processes for the plug-ins' flights")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="run directory (default: runs/compare-<local time>)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="also write every flight's result as a JSON list")
    parser.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_quiet_argument(parser)
    parser.set_defaults(func=run)


def _choose(text: str, known: tuple[str, ...], what: str) -> list[str]:
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(known)
    bad = [n for n in names if n not in known]
    if bad or not names:
        raise UsageError(f"unknown {what} {bad[0] if bad else text!r} "
                         f"(choose from {', '.join(known)}, or all)")
    return list(dict.fromkeys(names))


def scenarios_from(args: argparse.Namespace) -> dict[str, str]:
    """The chosen scenarios as name -> disturbance spec (named ones, then --scenario)."""
    chosen = {} if args.scenarios.strip() == "" and args.scenario else {
        n: SCENARIOS[n][0] for n in _choose(args.scenarios, tuple(SCENARIOS), "scenario")}
    for pair in args.scenario:
        name, sep, spec = pair.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"--scenario {pair!r}: write NAME=SPEC")
        try:
            parse_disturbance_spec(spec)
        except DisturbanceSpecError as exc:
            raise UsageError(f"--scenario {name.strip()}: {exc}") from None
        chosen[name.strip()] = spec.strip()
    return chosen


def run(args: argparse.Namespace) -> int:
    missions = _choose(args.missions, MISSIONS, "mission")
    scenarios = scenarios_from(args)
    if args.workers < 1:
        raise UsageError("--workers must be at least 1")
    make_config(missions[0], model=args.model, duration_s=args.duration)  # checks duration
    try:
        specs = [s.strip() for s in args.controllers.split(",") if s.strip()]
        controllers = resolve_controllers(specs, args.controller_param)
        for c in controllers:  # every flight's parameters, and each plug-in built once
            for v in variants(c):
                if c.is_plugin:
                    build(resolve(c.spec), dict(v.params))
    except (ControllerLookupError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    out = args.out or default_out_dir("compare")
    config = {"controllers": {c.label: c.spec for c in controllers},
              "controller_params": {c.label: dict(c.params) for c in controllers if c.params},
              "missions": missions, "scenarios": scenarios, "model": args.model,
              "duration_s": args.duration}
    with stoppable_run("compare", lambda: RunDirectory(out, "compare", config)) as run_dir:
        results = fly_all(controllers, missions, scenarios, model=args.model,
                          duration_s=args.duration, workers=args.workers,
                          show_progress=not args.quiet)
    report = format_report(controllers, results, missions, scenarios, args.model,
                           args.duration)
    write_text_atomic(out / "report.md", report)
    runs = summaries(controllers, results)
    run_dir.write_json("runs.json", runs)
    if args.json:
        write_json_atomic(args.json, runs)
    if not args.no_figures:
        write_figures(controllers, results, missions, list(scenarios), out / "figures")
    failed = sum(1 for r in runs if r["status"] != "completed")
    run_dir.finish("completed", runs=len(runs), not_completed=failed)
    print(format_summary(controllers, results, list(scenarios)))
    if failed:
        print(f"{failed} of {len(runs)} flights did not complete (see the report)")
    print(f"report: {out / 'report.md'}")
    return 0
