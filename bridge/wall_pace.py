"""Holding simulated time to at most N x the wall clock (lockstep pacing).

Used where a lockstep loop must not outrun a real-time factor: the embedded autopilot's ``--pace
N`` (it delays each HIL answer) and the vehicle's ``--pace N`` for PX4 SITL, which paces nothing
itself (:mod:`quadsil.bridge.simulator_link.hil_server`). Waits only, and a loop that fell behind
makes up at most ``CATCH_UP_S`` (a few steps' sleep overshoot and jitter); beyond that the
schedule slides to now, so no stretch of the flight runs faster than N x by more than that
(a slow stretch, a stall or a restarted clock is never followed by a burst). Once the schedule
has slid ``SLIP_WARN_S`` in all, it says once that the machine cannot hold N x.
:meth:`WallPace.achieved` is the factor reached since the first step.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

log = logging.getLogger(__name__)

#: Wall seconds behind schedule a loop may make up by running without waits.
CATCH_UP_S = 0.02
#: Wall seconds the schedule slides in all before the pace counts as not held (and says so).
SLIP_WARN_S = 0.5


class WallPace:
    """``hold(t_usec)`` waits until simulated time ``t_usec`` is due at ``speed`` x real time."""

    def __init__(self, speed: float, wait: Callable[[float], object] = time.sleep) -> None:
        if not speed > 0:
            raise ValueError(f"pace must be positive, got {speed!r}")
        self.speed = float(speed)
        self._wait = wait
        self._origin: tuple[int, float] | None = None  # (simulated us, wall s) of the schedule
        self._first: tuple[int, float] | None = None  # (simulated us, wall s) of the first hold
        self._last: tuple[int, float] | None = None
        self.slipped_s = 0.0  # wall seconds the schedule slid because the loop fell behind

    @property
    def held(self) -> bool:
        """The pace was held: the schedule slid less than ``SLIP_WARN_S`` in all."""
        return self.slipped_s <= SLIP_WARN_S

    def achieved(self) -> float | None:
        """Simulated seconds per wall second since the first step (None before two steps)."""
        if self._first is None or self._last is None or self._last[1] <= self._first[1]:
            return None
        return (self._last[0] - self._first[0]) * 1e-6 / (self._last[1] - self._first[1])

    def hold(self, t_usec: int) -> None:
        now = time.monotonic()
        if self._first is None or t_usec < self._first[0]:
            self._first = (t_usec, now)
        self._last = (t_usec, now)
        o = self._origin
        due = None if o is None else o[1] + (t_usec - o[0]) * 1e-6 / self.speed
        if due is None or t_usec < o[0]:
            self._origin = (t_usec, now)  # start, or a restarted clock
            return
        if now - due > CATCH_UP_S:
            was_held = self.held
            self.slipped_s += now - due
            if was_held and not self.held:
                log.warning("the machine cannot hold %gx real time: slower, with the same "
                            "results (%.3g x so far)", self.speed, self.achieved() or 0.0)
            self._origin = (t_usec, now)  # slide: do not burst
            return
        if due > now:
            self._wait(due - now)
