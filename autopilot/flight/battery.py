"""Battery model for the embedded autopilot: state of charge, open-circuit voltage and sag.

State of charge falls with the drawn current (coulomb counting against BAT1_CAPACITY); the
current follows the motor commands (idle draw plus a term growing with the square of the mean
command, i.e. with rotor power for thrust ~ command^2 rotors); the terminal voltage is the
open-circuit voltage of a LiPo cell at that charge (a piecewise-linear discharge curve between
BAT1_V_EMPTY and BAT1_V_CHARGED with the usual knee below 10 %) times BAT1_N_CELLS minus the
sag I * BAT1_R_INTERNAL per cell. As in PX4's SITL battery simulator
(src/modules/simulation/battery_simulator), SIM_BAT_DRAIN > 0 replaces the current-based drain
by a linear one (full to empty in that many seconds while armed) that stops at
SIM_BAT_MIN_PCT — handy for exercising low-battery failsafes.
"""

from __future__ import annotations

from bisect import bisect_left
from dataclasses import dataclass

# (state of charge, fraction of the V_EMPTY..V_CHARGED span): a LiPo discharge shape.
_OCV_CURVE = (
    (0.0, -0.15),
    (0.05, 0.0),
    (0.1, 0.15),
    (0.3, 0.4),
    (0.7, 0.7),
    (0.9, 0.88),
    (1.0, 1.0),
)


@dataclass
class BatteryParams:
    n_cells: int = 4  # BAT1_N_CELLS (iris: 4S)
    v_charged: float = 4.05  # BAT1_V_CHARGED (V per cell)
    v_empty: float = 3.5  # BAT1_V_EMPTY
    capacity_mah: float = 5000.0  # BAT1_CAPACITY
    r_internal_ohm: float = 0.005  # BAT1_R_INTERNAL (per cell)
    idle_current_a: float = 0.5
    max_current_a: float = 30.0  # at all motors full, command^2 scaling
    drain_s: float = 0.0  # SIM_BAT_DRAIN (0 = current-based)
    min_pct: float = 0.0  # SIM_BAT_MIN_PCT


_OCV_SOC = tuple(s for s, _f in _OCV_CURVE)


def _ocv_fraction(soc: float) -> float:
    """The curve's value at ``soc``, linear between its points (the segment found by
    bisection: the first point at or above ``soc`` ends it)."""
    pts = _OCV_CURVE
    if soc <= pts[0][0]:
        return pts[0][1]
    k = bisect_left(_OCV_SOC, soc)
    if k == 0 or k >= len(pts):  # above the curve (or NaN)
        return pts[-1][1]
    (s0, f0), (s1, f1) = pts[k - 1], pts[k]
    return f0 + (f1 - f0) * (soc - s0) / (s1 - s0)


class Battery:
    def __init__(self, params: BatteryParams | None = None) -> None:
        self.params = params or BatteryParams()
        self.soc = 1.0
        self.current_a = 0.0
        self.voltage_v = self._voltage(0.0)
        self.consumed_mah = 0.0

    def _voltage(self, current: float) -> float:
        p = self.params
        cell = p.v_empty + (p.v_charged - p.v_empty) * _ocv_fraction(self.soc)
        return max(0.0, p.n_cells * (cell - current * p.r_internal_ohm))

    def update(self, dt: float, motors: tuple[float, ...], armed: bool) -> None:
        p = self.params
        if armed:
            m = sum(u * u for u in motors) / max(1, len(motors))
            self.current_a = p.idle_current_a + p.max_current_a * m
        else:
            self.current_a = 0.1
        used_mah = self.current_a * dt / 3.6
        self.consumed_mah += used_mah
        if p.drain_s > 0.0:
            if armed:
                self.soc = max(p.min_pct / 100.0, self.soc - dt / p.drain_s)
        elif p.capacity_mah > 0:
            self.soc = max(0.0, self.soc - used_mah / p.capacity_mah)
        self.voltage_v = self._voltage(self.current_a)

    @property
    def remaining_pct(self) -> int:
        return int(round(100.0 * self.soc))
