"""What a user reads: every figure the commands write has a title, axis labels with units,
lines that differ in (colour, line style) and a y range set by the flight, not by an
estimate's start-up spike; printed numbers have 4 significant figures and tables line up.

The figure functions are called on small synthetic runs (no flight); each figure is kept for
inspection where it would be written.
"""

from __future__ import annotations

import math
import re
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")
import matplotlib.colors as mcolors  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from quadsil.control.number_text import format_ratio, format_table, format_value  # noqa: E402
from quadsil.runtime import plots  # noqa: E402

UNIT = re.compile(r"\((m|s|rad|N|N m|m/s²|rad/s²|m s|rad s)\)")
CATEGORIES = {"controller"}  # axes of names, not of a quantity
T = np.linspace(0.0, 10.0, 201)
SPIKE = 40.0  # m/s^2: the estimate's start-up transient, 400x the true d


@pytest.fixture
def figures(monkeypatch):
    """The figures the code under test saves, kept instead of written (layout and PNG cost
    a second each; test_cli_sim and the commands' tests write them)."""
    kept = []

    def keep(fig, path, dpi=110):
        kept.append(fig)
        return path

    monkeypatch.setattr(plots, "write_png", keep)
    yield kept
    for fig in kept:
        plots.plt.close(fig)


def check_figure(fig) -> None:
    """A title per panel or for the figure, units on both axes (and z of a 3-D panel),
    legend-labelled lines that differ in (colour, line style)."""
    suptitle = fig._suptitle.get_text() if fig._suptitle else ""
    for ax in fig.axes:
        assert ax.get_title() or suptitle, "a panel without a title"
        labels = [ax.get_xlabel(), ax.get_ylabel()]
        if hasattr(ax, "get_zlabel"):
            labels.append(ax.get_zlabel())
        for text in labels:
            assert text and (UNIT.search(text) or text in CATEGORIES), (suptitle, labels)
        lines = [ln for ln in ax.get_lines() if not ln.get_label().startswith("_")]
        pairs = [(mcolors.to_hex(ln.get_color()), ln.get_linestyle()) for ln in lines]
        assert len(set(pairs)) == len(pairs), (suptitle, ax.get_ylabel(), pairs)


def fake_run(k: float = 0.0, spike: bool = True) -> SimpleNamespace:
    """A 10 s circle-like run: state, reference, inputs, true d and an estimate whose z
    channel starts with a spike."""
    from quadsil.model.paper_model import S_PSI, S_X, S_Y, S_Z
    from quadsil.model.reference_layout import R_X, R_Y, R_YAW, R_Z

    n = len(T)
    ref, state = np.zeros((n, 12)), np.zeros((n, 12))
    ref[:, R_X], ref[:, R_Y], ref[:, R_Z] = np.cos(0.5 * T), np.sin(0.5 * T), 1.0
    ref[:, R_YAW] = 0.0
    state[:, S_X] = ref[:, R_X] * (1 - np.exp(-2 * T)) + 0.01 * k
    state[:, S_Y] = ref[:, R_Y] + 0.02 * k
    state[:, S_Z] = 1.0 - np.exp(-3 * T)
    state[:, S_PSI] = 1e-3 * np.sin(T)
    d = np.tile(0.1 * np.sin(2 * T)[:, None], (1, 6))
    d_hat = d + 0.01 * np.cos(3 * T + k)[:, None]
    if spike:
        d_hat[:4, 0] = SPIKE  # channel 0 is z (AXIS_NAMES)
    u = np.column_stack([0.6 + 0.1 * np.sin(T), 0.01 * np.sin(T), 0.01 * np.cos(T),
                         1e-4 * np.sin(T), np.zeros(n), np.zeros(n)])
    return SimpleNamespace(t=T, state=state, y=state, reference=ref, u=u, d=d, d_hat=d_hat,
                           status="completed")


def panel(fig, ylabel: str):
    return next(ax for ax in fig.axes if ax.get_ylabel() == ylabel)


