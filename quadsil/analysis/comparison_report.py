"""The comparison report: any set of controllers over the paper's five missions, under
disturbances large enough to show what an observer does, each flown with and without it.

Built-in short names (rfbl, pdfl, ismc, tsc, ftstc) fly the compiled kernel (run_batch, one
batch per mission, controller and observer setting across the scenarios); every other
controller flies the interface's offline path (sim/plugin_runner.py run_plugin), built from
its spec and parameter strings, in worker processes when ``workers`` > 1. For the paper's
controllers both paths give the same indices (relative differences below 1e-9).

Observer switch: a built-in is flown with its ``observer`` parameter (auto: the paper's
pairing, or the one given) and with ``observer=none``. A plug-in whose Params has a field
named ``observer`` is flown with it on and off: a bool field True / False; a str field the
value given (or its default) / ``"none"`` (a str observer that is ``"none"`` already cannot be
switched on: flown once). A plug-in without such a field is flown once, marked
"no observer switch". Scenarios are named disturbance specs (vehicle/disturbances.py).
"""

from __future__ import annotations

import concurrent.futures as cf
import math
import multiprocessing
from dataclasses import dataclass, replace
from pathlib import Path

from quadsil.analysis.paper_report import MISSIONS
from quadsil.control.number_text import format_ratio, format_table, format_value
from quadsil.control.plugin import ControllerError
from quadsil.control.registry import describe_params, resolve
from quadsil.runtime.montecarlo import builtin_options, fly_plugin
from quadsil.runtime.offline_runs import make_config, result_summary
from quadsil.runtime.progress_line import CountProgress
from quadsil.sim.campaign import CampaignController
from quadsil.sim.offline_kernel import TRACKED_AXES
from quadsil.sim.runner import RunResult, run_batch

INDICES = ("iae", "itae", "ise", "itse", "ts")
#: A gust-like wind: on x and y a mean force plus three harmonics at unrelated frequencies
#: (0.7 to 6.3 rad/s), as accelerations (m/s^2; the Mambo's 63 g make 1 m/s^2 = 0.063 N).
GUST = ("x=const:1.0,x=harmonic:0.6:0.7,x=harmonic:0.4:2.3:1,x=harmonic:0.2:5.1:2,"
        "y=const:-0.5,y=harmonic:0.5:0.9:0.5,y=harmonic:0.3:3.1:2,y=harmonic:0.2:6.3:1")
#: name -> (disturbance spec, what it is).
SCENARIOS: dict[str, tuple[str, str]] = {
    "paper": ("paper", "the paper's 0.1 sin 2t on all six axes (section IV.A)"),
    "harmonic": ("all=harmonic:1.0:2", "1.0 sin 2t on all six axes: ten times the paper's"),
    "steps": ("x=step:2@5,y=step:-2@8,z=step:-3@6",
              "force steps: +2 m/s^2 on x at 5 s, -2 on y at 8 s, -3 on z at 6 s"),
    "gust": (GUST, "gust-like wind on x and y: a mean of 1.0 / -0.5 m/s^2 plus three "
                   "harmonics each (0.7-6.3 rad/s, up to 0.6 m/s^2)"),
}
WITH, WITHOUT, NO_SWITCH = "with", "without", "no observer switch"


@dataclass(frozen=True)
class Variant:
    """One way a controller is flown: ``observer`` (WITH, WITHOUT or NO_SWITCH) and the
    parameters that make it so."""

    observer: str
    params: tuple[tuple[str, str], ...]


def _with(params: tuple[tuple[str, str], ...], key: str, value: str) -> tuple:
    return tuple(sorted({**dict(params), key: value}.items()))


def variants(c: CampaignController) -> list[Variant]:
    """How ``c`` is flown: with and without its observer, or once (module doc)."""
    given = dict(c.params)
    if c.kind is not None:
        on = builtin_options(c.kind.name.lower(), c.params)["observer"]
        on = "auto" if on == "none" else on
        return [Variant(WITH, _with(c.params, "observer", on)),
                Variant(WITHOUT, _with(c.params, "observer", "none"))]
    fields = {name: (kind, default) for name, kind, default in describe_params(resolve(c.spec).cls)}
    kind, default = fields.get("observer", (None, None))
    if kind == "bool":
        return [Variant(WITH, _with(c.params, "observer", "true")),
                Variant(WITHOUT, _with(c.params, "observer", "false"))]
    if kind == "str" and str(given.get("observer", default)).lower() != "none":
        return [Variant(WITH, _with(c.params, "observer", str(given.get("observer", default)))),
                Variant(WITHOUT, _with(c.params, "observer", "none"))]
    return [Variant(NO_SWITCH, c.params)]


