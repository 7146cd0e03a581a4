"""What ``quadsil fly`` reports beside its run: the SIL vs offline table, the sensors' floor
and the PNG figures (tracking per axis, true d against d_hat)."""

from __future__ import annotations

from pathlib import Path

from quadsil.control.number_text import format_ratio, format_table, format_value


def comparison_table(sil: dict, offline: dict, paper: dict | None = None,
                     floor: dict | None = None) -> str:
    """SIL vs offline (flight model) per axis, with the paper model's IAE and the sensors'
    floor (:func:`sensor_floor`) beside them."""
    from quadsil.sim.offline_kernel import TRACKED_AXES

    header = ("axis", "IAE SIL", "IAE offline", "SIL/offline", "IAE paper", "floor", "ISE SIL",
              "RMS SIL", "max SIL")
    rows = []
    for name in TRACKED_AXES:
        s, o = sil[name], offline[name]
        # a ratio to an offline error that is numerically zero (a held yaw) says nothing
        ratio = format_ratio(s["iae"] / o["iae"]) if o["iae"] > 1e-3 else "-"
        pp = format_value(paper[name]["iae"]) if paper else "-"
        fl = format_value(floor.get(name)) if floor else "-"
        rows.append((name, format_value(s["iae"]), format_value(o["iae"]), ratio, pp, fl,
                     format_value(s["ise"]), format_value(s["rms"]), format_value(s["max"])))
    return format_table(header, rows)


def sensor_floor_sigmas(airframe: str) -> dict[str, float]:
    """Per position axis, the standard deviation (m) of the best position estimate the
    vehicle's sensors allow (vehicle/sensors/estimation_floor.py ``position_floor_by_axis``;
    the sensors `quadsil vehicle` flies ``airframe`` with): what :func:`sensor_floor` scales,
    and the costly part of it."""
    from quadsil.vehicle.flight_vehicle import FlightVehicleConfig, flight_airframe
    from quadsil.vehicle.sensors.estimation_floor import position_floor_by_axis

    v = FlightVehicleConfig(airframe=flight_airframe(airframe))
    return position_floor_by_axis(v.imu, v.gps, v.baro, v.home.alt_amsl_m)


def sensor_floor(airframe: str, duration_s: float,
                 sigmas: dict[str, float] | None = None) -> dict[str, float]:
    """The ``floor`` column: per position axis, ``T E|n|`` of the best position estimate the
    vehicle's sensors allow (:func:`sensor_floor_sigmas`, or ``sigmas`` when computed
    already). Any estimator's error ``n`` makes IAE(estimate - ref) + IAE(truth - ref) at
    least this, so an axis whose offline IAE is near or below it has a SIL/offline ratio set
    by the sensors' noise and the seed (figures: bench/README.md)."""
    from quadsil.vehicle.sensors.estimation_floor import iae_floors

    return iae_floors(sigmas if sigmas is not None else sensor_floor_sigmas(airframe),
                      duration_s)


def run_title(run_dir: Path) -> str:
    """``<controller> on <airframe>, <mission>`` from the run's manifest (``quadsil fly``)."""
    import json

    try:
        c = json.loads((run_dir / "manifest.json").read_text())["config"]
        return f"{c['controller']} on {c['airframe']}, {c['mission']}"
    except (OSError, ValueError, KeyError, TypeError):
        return run_dir.name


def mission_rows(csv_path: Path):
    """The mission part of the node's time series (None: fewer than two rows)."""
    from quadsil.analysis.truth_analysis import MISSION_PHASE, load_timeseries

    data = load_timeseries(csv_path)
    if data.size < 2:
        return None
    data = data[data["phase"] == MISSION_PHASE]
    return data if data.size >= 2 else None


def tracking_plot(data, offline, out: Path, title: str) -> Path:
    """SIL (``data``: :func:`mission_rows`) vs offline tracking per axis (PNG); its path."""
    from quadsil.model.paper_model import S_PSI, S_X, S_Y, S_Z
    from quadsil.runtime.plots import save, tracking_figure

    t = data["t_s"]
    names = ("x", "y", "z", "yaw")
    ref = {n: data[f"ref_{n}"] for n in names}
    flown = [("SIL", t, {n: data[f"state_{'psi' if n == 'yaw' else n}"] for n in names})]
    if offline is not None and offline.t is not None:
        flown.append(("offline", offline.t,
                      {n: offline.state[:, s] for n, s in zip(names, (S_X, S_Y, S_Z, S_PSI))}))
    fig = tracking_figure(f"tracking, SIL vs offline — {title}", t, ref, flown)
    return save(fig, out / "tracking_sil_vs_offline.png")


def disturbance_plot(data, out: Path, title: str) -> Path:
    """True d against the node's d_hat (``data``: :func:`mission_rows`) (PNG); its path."""
    from quadsil.runtime.plots import disturbance_figure, save

    # The node flies the outer loop only: its x, y, z observers act on the flight; the attitude
    # axes' observers see torques the autopilot's inner loop never applies (not plotted).
    t = data["t_s"]
    channels = ("x", "y", "z")
    fig = disturbance_figure(f"disturbance and the node's estimate — {title}", channels, t,
                             {n: data[f"d_{n}"] for n in channels},
                             [("d_hat", t, {n: data[f"dhat_{n}"] for n in channels})],
                             ncols=1)
    return save(fig, out / "disturbance_vs_estimate.png")
