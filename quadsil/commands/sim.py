"""``quadsil sim <mission>``: fly a paper mission offline and report the indices.

``--controller`` names a built-in (rfbl, pdfl, ismc, tsc, ftstc), flown by the compiled kernel
(sim/runner.py) with ``--gains``/``--observer``; or a plug-in (control/registry.py: an
entry-point name or ``package.module:Class``) with ``--controller-param``/``--controller-params``,
flown by sim/plugin_runner.py (paper, physical) or sim/flight_runner.py (flight).

Ctrl-C and SIGTERM: the manifest records ``"ended": "sigint"`` / ``"sigterm"`` and the command
exits with 128 + the signal number. The offline run is one compiled call (sim/runner.py),
which a signal cannot cut short: the signal takes effect when it returns, and an interrupted
run keeps no samples (the time series is written after the run, atomically). A plug-in that
misbehaves ends the run with ``"ended": "controller_error"``, one line on stderr, exit 1.
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from functools import partial
from pathlib import Path

from quadsil.control import registry
from quadsil.control.laws import CONTROLLER_NAMES
from quadsil.control.plugin import Controller, ControllerError
from quadsil.model.reference_layout import MISSION_NAMES
from quadsil.runtime.errors import UsageError
from quadsil.runtime.offline_runs import (
    GAINS_NAMES,
    MODEL_NAMES,
    OBSERVER_NAMES,
    default_out_dir,
    format_axes_table,
    make_config,
    result_summary,
    write_run,
)
from quadsil.runtime.progress_line import (
    FIRST_RUN,
    ProgressPoller,
    add_quiet_argument,
    elapsed_text,
    progress_wanted,
)
from quadsil.runtime.run_signals import stoppable_run
from quadsil.runtime.rundir import (
    RunDirectory,
    add_plot_argument,
    write_json_atomic,
)
from quadsil.sim.plugin_runner import plugin_params_of, run_plugin
from quadsil.sim.runner import RunResult, run_offline


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Options that choose the controller, model and conditions of an offline run."""
    parser.add_argument("--controller", default="rfbl", metavar="SPEC",
                        help=f"a built-in ({', '.join(CONTROLLER_NAMES)}: the compiled kernel), "
                        "an installed plug-in's name (entry points 'quadsil.controllers') or "
                        "package.module:Class (a control/plugin.py controller)")
    parser.add_argument("--controller-param", action="append", default=[], metavar="K=V",
                        help="a plug-in's parameter (repeatable; overrides --controller-params)")
    parser.add_argument("--controller-params", type=Path, default=None, metavar="FILE.toml",
                        help="a plug-in's parameters from a TOML file (top-level name = value)")
    parser.add_argument("--model", default="paper", help=f"one of {', '.join(MODEL_NAMES)}")
    parser.add_argument("--gains", default="paper",
                        help=f"built-ins: one of {', '.join(GAINS_NAMES)}")
    parser.add_argument("--observer", default="auto",
                        help=f"built-ins: one of {', '.join(OBSERVER_NAMES)} (auto: the paper's "
                        "pairing)")
    parser.add_argument("--no-observer", action="store_true",
                        help="built-ins: fly without an observer")
    parser.add_argument("--feedforward", action="store_true",
                        help="built-ins: feed the reference's velocity and acceleration forward")
    parser.add_argument("--disturbance", default="paper", metavar="SPEC",
                        help="e.g. paper, none, 'x=harmonic:0.3:5,z=step:-0.5@8'")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds to fly (default: the mission's own)")
    parser.add_argument("--dt", type=float, default=1e-3, metavar="S", help="RK4 step (s)")
    parser.add_argument("--printed-circle", action="store_true",
                        help="the circle as printed (y = cos 0.5t), not as tabulated")
    parser.add_argument("--airframe", default="iris",
                        help="flight airframe for --model flight (iris, x500, mambo)")


def _builtin_name(args: argparse.Namespace) -> str:
    """The built-in ``--controller`` names; rfbl's conditions for a plug-in (unused then: the
    config's plugin fields record what flies)."""
    spec = args.controller.strip()
    return spec if spec.lower() in CONTROLLER_NAMES else "rfbl"


def config_from_args(args: argparse.Namespace, mission: str, log_every: int = 1):
    return make_config(
        mission=mission,
        controller=_builtin_name(args),
        model=args.model,
        gains=args.gains,
        observer="none" if args.no_observer else args.observer,
        feedforward=args.feedforward,
        disturbance=args.disturbance,
        duration_s=args.duration,
        dt_s=args.dt,
        printed_circle=args.printed_circle,
        log_every=log_every,
    )


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("sim", help="fly a paper mission offline (no network)")
    parser.add_argument("mission", help=f"one of {', '.join(MISSION_NAMES)}")
    add_run_arguments(parser)
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="run directory")
    add_plot_argument(parser, default=False)
    add_quiet_argument(parser)
    parser.add_argument("--json", type=Path, default=None, metavar="FILE",
                        help="write the result as one JSON object")
    parser.set_defaults(func=run)


