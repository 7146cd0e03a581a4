"""The real-time budget of a controller in flight: how long its updates may take.

In a real-time flight the autopilot does not wait for the offboard node: a controller that
answers late leaves the vehicle on a stale setpoint, and one that keeps answering late falls
further behind the state samples it is given. :class:`UpdateBudget` compares each update's
wall time with the control period (the autopilot-time interval since the previous state
sample) and ends the flight, as a :class:`~quadsil.control.plugin.ControllerError`, when

* one update takes longer than ``large_periods`` periods (25: 0.1 s at 250 Hz, a tenth of
  the autopilot's offboard-loss timeout COM_OF_LOSS_T), or
* ``repeat`` of the last ``window`` updates overran one period (10 of 100: a controller
  that is too slow one sample in ten, not one preempted now and then by a busy machine).

Lockstep flights wait for every answer and are not checked (NodeConfig.controller_deadline).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

from quadsil.control.plugin import ControllerError


@dataclass
class UpdateBudget:
    """Counts the updates of one flight that overran the control period (module doc)."""

    name: str  # the controller's, for the message
    large_periods: float = 25.0
    repeat: int = 10
    window: int = 100
    overruns: int = 0  # updates longer than their period, whole flight
    max_ratio: float = 0.0  # the longest update in periods
    _recent: deque = field(default_factory=deque, repr=False)

    def check(self, t_s: float, wall_s: float, period_s: float) -> None:
        """Account one update of ``wall_s`` seconds answering a sample ``period_s`` after
        the previous one; ControllerError when the rule above is broken."""
        ratio = wall_s / period_s if period_s > 0.0 else 0.0
        self.max_ratio = max(self.max_ratio, ratio)
        over = ratio > 1.0
        self.overruns += over
        self._recent.append(over)
        if len(self._recent) > self.window:
            self._recent.popleft()
        ms = f"{wall_s * 1e3:.1f} ms"
        period = f"the {period_s * 1e3:.1f} ms control period"
        if ratio > self.large_periods:
            raise ControllerError(f"controller {self.name} took {ms} for one update at "
                                  f"t = {t_s:.3f} s, over {self.large_periods:g} x {period} "
                                  "(real time)")
        late = sum(self._recent)
        if late >= self.repeat:
            raise ControllerError(f"controller {self.name} overran {period} in {late} of its "
                                  f"last {len(self._recent)} updates (the last took {ms}, at "
                                  f"t = {t_s:.3f} s; real time)")

    def stats(self) -> dict:
        """For the flight's result: overruns and the longest update in periods."""
        return {"overruns": self.overruns, "max_update_periods": round(self.max_ratio, 3)}


__all__ = ["UpdateBudget"]