#: (mission, scenario, controller label, observer) -> the flight's result, or why it failed.
Results = dict[tuple[str, str, str, str], "RunResult | str"]


def _config(mission: str, model: str, disturbance: str, duration_s: float | None,
            log_every: int, **builtin: object) -> object:
    return make_config(mission, model=model, disturbance=disturbance, duration_s=duration_s,
                       log_every=log_every, **builtin)


def _fly_one(spec: str, params: tuple, config: object) -> RunResult | str:
    """One plug-in flight; a misbehaving controller's error as the result (a worker)."""
    try:
        return fly_plugin(spec, params, replace(config, plugin=spec, plugin_params=params))
    except ControllerError as exc:
        return f"failed: {exc}"


def fly_all(controllers: list[CampaignController], missions: list[str],
            scenarios: dict[str, str], model: str = "paper", duration_s: float | None = None,
            log_every: int = 10, workers: int = 2, show_progress: bool = True) -> Results:
    """Every flight of the report: each mission x scenario x controller x observer variant
    (module doc for which path flies what); ``[n/N]`` progress on stderr."""
    names = list(scenarios)
    batches, singles = [], []
    for mission in missions:
        for c in controllers:
            for v in variants(c):
                if c.kind is not None:
                    options = builtin_options(c.kind.name.lower(), v.params)
                    configs = [_config(mission, model, scenarios[s], duration_s, log_every,
                                       controller=c.kind.name.lower(), **options)
                               for s in names]
                    batches.append(((mission, c.label, v.observer), configs))
                else:
                    for s in names:
                        config = _config(mission, model, scenarios[s], duration_s, log_every)
                        singles.append(((mission, s, c.label, v.observer), c.spec, v.params,
                                        config))
    total, done = len(batches) * len(names) + len(singles), 0
    results: Results = {}
    shown = CountProgress(total, enabled=None if show_progress else False)
    shown.show(0, "runs done")

    def note(label: str, k: int = 1) -> None:
        nonlocal done
        done += k
        shown.show(done, f"runs done, last {label}")

    for (mission, label, observer), configs in batches:
        for s, result in zip(names, run_batch(configs)):
            results[(mission, s, label, observer)] = result
        note(f"{label} {observer} observer: {mission}", len(names))
    if workers > 1 and len(singles) > 1:
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(_fly_one, spec, params, config): key
                       for key, spec, params, config in singles}
            for future in cf.as_completed(futures):
                key = futures[future]
                results[key] = future.result()
                note(f"{key[2]} {key[3]}: {key[0]} {key[1]}")
    else:
        for key, spec, params, config in singles:
            results[key] = _fly_one(spec, params, config)
            note(f"{key[2]} {key[3]}: {key[0]} {key[1]}")
    return results


def _rows(controllers: list[CampaignController], results: Results, mission: str,
          scenario: str) -> list[tuple[str, str, RunResult | str]]:
    """(controller label, observer, result) of one mission and scenario, in report order."""
    return [(c.label, v.observer, results[(mission, scenario, c.label, v.observer)])
            for c in controllers for v in variants(c)
            if (mission, scenario, c.label, v.observer) in results]


def _cell(result: RunResult | str, axis: str, index: str) -> str:
    if isinstance(result, str):
        return "failed"
    return format_value(result.axes[axis].get(index))


def _row(cells: list[str]) -> str:
    return "| " + " | ".join(cells) + " |"


def _ratio(with_v: float | None, without_v: float | None) -> str:
    if with_v is None or without_v is None or not without_v or math.isnan(without_v):
        return "-"
    return format_ratio(with_v / without_v)


def observer_table(controllers: list[CampaignController], results: Results, mission: str,
                   scenario: str) -> list[str]:
    """Markdown lines: per switchable controller and axis, IAE with / without the observer
    and their ratio (below 1: the observer lowers the error)."""
    lines = [_row(["controller"] + [f"{a}: IAE with / without (ratio)" for a in TRACKED_AXES]),
             "|---|" + "---|" * len(TRACKED_AXES)]
    for c in controllers:
        on = results.get((mission, scenario, c.label, WITH))
        off = results.get((mission, scenario, c.label, WITHOUT))
        if on is None or off is None:
            continue
        cells = [c.label]
        for axis in TRACKED_AXES:
            if isinstance(on, str) or isinstance(off, str):
                cells.append("failed")
                continue
            a, b = on.axes[axis]["iae"], off.axes[axis]["iae"]
            cells.append(f"{format_value(a)} / {format_value(b)} ({_ratio(a, b)})")
        lines.append(_row(cells))
    return lines