#: Why an interrupted offline run has no time series.
OFFLINE_NOTE = "an interrupted offline run keeps no samples (one compiled call)"


def plugin_from_args(args: argparse.Namespace) -> Controller | None:
    """The plug-in ``--controller`` names, built with its parameters; None for a built-in's
    short name (the compiled kernel flies it). UsageError naming a bad choice."""
    spec = args.controller.strip()
    given_params = bool(args.controller_param) or args.controller_params is not None
    if spec.lower() in CONTROLLER_NAMES:
        if given_params:
            raise UsageError(f"--controller-param(s) set a plug-in's parameters; the built-in "
                             f"{spec} takes --gains/--observer/--feedforward (or name it "
                             f"quadsil.control.builtin:{spec.capitalize()} to fly it as a "
                             "plug-in)")
        return None
    builtin_only = {"--gains": args.gains != "paper", "--observer": args.observer != "auto",
                    "--no-observer": args.no_observer, "--feedforward": args.feedforward}
    for flag, given in builtin_only.items():
        if given:
            raise UsageError(f"{flag} applies to the built-in controllers; set the parameters "
                             f"of {spec} with --controller-param name=value")
    try:
        choice = registry.resolve(spec)
        return registry.build(choice, registry.parse_params(args.controller_param),
                              args.controller_params)
    except registry.ControllerLookupError as exc:
        raise UsageError(str(exc)) from None


def _plugin_config(config, spec: str, controller: Controller):
    """``config`` recording the plug-in that flies (spec as written, resolved parameters)."""
    return replace(config, plugin=spec, plugin_params=plugin_params_of(controller),
                   gains=None, gains_label="plugin")


def _controller_failed(run_dir: RunDirectory, exc: ControllerError, plot: bool = False) -> int:
    """The run up to the failure written (when the runner kept it), the manifest ended with
    the reason, one line."""
    if isinstance(exc.result, RunResult):
        write_run(run_dir, exc.result, plot, reason=str(exc))
    elif exc.result is not None:
        _write_flight_model_run(run_dir, exc.result)
        run_dir.finish("controller_error", reason=str(exc), t_end_s=exc.result.t_end_s)
    else:
        run_dir.finish("controller_error", reason=str(exc))
    sys.stderr.write(f"quadsil: {exc}; run directory {run_dir.path}\n")
    return 1


def run(args: argparse.Namespace) -> int:
    plugin = plugin_from_args(args)
    if args.model == "flight":
        return run_flight_model(args, plugin)
    config = config_from_args(args, args.mission)
    if plugin is not None:
        config = _plugin_config(config, args.controller.strip(), plugin)
    out = args.out or default_out_dir(f"sim-{args.mission}-{_dir_label(args)}")
    try:
        with (stoppable_run("sim", lambda: RunDirectory(out, "sim", config), OFFLINE_NOTE)
              as run_dir, _flying(args)):
            result = run_offline(config) if plugin is None else run_plugin(config, plugin)
            write_run(run_dir, result, args.plot)
    except ControllerError as exc:
        return _controller_failed(run_dir, exc, args.plot)
    summary = result_summary(result)
    if args.json:
        write_json_atomic(args.json, summary)
    if plugin is None:
        title = (f"{config.controller.name} on {args.mission} ({summary['model']} model, "
                 f"{summary['gains']} gains, observer {summary['observer_kind']})")
    else:
        title = f"{config.plugin} on {args.mission} ({summary['model']} model, plug-in)"
    pk = result.peaks
    return _report(title, result, f"torque {pk['torque_max_nm']:.3g} N m", out,
                   f"run diverged at t = {result.t_end_s:.3f} s (state not finite or beyond "
                   "limits)")


