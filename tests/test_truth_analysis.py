"""quadsil/analysis/truth_analysis.py on a synthetic run directory whose figures are known
exactly: the vehicle's truth is a sine per axis, the logged estimate is the truth moved by a
constant (the EKF origin's offset), and the reference is the truth plus a known error."""

from __future__ import annotations

import numpy as np
import pytest

from quadsil.analysis.truth_analysis import (
    AXES,
    analyse,
)

DT = 0.004
T_END = 10.0
OFFSET = {"x": 0.03, "y": -0.02, "z": 0.005}  # m, estimate - truth (EKF origin)
REF_ERROR = {"x": 0.01, "y": -0.004, "z": 0.002}  # m, ref - truth
VEL_BIAS = {"x": 0.005, "y": 0.0, "z": -0.002}  # m/s, estimate's velocity - truth's


def _run_dir(tmp_path):
    t = np.arange(0.0, T_END, DT)
    usec = (np.round(t * 1e6) + 20_000_000).astype(np.int64)
    truth = {a: (np.sin(0.5 * t + k), 0.5 * np.cos(0.5 * t + k)) for k, a in enumerate(AXES)}
    cols = {"t_s": t, "time_usec": usec, "phase": np.full(len(t), 2)}
    for a in AXES:
        p, v = truth[a]
        cols[f"ref_{a}"] = p + REF_ERROR[a] + OFFSET[a]
        cols[f"state_{a}"] = p + OFFSET[a]
        cols[f"state_{a}dot"] = v + VEL_BIAS[a]
    landing = {k: v[-5:] for k, v in cols.items()}  # rows after the mission: left out
    landing["phase"] = np.full(5, 3)
    landing["ref_x"] = landing["ref_x"] + 100.0
    names = list(cols)
    rows = np.concatenate([np.stack([cols[n] for n in names], 1),
                           np.stack([landing[n] for n in names], 1)])  # fmt: skip
    np.savetxt(tmp_path / "timeseries.csv", rows, delimiter=",", header=",".join(names),
               comments="", fmt="%.10g")  # fmt: skip
    (tmp_path / "vehicle").mkdir()
    # the vehicle steps at its own times: every other sample, from before the mission
    tv = np.arange(-1.0, T_END + 1.0, 2 * DT)
    step_cols = ["time_usec", "px", "py", "pz", "vx", "vy", "vz"]
    data = [np.round(tv * 1e6) + 20_000_000]
    data += [np.sin(0.5 * tv + k) for k in range(3)]
    data += [0.5 * np.cos(0.5 * tv + k) for k in range(3)]
    half = len(tv) // 2
    block = np.stack(data, 1)
    for i, part in enumerate((block[:half], block[half:])):
        np.savez(tmp_path / "vehicle" / f"steps_{i:05d}.npz", data=part,
                 columns=np.array(step_cols))  # fmt: skip
    return tmp_path


def test_figures_of_a_known_run(tmp_path):
    f = analyse(_run_dir(tmp_path))
    duration = T_END - DT  # the first sample's dt is 0
    for a in AXES:
        x = f[a]
        # both on the mission rows only; the truth aligned on the origin's offset
        assert x["iae_estimate"] == pytest.approx(abs(REF_ERROR[a]) * duration, rel=1e-6)
        assert x["iae_truth"] == pytest.approx(abs(REF_ERROR[a]) * duration, rel=1e-3)
        assert x["pos_error_rms_m"] < 1e-5  # only the interpolation of the 2-step truth
        assert x["vel_error_rms_m_s"] == pytest.approx(abs(VEL_BIAS[a]), abs=2e-5)
        assert x["kinematic_mismatch_rms_m_s"] == pytest.approx(abs(VEL_BIAS[a]), abs=2e-5)


def test_a_run_without_the_vehicle_log_is_a_clear_error(tmp_path):
    d = _run_dir(tmp_path)
    for c in (d / "vehicle").glob("*.npz"):
        c.unlink()
    with pytest.raises(FileNotFoundError, match="steps_"):
        analyse(d)