def totals(controllers: list[CampaignController], results: Results,
           scenarios: list[str]) -> dict[tuple[str, str, str], float | None]:
    """(scenario, controller label, observer) -> IAE summed over missions and x, y, z (None
    if a flight failed or diverged)."""
    out: dict[tuple[str, str, str], float | None] = {}
    for (_mission, scenario, label, observer), result in results.items():
        if scenario not in scenarios:
            continue
        key = (scenario, label, observer)
        bad = isinstance(result, str) or result.status != "completed"
        if bad or out.get(key, 0.0) is None:
            out[key] = None
            continue
        out[key] = out.get(key, 0.0) + sum(result.axes[a]["iae"] for a in ("x", "y", "z"))
    return out


def strongest_effect(results: Results, scenario: str, label: str) -> tuple[float, str] | None:
    """The smallest IAE ratio with/without the observer over missions and x, y, z, and where
    (``mission/axis``); None without both flights."""
    best: tuple[float, str] | None = None
    for (mission, s, lab, observer), on in results.items():
        off = results.get((mission, s, lab, WITHOUT))
        if (s, lab, observer) != (scenario, label, WITH) or off is None:
            continue
        if isinstance(on, str) or isinstance(off, str):
            continue
        for axis in ("x", "y", "z"):
            a, b = on.axes[axis]["iae"], off.axes[axis]["iae"]
            if b and not math.isnan(b) and (best is None or a / b < best[0]):
                best = (a / b, f"{mission}/{axis}")
    return best


def format_summary(controllers: list[CampaignController], results: Results,
                   scenarios: list[str]) -> str:
    """The terminal's summary: per scenario and controller the IAE summed over missions and
    x, y, z, with / without the observer and the ratio, and the observer's strongest effect
    (smallest ratio of one mission and axis)."""
    sums = totals(controllers, results, scenarios)
    rows = []
    for s in scenarios:
        for c in controllers:
            on = sums.get((s, c.label, WITH), sums.get((s, c.label, NO_SWITCH)))
            off = sums.get((s, c.label, WITHOUT))
            best = strongest_effect(results, s, c.label)
            where = "-" if best is None else f"{format_ratio(best[0])} {best[1]}"
            rows.append((s, c.label, format_value(on), format_value(off), _ratio(on, off),
                         where))
    header = ("scenario", "controller", "sum IAE with", "without", "ratio",
              "strongest (ratio, mission/axis)")
    return format_table(header, rows, align="llrrrl")


def format_report(controllers: list[CampaignController], results: Results,
                  missions: list[str], scenarios: dict[str, str], model: str,
                  duration_s: float | None) -> str:
    """The Markdown report: set-up, the observer's contribution, every index per axis."""
    flown = "the mission's duration" if duration_s is None else f"{duration_s:g} s"
    lines = ["# quadsil comparison report", "",
             f"Model: {model} reading (eq. {'2' if model == 'paper' else '1'}), Mambo of "
             f"Table 17, RK4 at 1 ms, each mission flown for {flown}. Built-in short names "
             "fly the compiled kernel; other controllers the controller interface's offline "
             "path (run_plugin), which flies the paper's controllers to the same indices.", "",
             "Observer switch: a built-in flies with its observer (the paper's pairing unless "
             "`observer` is given) and with `observer=none`. A plug-in whose Params has a "
             "field named `observer` flies with it on and off (bool: true / false; str: the "
             "value given or its default / `none`); one without flies once, marked "
             f"'{NO_SWITCH}'.", "", "## Controllers", "",
             _row(["controller", "spec", "path", "parameters", "observer"]),
             "|---|---|---|---|---|"]
    for c in controllers:
        vs = variants(c)
        params = ", ".join(f"{k}={v}" for k, v in c.params) or "defaults"
        lines.append(_row([c.label, f"`{c.spec}`", "run_plugin" if c.is_plugin else "kernel",
                           params, " / ".join(v.observer for v in vs)]))
    lines += ["", "## Scenarios", "", _row(["scenario", "disturbance spec", "what"]),
              "|---|---|---|"]
    for name, spec in scenarios.items():
        what = SCENARIOS[name][1] if name in SCENARIOS and SCENARIOS[name][0] == spec else ""
        lines.append(_row([name, f"`{spec}`", what]))
    lines += ["", "## Summary", "",
              "IAE summed over the missions and x, y, z, with / without the observer, their "
              "ratio, and the observer's strongest effect: the smallest ratio of one mission "
              "and axis (below 1: the observer lowers the error).", "", "```"]
    lines += format_summary(controllers, results, list(scenarios)).splitlines() + ["```"]
    lines += ["", "## The observer's contribution", "",
              "Cells: IAE with / without the observer (ratio with/without).", ""]
    for s in scenarios:
        for mission in missions:
            lines += [f"### {s}: {mission}", ""]
            lines += observer_table(controllers, results, mission, s) + [""]
    lines += ["## Indices per mission and axis", ""]
    for s in scenarios:
        for mission in missions:
            rows = _rows(controllers, results, mission, s)
            for axis in TRACKED_AXES:
                lines += [f"### {s}: {mission}, {axis} axis", "",
                          _row(["controller", "observer"]
                               + [i.upper() if i != "ts" else "ts (s)" for i in INDICES]
                               + ["status"]),
                          "|---|---|" + "---|" * (len(INDICES) + 1)]
                for label, observer, result in rows:
                    status = result if isinstance(result, str) else result.status
                    lines.append(_row([label, observer]
                                      + [_cell(result, axis, i) for i in INDICES] + [status]))
                lines.append("")
    return "\n".join(lines)