def run_flight_model(args: argparse.Namespace, plugin: Controller | None = None) -> int:
    """``--model flight``: the 6-DOF flight model with the PX4-like inner loop, ideal state
    (sim/flight_runner.py), the offline counterpart of ``quadsil fly``; ``plugin`` flies
    instead of the built-in when given."""
    from quadsil.runtime.offline_runs import make_flight_config
    from quadsil.sim.flight_runner import run_flight

    if args.dt != 1e-3:
        raise UsageError("--dt does not apply to --model flight (250 Hz, as SIL)")
    config = make_flight_config(
        mission=args.mission, controller=_builtin_name(args), gains=args.gains,
        observer="none" if args.no_observer else args.observer, feedforward=args.feedforward,
        disturbance=args.disturbance, duration_s=args.duration, airframe=args.airframe,
        printed_circle=args.printed_circle,
    )  # fmt: skip
    if plugin is not None:
        config = _plugin_config(config, args.controller.strip(), plugin)
    out = args.out or default_out_dir(f"sim-{args.mission}-{_dir_label(args)}-flight")
    try:
        with (stoppable_run("sim", lambda: RunDirectory(out, "sim", config), OFFLINE_NOTE)
              as run_dir, _flying(args)):
            return _flight_model_run(args, config, out, run_dir,
                                     partial(run_flight, controller=plugin))
    except ControllerError as exc:
        return _controller_failed(run_dir, exc, args.plot)


def _flying(args: argparse.Namespace) -> ProgressPoller:
    """A progress line on a terminal while the run flies (a first run compiles for a while)."""
    return ProgressPoller(elapsed_text(f"flying {args.mission} offline ({FIRST_RUN})"),
                          progress_wanted(args.quiet))


def _dir_label(args: argparse.Namespace) -> str:
    """The controller in a default run-directory name (a spec's class name)."""
    return args.controller.strip().rpartition(":")[2].rpartition(".")[2] or "controller"


def _write_flight_model_run(run_dir: RunDirectory, result) -> dict:
    """timeseries.csv and indices.json of a flight-model run; its summary."""
    from quadsil.sim.flight_runner import summary

    info = summary(result)
    if result.t is not None and len(result.t):
        cols = {"t_s": result.t}
        names = ("z", "zdot", "phi", "phidot", "theta", "thetadot", "psi", "psidot",
                 "x", "xdot", "y", "ydot")
        cols.update({f"truth_{n}": result.state[:, k] for k, n in enumerate(names)})
        cols.update({f"ref_{n}": result.reference[:, k]
                     for k, n in enumerate(("x", "y", "z", "vx", "vy", "vz", "ax", "ay",
                                            "az", "yaw", "yaw_rate", "yaw_acc"))})
        cols.update({f"sp_{n}": result.setpoint[:, k]
                     for k, n in enumerate(("phi_rad", "theta_rad", "psi_rad", "thrust"))})
        cols.update({f"motor_{k + 1}": result.motors[:, k] for k in range(4)})
        run_dir.write_csv("timeseries.csv", cols)
    run_dir.write_json("indices.json", info)
    return info


def _flight_model_run(args, config, out, run_dir, run_flight) -> int:
    result = run_flight(config)
    info = _write_flight_model_run(run_dir, result)
    run_dir.finish(result.status, t_end_s=result.t_end_s, wall_s=result.wall_s)
    if args.json:
        write_json_atomic(args.json, info)
    what = (f"{config.controller.name} on {args.mission} (flight model, {args.airframe}, "
            f"{info['gains']} gains, observer {info['observer_kind']}" if config.plugin is None
            else f"{config.plugin} on {args.mission} (flight model, {args.airframe}, plug-in")
    title = f"{what}, PX4-like inner loop)"
    return _report(title, result, f"hover thrust {result.hover_thrust:.3f}", out,
                   f"run {result.status}: {result.reason}")


def _report(title: str, result, extra: str, out: Path, failure: str) -> int:
    """Print the indices table, the peaks and the run directory; exit 1 when the run diverged."""
    print(title)
    print(format_axes_table(result.axes))
    pk = result.peaks
    print(f"peak tilt {pk['tilt_deg']:.1f} deg, thrust {pk['thrust_min_hover']:.2f}.."
          f"{pk['thrust_max_hover']:.2f} x hover; {extra}; wall {result.wall_s:.3f} s")
    print(f"run directory: {out}")
    if result.diverged:
        sys.stderr.write(f"quadsil: {failure}; wrote what it had to {out}\n")
        return 1
    return 0
