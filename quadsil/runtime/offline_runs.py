"""Building offline runs from command-line choices, and what a run writes and prints.

Shared by ``quadsil sim``, ``quadsil paper`` and ``quadsil bench sim``.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np

from quadsil.control.builtin import paired_observer
from quadsil.control.laws import ControllerKind, ObserverKind, controller_from_name
from quadsil.control.number_text import format_table, format_value
from quadsil.control.options import ControlOptions
from quadsil.model.paper_model import AXIS_NAMES, N_STATE, ModelReading
from quadsil.model.reference_layout import (
    Mission,
    mission_from_name,
)
from quadsil.runtime.errors import UsageError
from quadsil.runtime.rundir import RunDirectory
from quadsil.sim.offline_kernel import TRACKED_AXES
from quadsil.sim.runner import (
    RunConfig,
    RunResult,
)
from quadsil.vehicle.disturbances import DisturbanceSpecError, parse_disturbance_spec

MODEL_NAMES = ("paper", "physical", "flight")
#: Models flown by sim/runner.py (the paper's Euler model); "flight" is the 6-DOF flight
#: model with the PX4-like inner loop (sim/flight_runner.py, :func:`make_flight_config`).
RUNNER_MODELS = ("paper", "physical")
GAINS_NAMES = ("paper", "tuned", "sil")
OBSERVER_NAMES = ("auto", "nhdo", "ftdo", "none")


def default_observer(controller: ControllerKind) -> ObserverKind:
    """The observer each controller is patched with in the paper (control/builtin.py)."""
    return paired_observer(controller)


def make_config(
    mission: str,
    controller: str = "rfbl",
    model: str = "paper",
    gains: str = "paper",
    observer: str = "auto",
    feedforward: bool = False,
    disturbance: str = "paper",
    duration_s: float | None = None,
    dt_s: float = 1e-3,
    printed_circle: bool = False,
    log_every: int = 1,
) -> RunConfig:
    """A RunConfig from CLI-style names; UsageError naming any bad value."""
    try:
        mission_kind = mission_from_name(mission)
        controller_kind = controller_from_name(controller)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if model not in MODEL_NAMES:
        raise UsageError(f"unknown model {model!r} (choose from {', '.join(MODEL_NAMES)})")
    if model not in RUNNER_MODELS:
        raise UsageError(f"model {model!r} is flown by make_flight_config, not make_config")
    if gains not in GAINS_NAMES:
        raise UsageError(f"unknown gains {gains!r} (choose from {', '.join(GAINS_NAMES)})")
    if observer not in OBSERVER_NAMES:
        raise UsageError(f"unknown observer {observer!r} (choose from {', '.join(OBSERVER_NAMES)})")
    if not (dt_s > 0 and math.isfinite(dt_s)):
        raise UsageError(f"step --dt must be positive, got {dt_s!r}")
    if duration_s is not None and not (duration_s > 0 and math.isfinite(duration_s)):
        raise UsageError(f"--duration must be positive, got {duration_s!r}")
    try:
        parse_disturbance_spec(disturbance)
    except DisturbanceSpecError as exc:
        raise UsageError(str(exc)) from None
    if observer == "auto":
        obs = default_observer(controller_kind)
    else:
        obs = ObserverKind[observer.upper()]
    reading = ModelReading.PAPER if model == "paper" else ModelReading.PHYSICAL
    config = RunConfig(
        mission=mission_kind,
        controller=controller_kind,
        observer=obs,
        reading=reading,
        options=ControlOptions(feedforward=feedforward),
        disturbance=disturbance,
        dt_s=dt_s,
        duration_s=duration_s,
        printed_circle=printed_circle,
        log_every=log_every,
    )
    # Record the gains that fly (the manifest shows them, not "default").
    config = replace(config, gains=config.resolved_gains())
    if gains == "tuned":
        if controller_kind != ControllerKind.RFBL:
            raise UsageError("--gains tuned exists for the rfbl controller only")
        from quadsil.control.tuned import tuned_config

        tuned_gains, tuned_options, tuned_nhdo = tuned_config(mission_kind, config.airframe)
        config = replace(
            config, gains=tuned_gains, gains_label="tuned", options=tuned_options,
            nhdo=tuned_nhdo, reading=ModelReading.PHYSICAL,
        )
    if gains == "sil":
        if controller_kind != ControllerKind.RFBL:
            raise UsageError("--gains sil exists for the rfbl controller only")
        from quadsil.control.sil_gains import sil_config

        sil_g, sil_options, sil_nhdo = sil_config()
        config = replace(
            config, gains=sil_g, gains_label="sil",
            options=replace(sil_options, feedforward=True), nhdo=sil_nhdo,
        )  # fmt: skip
    return config


def make_flight_config(
    mission: str,
    controller: str = "rfbl",
    gains: str = "paper",
    observer: str = "auto",
    feedforward: bool = False,
    disturbance: str = "paper",
    duration_s: float | None = None,
    airframe: str = "iris",
    printed_circle: bool = False,
    log_every: int = 1,
):
    """A FlightRunConfig (``--model flight``) from CLI-style names: the same mission,
    controller, gains, observer and disturbance choices as :func:`make_config` (which checks
    them), flown on the flight airframe ``airframe``."""
    from quadsil.sim.flight_runner import FlightRunConfig
    from quadsil.vehicle.flight_vehicle import FLIGHT_AIRFRAMES

    if airframe not in FLIGHT_AIRFRAMES:
        raise UsageError(f"unknown airframe {airframe!r} "
                         f"(choose from {', '.join(FLIGHT_AIRFRAMES)})")
    base = make_config(
        mission=mission, controller=controller, model="physical", gains=gains,
        observer=observer, feedforward=feedforward, disturbance=disturbance,
        duration_s=duration_s, printed_circle=printed_circle,
    )  # fmt: skip
    if gains == "tuned":
        # The tuned set's limits (thrust <= 4 x hover) are per airframe: this airframe's.
        from quadsil.control.tuned import tuned_config
        from quadsil.vehicle.flight_vehicle import flight_airframe
        from quadsil.vehicle.thrust_model import paper_params_for

        tg, topt, tnhdo = tuned_config(base.mission, paper_params_for(flight_airframe(airframe)))
        base = replace(base, gains=tg, options=topt, nhdo=tnhdo)
    return FlightRunConfig(
        mission=base.mission, controller=base.controller, observer=base.observer,
        gains=base.resolved_gains(), gains_label=base.gains_label,
        observer_gains=base.observer_gains_array(), options=base.options,
        reading=ModelReading.PHYSICAL, airframe=airframe, disturbance=disturbance,
        duration_s=base.duration, printed_circle=printed_circle, log_every=log_every,
    )  # fmt: skip


def result_summary(result: RunResult) -> dict:
    """The machine-readable result of one run (``quadsil sim --json``). A plug-in is named by
    its spec, with its parameters; the built-ins' gains, observer and feed-forward are null."""
    c = result.config
    builtin = c.plugin is None
    return {
        "mission": c.mission.name.lower(),
        "controller": c.controller.name.lower() if builtin else c.plugin,
        "model": "paper" if c.reading == ModelReading.PAPER else "physical",
        "gains": c.gains_label if builtin else None,
        "observer": c.observer != ObserverKind.NONE if builtin else None,
        "observer_kind": c.observer.name.lower() if builtin else None,
        "feedforward": bool(c.options.feedforward) if builtin else None,
        "disturbance": c.disturbance,
        "axes": result.axes,
        "peaks": result.peaks,
        "effort": result.effort,
        "status": result.status,
        "t_end_s": result.t_end_s,
        "wall_s": result.wall_s,
        **({} if builtin else {"controller_params": dict(c.plugin_params)}),
    }


