"""``quadsil montecarlo <mission>``: a seeded campaign over disturbances, parameter errors
and initial conditions, locally or on a Dask cluster; resumable.

``--controller`` takes built-in names (flown in batches by the compiled kernel) and plug-ins
(an entry point or ``package.module:Class``, flown run by run through the controller
interface; a worker builds each from its spec and ``--controller-param`` strings)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from quadsil.control.registry import ControllerLookupError, build, resolve
from quadsil.model.reference_layout import mission_from_name
from quadsil.runtime.errors import UsageError
from quadsil.runtime.montecarlo import (
    SchedulerError,
    dask_client,
    format_summary,
    plot_distributions,
    read_rows,
    run_campaign,
    summarise,
)
from quadsil.runtime.offline_runs import make_config
from quadsil.runtime.progress_line import add_quiet_argument
from quadsil.runtime.run_signals import stoppable_run
from quadsil.runtime.rundir import (
    RunDirectory,
    write_json_atomic,
)
from quadsil.sim.campaign import (
    VarySpecError,
    parse_vary_spec,
    resolve_controllers,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("montecarlo", help="a Monte Carlo campaign (resumable)")
    parser.add_argument("mission", help="step, circle, eight, square or spiral")
    parser.add_argument("--controller", default="rfbl", metavar="SPEC",
                        help="comma-separated built-ins or plug-ins, e.g. "
                             "rfbl,ismc,mypkg.lqr:Lqr")
    parser.add_argument("--controller-param", action="append", default=[], metavar="K=V",
                        help="a controller parameter (NAME.K=V for one of several "
                             "controllers); repeatable")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="fly each run S seconds (default: the mission's duration)")
    parser.add_argument("-n", type=int, default=100, help="runs per controller")
    parser.add_argument("--vary", default="", metavar="SPEC",
                        help="e.g. 'dist.amp=uniform:0.05:0.3,mass=normal:0:0.1'")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the draws (run j of a seed is the same anywhere; default 0)")
    parser.add_argument("--model", default="paper",
                        help="paper (eq. 2) or physical (eq. 1); default paper")
    parser.add_argument("--gains", default="paper",
                        help="the built-ins' gains: paper, tuned or sil (default paper)")
    parser.add_argument("--workers", type=int, default=2, help="local worker processes")
    add_quiet_argument(parser)
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="a Dask scheduler, e.g. tcp://127.0.0.1:8786 (needs quadsil[dask])")
    parser.add_argument("--chunk", type=int, default=50, help="runs per batch task")
    parser.add_argument("--out", type=Path, default=None, metavar="DIR",
                        help="run directory; an existing one resumes its campaign (default: "
                             "runs/montecarlo-<mission>-seed<seed>)")
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="write the summary as JSON")
    parser.set_defaults(func=run)


#: What a stopped campaign's manifest says of its runs.
RESUME_NOTE = "the runs done are in runs.csv; the same command resumes the campaign"


def run(args: argparse.Namespace) -> int:
    try:
        spec = parse_vary_spec(args.vary)
        mission = mission_from_name(args.mission)
        specs = [c.strip() for c in args.controller.split(",") if c.strip()]
        controllers = resolve_controllers(specs, args.controller_param)
        for c in controllers:  # a plug-in that cannot be built fails here, not in a worker
            if c.is_plugin:
                build(resolve(c.spec), dict(c.params))
    except (VarySpecError, ControllerLookupError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    plugins = [c for c in controllers if c.is_plugin]
    if args.n < 1:
        raise UsageError(f"-n must be at least 1, got {args.n}")
    if args.workers < 1 or args.chunk < 1:
        raise UsageError("--workers and --chunk must be at least 1")
    if plugins and args.gains != "paper":
        raise UsageError("--gains sets the built-in controllers' gains; a plug-in takes "
                         "--controller-param")
    for c in controllers:  # refuse bad model/gains/duration combinations before anything runs
        make_config(args.mission, controller="rfbl" if c.is_plugin else c.kind.name.lower(),
                    model=args.model, gains="paper" if c.is_plugin else args.gains,
                    duration_s=args.duration)
    out = args.out or Path("runs") / f"montecarlo-{args.mission}-seed{args.seed}"
    config = {"mission": args.mission, "controllers": [c.label for c in controllers],
              "n": args.n, "vary": spec.as_dict(), "vary_text": args.vary, "seed": args.seed,
              "model": args.model, "gains": args.gains}
    if plugins:
        config["plugins"] = {c.label: c.spec for c in plugins}
    if any(c.params for c in controllers):
        config["controller_params"] = {c.label: dict(c.params) for c in controllers if c.params}
    if args.duration is not None:
        config["duration_s"] = args.duration
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        previous = json.loads(manifest_path.read_text()).get("config", {})
        if previous and previous != config:
            raise UsageError(f"{out} holds a different campaign; choose another --out")
    scheduler = args.scheduler
    if scheduler:
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise UsageError("--scheduler needs Dask: pip install 'quadsil[dask]'") from None
        try:  # reached before anything is written
            scheduler = dask_client(args.scheduler)
        except SchedulerError as exc:
            raise UsageError(str(exc)) from None
    try:
        with stoppable_run("montecarlo", lambda: RunDirectory(out, "montecarlo", config),
                           RESUME_NOTE) as run_dir:
            runs_csv = run_campaign(out, mission.name.lower(), controllers, args.n, spec,
                                    args.seed, model=args.model, gains=args.gains,
                                    workers=args.workers, scheduler=scheduler,
                                    chunk_size=args.chunk, duration_s=args.duration,
                                    progress=not args.quiet)
    finally:
        if scheduler is not None and not isinstance(scheduler, str):
            scheduler.close()
    rows = read_rows(runs_csv)
    summary = summarise(rows)
    run_dir.write_json("summary.json", summary)
    if args.json:
        write_json_atomic(args.json, summary)
    plot_distributions(rows, out / "distributions.png")
    run_dir.finish("completed", runs=len(rows))
    print(format_summary(summary))
    print(f"runs: {runs_csv}")
    return 0
