"""Options shared by every control law, packed for the kernels (``O_*`` slots).

* reading: 0 = paper (no reference derivatives fed forward, x/y by virtual inputs),
  1 = physical (see model/paper_model.py);
* feedforward: feed the reference's velocity and acceleration (and the desired angles'
  filtered rates) forward;
* tilt_max_rad: limit of the commanded tilt from vertical (errata: clip the tilt);
* thrust_min_n / thrust_max_n: limits of the commanded collective thrust;
* angle_filter_rad_s: natural frequency of the second-order filter that gives the desired
  roll/pitch angles consistent rates and accelerations (used with feedforward);
* acc_h_max_m_s2: limit of the commanded horizontal thrust acceleration |Fz (Fx, Fy)| / m
  (direction kept; infinite by default = no limit, the paper's behaviour). With a tilt
  limit and a finite thrust_max_n it gives the vertical axis the thrust the horizontal
  request does not use (altitude priority), and it makes the vehicle's horizontal
  acceleration obey the bound of quadsil/analysis/lower_bound.py (g tan tilt_max).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

O_READING, O_FEEDFORWARD, O_TILT_MAX, O_THRUST_MIN, O_THRUST_MAX, O_ANGLE_FILTER = range(6)
O_ACC_H_MAX = 6
N_OPTIONS = 8


@dataclass(frozen=True)
class ControlOptions:
    reading: int = 0
    feedforward: bool = False
    tilt_max_rad: float = math.radians(89.0)
    thrust_min_n: float = -math.inf
    thrust_max_n: float = math.inf
    angle_filter_rad_s: float = 40.0
    acc_h_max_m_s2: float = math.inf

    def to_array(self) -> np.ndarray:
        o = np.zeros(N_OPTIONS)
        o[O_READING] = self.reading
        o[O_FEEDFORWARD] = 1.0 if self.feedforward else 0.0
        o[O_TILT_MAX] = self.tilt_max_rad
        o[O_THRUST_MIN] = self.thrust_min_n
        o[O_THRUST_MAX] = self.thrust_max_n
        o[O_ANGLE_FILTER] = self.angle_filter_rad_s
        o[O_ACC_H_MAX] = self.acc_h_max_m_s2
        return o
