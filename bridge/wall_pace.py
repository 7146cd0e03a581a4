"""Holding simulated time to at most N x the wall clock (lockstep pacing).

Used where a lockstep loop must not outrun a real-time factor: the embedded autopilot's ``--pace
N`` (it delays each HIL answer) and the vehicle's ``--pace N`` for PX4 SITL, which paces nothing
itself (:mod:`quadsil.bridge.simulator_link.hil_server`). Waits only: a loop that is behind is
never made to burst. More than ``MAX_LAG_S`` behind (a slow stretch, a stall, a restarted clock)
the schedule restarts from now.
"""

from __future__ import annotations

import time
from collections.abc import Callable

#: Wall seconds behind schedule after which the schedule restarts instead of catching up.
MAX_LAG_S = 0.5


class WallPace:
    """``hold(t_usec)`` waits until simulated time ``t_usec`` is due at ``speed`` x real time."""

    def __init__(self, speed: float, wait: Callable[[float], object] = time.sleep) -> None:
        if not speed > 0:
            raise ValueError(f"pace must be positive, got {speed!r}")
        self.speed = float(speed)
        self._wait = wait
        self._origin: tuple[int, float] | None = None  # (simulated us, wall s) of the start

    def hold(self, t_usec: int) -> None:
        now = time.monotonic()
        o = self._origin
        due = None if o is None else o[1] + (t_usec - o[0]) * 1e-6 / self.speed
        if due is None or t_usec < o[0] or now - due > MAX_LAG_S:
            self._origin = (t_usec, now)  # (re)start, or far behind: do not burst
            return
        if due > now:
            self._wait(due - now)