def format_axes_table(axes: dict[str, dict]) -> str:
    """The per-axis indices as a fixed-width text table (4 significant figures)."""
    header = ("axis", "IAE", "ITAE", "ISE", "ITSE", "ts (s)", "RMS", "max")
    rows = [(name, *(format_value(axes[name][k])
                     for k in ("iae", "itae", "ise", "itse", "ts", "rms", "max")))
            for name in TRACKED_AXES]
    return format_table(header, rows)


def time_series_columns(result: RunResult) -> dict[str, np.ndarray]:
    """Named columns of the logged time series (truth, reference, commands, d, d_hat)."""
    state_names = ("z", "zdot", "phi", "phidot", "theta", "thetadot", "psi", "psidot",
                   "x", "xdot", "y", "ydot")
    ref_names = ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate", "yaw_acc")
    input_names = ("fz_n", "tau_phi_nm", "tau_theta_nm", "tau_psi_nm", "fx_virtual", "fy_virtual")
    cols: dict[str, np.ndarray] = {"t_s": result.t}
    state = result.y[:, :N_STATE]
    cols.update({f"truth_{n}": state[:, k] for k, n in enumerate(state_names)})
    cols.update({f"ref_{n}": result.reference[:, k] for k, n in enumerate(ref_names)})
    cols.update({f"cmd_{n}": result.u[:, k] for k, n in enumerate(input_names)})
    cols.update({f"d_{n}": result.d[:, k] for k, n in enumerate(AXIS_NAMES)})
    cols.update({f"dhat_{n}": result.d_hat[:, k] for k, n in enumerate(AXIS_NAMES)})
    return cols


def write_run(run_dir: RunDirectory, result: RunResult, plot: bool,
              reason: str | None = None) -> None:
    """Time series, indices and (optionally) plots of a finished run, then the manifest
    (with ``reason`` when it ended early)."""
    if result.t is not None and len(result.t):
        run_dir.write_csv("timeseries.csv", time_series_columns(result))
    run_dir.write_json("indices.json", result_summary(result))
    if plot and result.t is not None and len(result.t) > 1:
        from quadsil.runtime.plots import plot_run

        c = result.config
        label = c.plugin or c.controller.name
        plot_run(result, run_dir.path, f"{label} / {c.mission.name.lower()}")
    extra = {"reason": reason} if reason else {}
    run_dir.finish(result.status, t_end_s=result.t_end_s, wall_s=result.wall_s, **extra)


def default_out_dir(prefix: str) -> Path:
    import datetime as dt

    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    return Path("runs") / f"{prefix}-{stamp}"


__all__ = ["make_config", "result_summary", "format_axes_table", "write_run", "Mission"]
