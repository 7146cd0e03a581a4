"""The tracking errors the SIL indices are kept on (control/indices.py), per tracked axis.

:func:`tracking_errors` gives the estimated state (model/paper_model.py S_* slots) minus the
reference (model/reference_layout.py R_* slots) in the order of
model/reference_layout.py ``TRACKED_AXES`` (x, y, z in m, yaw in rad wrapped to [-pi, pi)).
The offboard node scores its flight with it, the offline flight runner (sim/flight_runner.py)
its own.
"""

from __future__ import annotations

import numpy as np

from quadsil.bridge import frames
from quadsil.model.paper_model import S_PSI, S_X, S_Y, S_Z
from quadsil.model.reference_layout import R_X, R_Y, R_YAW, R_Z


def tracking_errors(x: np.ndarray, r: np.ndarray) -> tuple[float, float, float, float]:
    """State ``x`` (S_* slots) minus reference ``r`` (R_* slots) per tracked axis (m, m, m,
    rad)."""
    return (
        float(x[S_X] - r[R_X]),
        float(x[S_Y] - r[R_Y]),
        float(x[S_Z] - r[R_Z]),
        frames.wrap_pi(float(x[S_PSI] - r[R_YAW])),
    )
