"""PNG figures of a run: 3-D trajectory, per-axis tracking, control effort, disturbance
versus estimate. Headless (Agg backend)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from quadsil.model.paper_model import AXIS_NAMES, S_PSI, S_X, S_Y, S_Z  # noqa: E402
from quadsil.model.reference_layout import (
    R_X,
    R_Y,
    R_YAW,
    R_Z,
)


def _save(fig: plt.Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_run(result: object, out_dir: Path, title: str) -> list[Path]:
    """Write the four figures of an offline run; returns their paths."""
    t, x, r, u = result.t, result.state, result.reference, result.u
    paths = []
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(r[:, R_X], r[:, R_Y], r[:, R_Z], "k--", lw=1, label="reference")
    ax.plot(x[:, S_X], x[:, S_Y], x[:, S_Z], lw=1.5, label="flown")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(title)
    ax.legend()
    paths.append(_save(fig, out_dir / "trajectory_3d.png"))

    fig, axes = plt.subplots(4, 1, figsize=(8, 9), sharex=True)
    for axis, (label, s, rr) in zip(
        axes,
        (("x (m)", S_X, R_X), ("y (m)", S_Y, R_Y), ("z (m)", S_Z, R_Z),
         ("yaw (rad)", S_PSI, R_YAW)),
    ):
        axis.plot(t, r[:, rr], "k--", lw=1, label="reference")
        axis.plot(t, x[:, s], lw=1.2, label="flown")
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].legend()
    axes[0].set_title(title)
    axes[-1].set_xlabel("t (s)")
    paths.append(_save(fig, out_dir / "tracking.png"))

    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    for k, (axis, label) in enumerate(
        zip(axes, ("Fz (N)", "tau_phi (N m)", "tau_theta (N m)", "tau_psi (N m)"))
    ):
        axis.plot(t, u[:, k], lw=1)
        axis.set_ylabel(label)
        axis.grid(alpha=0.3)
    axes[0].set_title(f"control effort — {title}")
    axes[-1].set_xlabel("t (s)")
    paths.append(_save(fig, out_dir / "control_effort.png"))

    fig, axes = plt.subplots(3, 2, figsize=(10, 7), sharex=True)
    for k, axis in enumerate(np.ravel(axes)):
        axis.plot(t, result.d[:, k], "k--", lw=1, label="d (true)")
        axis.plot(t, result.d_hat[:, k], lw=1.2, label="d_hat")
        axis.set_ylabel(AXIS_NAMES[k])
        axis.grid(alpha=0.3)
    np.ravel(axes)[0].legend()
    fig.suptitle(f"disturbance and estimate — {title}")
    paths.append(_save(fig, out_dir / "disturbance.png"))
    return paths
