"""A ``quadsil fly`` run against the vehicle's own truth: where the vehicle really was, and
how good the estimate the offboard node flew on was.

The node's indices are computed on the autopilot's estimate; the vehicle logs its true state
every step (``vehicle/steps_*.npz``). Both are ENU in the paper's frame, but the estimate's
origin is the EKF's first GPS fix, so the truth is aligned on the mean of estimate - truth
over the mission and the figures measure the part of the error that varies.

Per axis (x, y, z), over the mission phase: ``iae_estimate`` (the node's IAE recomputed),
``iae_truth`` (on the aligned truth), ``pos_error_rms_m`` and ``vel_error_rms_m_s``
(estimate - truth), and ``kinematic_mismatch_rms_m_s``: the estimate's velocity against the
derivative of its own position, averaged over 1 s (autopilot/flight/estimator.py,
QS_EKF_KIN_OUT).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from quadsil.bridge.offboard.offboard_node import Phase

AXES = ("x", "y", "z")
MISSION_PHASE = int(Phase.MISSION)  # the node's phase column during the mission
#: The vehicle log's truth columns per axis: ENU position and velocity.
_TRUTH = {"x": ("px", "vx"), "y": ("py", "vy"), "z": ("pz", "vz")}
MISMATCH_AVERAGE_S = 1.0


def load_truth(vehicle_dir: Path) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """The vehicle's logged steps: (time_usec, {column: values})."""
    chunks = sorted(vehicle_dir.glob("steps_*.npz"))
    if not chunks:
        raise FileNotFoundError(f"{vehicle_dir}: no steps_*.npz (the vehicle's log)")
    with np.load(chunks[0]) as first:
        columns = [str(c) for c in first["columns"]]
    data = np.concatenate([np.load(c)["data"] for c in chunks])
    cols = {name: data[:, i] for i, name in enumerate(columns)}
    return cols["time_usec"], cols


def load_timeseries(path: Path) -> np.ndarray:
    """The node's ``timeseries.csv`` as a structured array (one float64 field per column;
    one row: 0-d). Every column is a number, so numpy's C reader (``loadtxt``) reads it;
    ``genfromtxt`` would guess each column's type from its text."""
    with open(path, encoding="utf-8") as fh:
        names = fh.readline().strip().split(",")
        values = np.loadtxt(fh, delimiter=",", ndmin=2)
    if values.shape[0] == 0:
        values = values.reshape(0, len(names))
    data = np.rec.fromarrays(values.T, names=names).view(np.ndarray)
    return data[0] if data.shape[0] == 1 else data


def analyse(run_dir: Path) -> dict[str, dict[str, float]]:
    """The figures of the module doc, per axis, for one ``quadsil fly`` run directory."""
    ts = load_timeseries(run_dir / "timeseries.csv")
    m = ts[ts["phase"] == MISSION_PHASE]
    if len(m) < 2:
        raise ValueError(f"{run_dir}: fewer than two mission samples in timeseries.csv")
    t_usec, truth = load_truth(run_dir / "vehicle")
    t_s = np.asarray(m["t_s"], dtype=float)
    dt = np.diff(t_s, prepend=t_s[0])
    at = np.asarray(m["time_usec"], dtype=float)
    n_avg = max(1, int(round(MISMATCH_AVERAGE_S / float(np.median(np.diff(t_s))))))
    out: dict[str, dict[str, float]] = {}
    for a in AXES:
        p_col, v_col = _TRUTH[a]
        p_true = np.interp(at, t_usec, truth[p_col])
        v_true = np.interp(at, t_usec, truth[v_col])
        p_est = np.asarray(m[f"state_{a}"], dtype=float)
        v_est = np.asarray(m[f"state_{a}dot"], dtype=float)
        ref = np.asarray(m[f"ref_{a}"], dtype=float)
        p_true = p_true + float(np.mean(p_est - p_true))  # aligned (module doc)
        mismatch = v_est - np.gradient(p_est, t_s)
        averaged = np.convolve(mismatch, np.ones(n_avg) / n_avg, mode="valid")
        out[a] = {
            "iae_estimate": float(np.sum(np.abs(ref - p_est) * dt)),
            "iae_truth": float(np.sum(np.abs(ref - p_true) * dt)),
            "pos_error_rms_m": float(np.sqrt(np.mean((p_est - p_true) ** 2))),
            "vel_error_rms_m_s": float(np.sqrt(np.mean((v_est - v_true) ** 2))),
            "kinematic_mismatch_rms_m_s": float(np.sqrt(np.mean(averaged**2))),
        }
    return out