def summaries(controllers: list[CampaignController], results: Results) -> list[dict]:
    """Every flight's machine-readable result (runs.json), named by label and observer."""
    specs = {c.label: c.spec for c in controllers}
    out = []
    for (mission, scenario, label, observer), result in results.items():
        entry = {"mission": mission, "scenario": scenario, "controller": label,
                 "spec": specs[label], "observer": observer}
        if isinstance(result, str):
            entry["status"] = result
        else:
            s = result_summary(result)
            for key in ("controller", "observer", "observer_kind", "mission"):
                s.pop(key, None)
            entry.update(s)
        out.append(entry)
    return out


def write_figures(controllers: list[CampaignController], results: Results,
                  missions: list[str], scenarios: list[str], out_dir: Path) -> list[Path]:
    """Per mission and scenario: the x-y path of each controller with its observer (or its
    only flight) against the reference, and the x, y, z tracking errors over time (a colour
    and marker per controller; solid: with the observer, dotted: without)."""
    from quadsil.model.paper_model import S_X, S_Y, S_Z
    from quadsil.model.reference_layout import R_X, R_Y, R_Z
    from quadsil.runtime.plots import (
        REFERENCE_STYLE,
        label,
        legend,
        line_style,
        plt,
        save,
        set_ylim,
    )

    out_dir.mkdir(parents=True, exist_ok=True)
    labels = [c.label for c in controllers]
    paths = []
    for mission in missions:
        for s in scenarios:
            fig, ax = plt.subplots(2, 2, figsize=(12, 7.5))
            path_ax, err_axes = ax[0, 0], (ax[0, 1], ax[1, 0], ax[1, 1])
            drew_ref = False
            errors: dict[int, list] = {k: [] for k in range(3)}
            for name, observer, result in _rows(controllers, results, mission, s):
                if isinstance(result, str) or result.t is None:
                    continue
                style = line_style(labels.index(name), len(result.t))
                style["linestyle"] = ":" if observer == WITHOUT else "-"
                y, r = result.state, result.reference
                if not drew_ref:
                    path_ax.plot(r[:, R_X], r[:, R_Y], label="reference", **REFERENCE_STYLE)
                    drew_ref = True
                if observer != WITHOUT:
                    path_ax.plot(y[:, S_X], y[:, S_Y], label=name, **style)
                for k, (axis, si, ri) in enumerate(zip(err_axes, (S_X, S_Y, S_Z),
                                                       (R_X, R_Y, R_Z))):
                    e = y[:, si] - r[:, ri]
                    axis.plot(result.t, e, label=f"{name} ({observer})", **style)
                    errors[k].append(e)
            label(path_ax, "y (m)", xlabel="x (m)", title="path (with observer)")
            path_ax.legend(fontsize=7)
            for k, (axis, name) in enumerate(zip(err_axes, ("x", "y", "z"))):
                set_ylim(axis, errors[k])
                label(axis, f"e_{name} (m)", title=f"{name} tracking error")
            legend(err_axes[0])
            title = f"{mission}, scenario {s}: solid with the observer, dotted without"
            paths.append(save(fig, out_dir / f"{mission}_{s}.png", title, dpi=100))
    return paths


__all__ = ["MISSIONS", "SCENARIOS", "fly_all", "format_report", "format_summary",
           "summaries", "variants", "write_figures"]
