"""What the offboard node scores: the tracked axes and their tracking errors.

The SIL indices (control/indices.py) are kept per axis of :data:`TRACKED_AXES` on the error
of the estimated state against the reference (model/reference_layout.py R_* slots), the yaw
error wrapped to [-pi, pi); the settling time applies to the axes of :data:`CONSTANT_AXES`,
whose reference holds one value for the whole mission.
"""

from __future__ import annotations

import numpy as np

from quadsil.bridge import frames
from quadsil.model.paper_model import S_PSI, S_X, S_Y, S_Z
from quadsil.model.reference_layout import CONSTANT_AXES as CONSTANT_AXES
from quadsil.model.reference_layout import R_X, R_Y, R_YAW, R_Z
from quadsil.model.reference_layout import TRACKED_AXES as TRACKED_AXES


def tracking_errors(x: np.ndarray, r: np.ndarray) -> tuple[float, float, float, float]:
    """State ``x`` (S_* slots) minus reference ``r`` (R_* slots) per tracked axis (m, m, m,
    rad)."""
    return (
        float(x[S_X] - r[R_X]),
        float(x[S_Y] - r[R_Y]),
        float(x[S_Z] - r[R_Z]),
        frames.wrap_pi(float(x[S_PSI] - r[R_YAW])),
    )
