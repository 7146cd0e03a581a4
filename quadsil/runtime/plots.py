"""PNG figures: how every figure quadsil writes draws its lines, sets its ranges and labels
its axes, and the four figures of an offline run (3-D trajectory, tracking per axis, control
effort, disturbance against its estimates). Headless (Agg backend).

Every figure has a title, every axis a label with its unit, every line a legend entry and a
(colour, line style, marker) of its own, so curves that lie on top of each other stay
distinguishable; the reference is black dashed, a true disturbance a wide grey band the
estimates are drawn over. A panel's y range is set by the flight (reference, flown
trajectory, true disturbance); an estimate's start-up transient beyond it is clipped at the
edge and named in a note on the panel (docs/formats.md).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quadsil.control.number_text import format_value  # noqa: E402
from quadsil.model.paper_model import AXIS_NAMES, S_PSI, S_X, S_Y, S_Z  # noqa: E402
from quadsil.model.reference_layout import R_X, R_Y, R_YAW, R_Z  # noqa: E402

#: The reference: black dashed, under the flown lines.
REFERENCE_STYLE = {"color": "k", "linestyle": "--", "linewidth": 1.0, "zorder": 1}
#: A true disturbance: a wide grey band, so an estimate on top of it stays visible.
TRUTH_STYLE = {"color": "0.6", "linestyle": "-", "linewidth": 3.5, "alpha": 0.7, "zorder": 1}
_DASHES = ("-", "--", "-.", ":")
_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "*")
#: Markers per line: a few, so they mark the line without hiding it.
MARKERS_PER_LINE = 10
#: An estimate within this of the true value (in the panel's unit) is never clipped.
CLIP_FLOOR = 1e-6
#: Units of the tracked axes and of the disturbance channels (SI).
AXIS_UNITS = {"x": "m", "y": "m", "z": "m", "yaw": "rad"}
CHANNEL_UNITS = {"z": "m/s²", "x": "m/s²", "y": "m/s²", "phi": "rad/s²", "theta": "rad/s²",
                 "psi": "rad/s²"}
#: The four inputs of eq. (1)/(2), in U_* order, with their units.
INPUT_LABELS = ("Fz (N)", "tau_phi (N m)", "tau_theta (N m)", "tau_psi (N m)")
TIME_LABEL = "t (s)"

#: A line of a panel: (legend label, time (s), values).
Line = tuple[str, np.ndarray, np.ndarray]


def line_style(k: int, n_samples: int) -> dict:
    """The k-th line's style: a colour, a line style and a marker of its own (the (colour,
    line style) pairs of k < 40 all differ); the markers of different lines are staggered."""
    every = max(1, n_samples // MARKERS_PER_LINE)
    return {"color": f"C{k % 10}", "linestyle": _DASHES[(k + k // 10) % len(_DASHES)],
            "marker": _MARKERS[k % len(_MARKERS)], "markersize": 4, "linewidth": 1.2,
            "markevery": ((k * every) // 5 % every, every), "zorder": 2 + k}


def draw(ax, lines: Sequence[Line], reference: Line | None = None,
         truth: Line | None = None) -> None:
    """The reference (black dashed), a true value (grey band) and the lines (line_style)."""
    if truth is not None:
        ax.plot(truth[1], truth[2], label=truth[0], **TRUTH_STYLE)
    if reference is not None:
        ax.plot(reference[1], reference[2], label=reference[0], **REFERENCE_STYLE)
    for k, (label, t, y) in enumerate(lines):
        ax.plot(t, y, label=label, **line_style(k, len(t)))


def _finite(y: np.ndarray) -> np.ndarray:
    y = np.asarray(y, dtype=float)
    return y[np.isfinite(y)]


def robust_range(y: np.ndarray, fences: float = 3.0) -> tuple[float, float] | None:
    """Where a signal spends its time: its quartiles widened by ``fences`` interquartile
    ranges (an estimation error's noise, not a start-up spike), within its own extremes."""
    y = _finite(y)
    if not y.size:
        return None
    q1, q3 = np.percentile(y, (25.0, 75.0))
    iqr = q3 - q1
    return max(float(y.min()), q1 - fences * iqr), min(float(y.max()), q3 + fences * iqr)


def set_ylim(ax, keep: Sequence[np.ndarray], clip: Sequence[Line] = (), unit: str = "",
             about: tuple[np.ndarray, np.ndarray] | None = None,
             pad: float = 0.08) -> tuple[float, float]:
    """The panel's y range: all of ``keep`` (the flight) and where each ``clip`` line (an
    estimate) spends its time: the robust range of its difference from ``about`` (t, true
    value), added to the true value's range. A clip line beyond is cut at the edge, with a
    note naming its peak. Returns the limits."""
    spans = [(float(v.min()), float(v.max())) for v in map(_finite, keep) if v.size]
    for _, t, y in clip:
        base = np.zeros(len(y)) if about is None else np.interp(t, *about)
        r = robust_range(np.asarray(y, dtype=float) - base)
        if r is not None:  # never narrower than CLIP_FLOOR: rounding noise is not clipped
            b = _finite(base)
            spans.append((float(b.min()) + min(r[0], -CLIP_FLOOR),
                          float(b.max()) + max(r[1], CLIP_FLOOR)))
    if not spans:
        return ax.get_ylim()
    lo, hi = min(s[0] for s in spans), max(s[1] for s in spans)
    span = hi - lo if hi > lo else max(abs(hi), 1.0) * 0.1
    limits = (lo - pad * span, hi + pad * span)
    ax.set_ylim(*limits)
    notes = []
    for label, t, y in clip:
        y = np.asarray(y, dtype=float)
        outside = np.isfinite(y) & ((y < limits[0]) | (y > limits[1]))
        if outside.any():
            k = int(np.argmax(np.where(outside, np.abs(y), -np.inf)))
            value = format_value(y[k]) + (f" {unit}" if unit else "")
            notes.append(f"{label} clipped: peak {value} at t = {float(t[k]):.2f} s")
    if notes:
        ax.text(0.01, 0.97, "\n".join(notes), transform=ax.transAxes, fontsize=7, va="top",
                bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.85})
    return limits


