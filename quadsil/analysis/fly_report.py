"""What ``quadsil fly`` reports beside its run: the SIL vs offline table, the sensors' floor
and the PNG figures (tracking per axis, true d against d_hat)."""

from __future__ import annotations

from pathlib import Path


def comparison_table(sil: dict, offline: dict, paper: dict | None = None,
                     floor: dict | None = None) -> str:
    """SIL vs offline (flight model) per axis, with the paper model's IAE and the sensors'
    floor (:func:`sensor_floor`) beside them."""
    from quadsil.sim.offline_kernel import TRACKED_AXES

    lines = [f"{'axis':<5}{'IAE SIL':>11}{'IAE offline':>13}{'SIL/offline':>13}{'IAE paper':>11}"
             f"{'floor':>9}{'ISE SIL':>10}{'RMS SIL':>10}{'max SIL':>10}"]
    for name in TRACKED_AXES:
        s, o = sil[name], offline[name]
        # a ratio to an offline error that is numerically zero (a held yaw) says nothing
        ratio = f"{s['iae'] / o['iae']:.3g}" if o["iae"] > 1e-3 else "-"
        pp = f"{paper[name]['iae']:.4g}" if paper else "-"
        fl = f"{floor[name]:.3g}" if floor and name in floor else "-"
        lines.append(f"{name:<5}{s['iae']:>11.4g}{o['iae']:>13.4g}{ratio:>13}{pp:>11}"
                     f"{fl:>9}{s['ise']:>10.4g}{s['rms']:>10.4g}{s['max']:>10.4g}")
    return "\n".join(lines)


def sensor_floor(airframe: str, duration_s: float) -> dict[str, float]:
    """The ``floor`` column: per position axis, ``T E|n|`` of the best position estimate the
    vehicle's sensors allow (vehicle/sensors/estimation_floor.py; the sensors `quadsil
    vehicle` flies with). Any estimator's error ``n`` makes IAE(estimate - ref) +
    IAE(truth - ref) at least this, so an axis whose offline IAE is near or below it has a
    SIL/offline ratio set by the sensors' noise and the seed (figures: bench/README.md)."""
    from quadsil.vehicle.flight_vehicle import FlightVehicleConfig, flight_airframe
    from quadsil.vehicle.sensors.estimation_floor import iae_floor_by_axis

    v = FlightVehicleConfig(airframe=flight_airframe(airframe))
    return iae_floor_by_axis(v.imu, v.gps, v.baro, v.home.alt_amsl_m, duration_s)


def write_plots(csv_path: Path, offline, out: Path) -> None:
    """SIL vs offline tracking per axis, and true d vs d_hat (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from quadsil.analysis.truth_analysis import load_timeseries
    from quadsil.model.paper_model import S_PSI, S_X, S_Y, S_Z

    data = load_timeseries(csv_path)
    if data.size < 2:
        return
    data = data[data["phase"] == 2]  # the mission part
    if data.size < 2:
        return
    t = data["t_s"]
    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for ax, name, ss in zip(axes, ("x", "y", "z", "yaw"), (S_X, S_Y, S_Z, S_PSI)):
        col = "psi" if name == "yaw" else name
        ax.plot(t, data[f"ref_{name}"], "k--", lw=1, label="reference")
        ax.plot(t, data[f"state_{col}"], lw=1.3, label="SIL")
        if offline is not None and offline.t is not None:
            ax.plot(offline.t, offline.state[:, ss], lw=1, alpha=0.8, label="offline")
        ax.set_ylabel(f"{name} ({'rad' if name == 'yaw' else 'm'})")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "tracking_sil_vs_offline.png", dpi=110)
    plt.close(fig)
    # The node flies the outer loop only: its x, y, z observers act on the flight; the attitude
    # axes' observers see torques the autopilot's inner loop never applies (not plotted).
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for ax, name in zip(axes, ("x", "y", "z")):
        ax.plot(t, data[f"d_{name}"], "k--", lw=1, label="true d")
        ax.plot(t, data[f"dhat_{name}"], lw=1.2, label="d_hat (NHDO)")
        ax.set_ylabel(f"d, {name} axis")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    fig.tight_layout()
    fig.savefig(out / "disturbance_vs_estimate.png", dpi=110)
    plt.close(fig)