def test_offline_run_figures(tmp_path, figures):
    """quadsil sim --plot: four figures; the z channel's range is the true d's, the spike is
    clipped with a note naming it, the tracking z panel's range is the trajectory's."""
    run = fake_run()
    run.d[:, 3] = 0.0  # psi: no disturbance, an estimate of rounding noise with a "spike"
    run.d_hat[:, 3] = 1e-16 * np.sin(7 * T)
    run.d_hat[:4, 3] = 1e-14
    paths = plots.plot_run(run, tmp_path, "RFBL / circle")
    assert [p.name for p in paths] == ["trajectory_3d.png", "tracking.png",
                                       "control_effort.png", "disturbance.png"]
    for fig in figures:
        check_figure(fig)
    lo, hi = panel(figures[3], "d_z (m/s²)").get_ylim()
    assert -0.2 < lo < -0.1 and 0.1 < hi < 0.2, (lo, hi)  # 0.1 sin 2t, not the 40 spike
    notes = [t.get_text() for t in panel(figures[3], "d_z (m/s²)").texts]
    assert notes == ["d_hat clipped: peak 40.00 m/s² at t = 0.00 s"], notes
    assert not panel(figures[3], "d_psi (rad/s²)").texts  # rounding noise is not clipped
    lo, hi = panel(figures[1], "z (m)").get_ylim()
    assert -0.15 < lo < 0.0 and 1.0 < hi < 1.15, (lo, hi)


def test_fly_figures(tmp_path, figures):
    """quadsil fly's figures from its timeseries.csv: titled with the run, SIL and offline
    distinguishable, the z channel not squashed by d_hat's start-up spike."""
    from quadsil.analysis.fly_report import (
        disturbance_plot,
        mission_rows,
        run_title,
        tracking_plot,
    )
    from quadsil.model.paper_model import S_PSI, S_X, S_Y, S_Z
    from quadsil.model.reference_layout import R_X, R_Y, R_YAW, R_Z

    run = fake_run()
    cols = {"t_s": T, "phase": np.full(len(T), 2)}
    for name, s, r in (("x", S_X, R_X), ("y", S_Y, R_Y), ("z", S_Z, R_Z), ("yaw", S_PSI, R_YAW)):
        cols[f"ref_{name}"] = run.reference[:, r]
        cols[f"state_{'psi' if name == 'yaw' else name}"] = run.state[:, s]
    for k, name in enumerate(("z", "phi", "theta", "psi", "x", "y")):
        cols[f"d_{name}"], cols[f"dhat_{name}"] = run.d[:, k], run.d_hat[:, k]
    csv = tmp_path / "timeseries.csv"
    np.savetxt(csv, np.column_stack(list(cols.values())), delimiter=",",
               header=",".join(cols), comments="")
    (tmp_path / "manifest.json").write_text(
        '{"config": {"controller": "rfbl", "airframe": "iris", "mission": "circle"}}')
    rows, title = mission_rows(csv), run_title(tmp_path)  # what quadsil fly draws, in order
    paths = [tracking_plot(rows, fake_run(1.0), tmp_path, title),
             disturbance_plot(rows, tmp_path, title)]
    assert [p.name for p in paths] == ["tracking_sil_vs_offline.png",
                                       "disturbance_vs_estimate.png"]
    for fig in figures:
        check_figure(fig)
        assert "rfbl on iris, circle" in fig._suptitle.get_text()
    lo, hi = panel(figures[1], "d_z (m/s²)").get_ylim()
    assert hi < 0.2 and lo > -0.2, (lo, hi)
    lo, hi = panel(figures[0], "z (m)").get_ylim()
    assert -0.15 < lo < 0.0 and 1.0 < hi < 1.15, (lo, hi)