def label(ax, ylabel: str, xlabel: str = TIME_LABEL, title: str | None = None) -> None:
    """Both axis labels (with units), the panel's title and its grid; tick labels on every
    panel, so that each reads on its own."""
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.tick_params(labelbottom=True)
    if title:
        ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)


def legend(ax, **kwargs) -> None:
    """The figure's legend, beside ``ax`` (the top panel), off the data."""
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, **kwargs)


def save(fig, path: Path, title: str | None = None, dpi: int = 110) -> Path:
    """The figure's title (suptitle), then :func:`write_png`."""
    if title:
        fig.suptitle(title)
    return write_png(fig, path, dpi)


def write_png(fig, path: Path, dpi: int = 110) -> Path:
    """Lay ``fig`` out, write it to ``path`` (PNG) and close it."""
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def tracking_figure(title: str, t_ref: np.ndarray, ref: Mapping[str, np.ndarray],
                    flown: Sequence[tuple[str, np.ndarray, Mapping[str, np.ndarray]]],
                    axes_names: Sequence[str] = ("x", "y", "z", "yaw")):
    """One panel per tracked axis: the reference and each flown trajectory; the y range is
    theirs. ``flown``: (label, t, axis name -> values)."""
    fig, axes = plt.subplots(len(axes_names), 1, figsize=(9, 2.6 * len(axes_names)),
                             sharex=True)
    for ax, name in zip(np.ravel(axes), axes_names):
        lines = [(lab, t, values[name]) for lab, t, values in flown]
        draw(ax, lines, reference=("reference", t_ref, ref[name]))
        set_ylim(ax, [ref[name], *(y for _, _, y in lines)])
        label(ax, f"{name} ({AXIS_UNITS[name]})")
    legend(np.ravel(axes)[0])
    fig.suptitle(title)
    return fig


def effort_figure(title: str, lines: Sequence[tuple[str, np.ndarray, np.ndarray]]):
    """One panel per input of eq. (1)/(2) (Fz, tau_phi, tau_theta, tau_psi), a line per run.
    ``lines``: (label, t, u with the inputs as columns)."""
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    for k, (ax, ylabel) in enumerate(zip(axes, INPUT_LABELS)):
        draw(ax, [(lab, t, u[:, k]) for lab, t, u in lines])
        label(ax, ylabel)
    legend(axes[0])
    fig.suptitle(title)
    return fig


def disturbance_figure(title: str, channels: Sequence[str], t: np.ndarray,
                       d: Mapping[str, np.ndarray],
                       estimates: Sequence[tuple[str, np.ndarray, Mapping[str, np.ndarray]]],
                       ncols: int = 2):
    """One panel per channel: the true d (grey band) and each estimate over it. The y range
    is the true d's and the estimates' robust range: a start-up transient is clipped, with
    a note. ``estimates``: (label, t, channel -> values)."""
    nrows = -(-len(channels) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(4.5 * ncols + 3.5, 2.9 * nrows),
                             sharex=True, squeeze=False)
    for ax, name in zip(axes.ravel(), channels):
        lines = [(lab, te, values[name]) for lab, te, values in estimates]
        unit = CHANNEL_UNITS[name]
        draw(ax, lines, truth=("true d", t, d[name]))
        set_ylim(ax, [d[name]], clip=lines, unit=unit, about=(t, d[name]))
        label(ax, f"d_{name} ({unit})")
    for ax in axes.ravel()[len(channels):]:
        ax.remove()
    legend(axes[0, -1])
    fig.suptitle(title)
    return fig


def plot_run(result: object, out_dir: Path, title: str) -> list[Path]:
    """Write the four figures of an offline run; returns their paths."""
    t, x, r, u = result.t, result.state, result.reference, result.u
    paths = []
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(r[:, R_X], r[:, R_Y], r[:, R_Z], label="reference", **REFERENCE_STYLE)
    ax.plot(x[:, S_X], x[:, S_Y], x[:, S_Z], label="flown", **line_style(0, len(t)))
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.legend()
    paths.append(save(fig, out_dir / "trajectory_3d.png", f"trajectory — {title}"))

    ref = {"x": r[:, R_X], "y": r[:, R_Y], "z": r[:, R_Z], "yaw": r[:, R_YAW]}
    state = {"x": x[:, S_X], "y": x[:, S_Y], "z": x[:, S_Z], "yaw": x[:, S_PSI]}
    fig = tracking_figure(f"tracking — {title}", t, ref, [("flown", t, state)])
    paths.append(save(fig, out_dir / "tracking.png"))

    fig = effort_figure(f"control effort — {title}", [(title, t, u)])
    paths.append(save(fig, out_dir / "control_effort.png"))

    d = {name: result.d[:, k] for k, name in enumerate(AXIS_NAMES)}
    d_hat = {name: result.d_hat[:, k] for k, name in enumerate(AXIS_NAMES)}
    fig = disturbance_figure(f"disturbance and its estimate — {title}", AXIS_NAMES, t, d,
                             [("d_hat", t, d_hat)])
    paths.append(save(fig, out_dir / "disturbance.png"))
    return paths