def test_paper_compare_and_montecarlo_figures(tmp_path, figures, monkeypatch):
    """quadsil paper (one mission), compare (two controllers with / without the observer)
    and montecarlo (box plots) figures."""
    from quadsil.analysis import comparison_report, paper_report
    from quadsil.control.laws import ControllerKind
    from quadsil.runtime.montecarlo import plot_distributions
    from quadsil.sim.campaign import CampaignController
    from quadsil.sim.offline_kernel import TRACKED_AXES

    monkeypatch.setattr(paper_report, "MISSIONS", ("circle",))
    results = {("paper", c, "circle"): fake_run(k) for k, c in
               enumerate(paper_report.PAPER_CONTROLLERS)}
    paper_report.write_figures(results, tmp_path / "paper")
    controllers = [CampaignController("rfbl", kind=ControllerKind.RFBL),
                   CampaignController("ismc", kind=ControllerKind.ISMC)]
    flights = {("circle", "steps", c.label, obs): fake_run(k + (obs == "without"), spike=False)
               for k, c in enumerate(controllers) for obs in ("with", "without")}
    comparison_report.write_figures(controllers, flights, ["circle"], ["steps"],
                                    tmp_path / "compare")
    rows = [{"controller": c, "status": "completed",
             **{f"{a}_iae": str(0.1 * (k + 1) + 0.01 * j) for a in TRACKED_AXES}}
            for k, c in enumerate(("ismc", "rfbl")) for j in range(4)]
    plot_distributions(rows, tmp_path / "distributions.png")
    assert len(figures) == 5  # tracking, control, disturbance; compare; distributions
    for fig in figures:
        check_figure(fig)
    d_z = panel(figures[2], "d_z (m/s²)")
    assert d_z.get_ylim()[1] < 0.2 and len(d_z.get_lines()) == 3  # d, NHDO, FTDO
    assert all("clipped" in t.get_text() for t in d_z.texts) and d_z.texts


def test_numbers_have_four_significant_figures_and_tables_line_up():
    """One formatting for every printed number (no float repr), and tables whose columns
    line up whatever the width of their numbers."""
    from quadsil.analysis.fly_report import comparison_table
    from quadsil.missions.scripts.zenoh_circles import outcome_line
    from quadsil.missions.scripts.zenoh_common import outcome_lines
    from quadsil.runtime.montecarlo import format_summary

    assert [format_value(v) for v in (0.1 + 0.2, 3.7, 1e-9, 12345.6, None, math.nan)] == [
        "0.3000", "3.700", "1.000e-09", "1.235e+04", "-", "never"]
    assert [format_ratio(v) for v in (1.0, 0.99812, None)] == ["1.000", "0.998", "-"]
    assert format_table(("a", "b"), [("long name", "1"), ("x", "1.235e+04")]).splitlines() == [
        "a                  b", "long name          1", "x          1.235e+04"]
    final = {"state": "completed", "t": 20.000000000000004, "real_time_factor": 4.8000000001,
             "indices": {"x": {"iae": 0.30000000000000004, "ise": 1e-17}}}
    printed = [*outcome_lines("circle", final), outcome_line("v0", final)]
    assert printed == ["circle: completed at t = 20.00 s", "  x: IAE 0.3000  ISE 1.000e-17",
                       "v0: completed at t = 20.00 s (4.800x real time), IAE x 0.3000"]
    axes = {"x": {"iae": 0.30000000000000004, "ise": 12345.6, "rms": 1e-9, "max": 2.0},
            "y": {"iae": 1.5, "ise": 0.1, "rms": 0.2, "max": 0.3},
            "z": {"iae": 1e-5, "ise": 1.0, "rms": 1.0, "max": 1.0},
            "yaw": {"iae": 0.5, "ise": 0.1, "rms": 0.1, "max": 0.1}}
    tables = [comparison_table(axes, axes, axes, {"x": 0.18, "y": 0.18}),
              format_summary({"rfbl": {"failure_rate": 0.0, "axes": {
                  "x": {"iae": {"median": 0.1 + 0.2, "p95": 12345.6, "worst": 1e-9}}}}})]
    for text in tables:
        lines = text.splitlines()
        assert len({len(line) for line in lines}) == 1, text  # one width: columns line up
        assert "0.30000000000000004" not in text and "0.3000" in text, text
