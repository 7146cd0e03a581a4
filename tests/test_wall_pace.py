"""bridge/wall_pace.py: lockstep held to N x real time, without bursts (the embedded
autopilot's --pace and the vehicle's --pace for PX4 SITL)."""

import pytest

from quadsil.bridge import wall_pace
from quadsil.bridge.wall_pace import WallPace


class _Clock:
    """time.monotonic replaced by a clock the waits advance (no real sleeping)."""

    def __init__(self) -> None:
        self.now = 100.0
        self.waits: list[float] = []

    def monotonic(self) -> float:
        return self.now

    def wait(self, s: float) -> None:
        self.waits.append(s)
        self.now += s


@pytest.fixture
def clock(monkeypatch) -> _Clock:
    c = _Clock()
    monkeypatch.setattr(wall_pace.time, "monotonic", c.monotonic)
    return c


def test_steps_wait_until_due_at_the_pace(clock):
    pace = WallPace(2.0, clock.wait)
    for k in range(5):
        pace.hold(k * 4000)  # 4 ms steps at 2x: 2 ms each, the instant ones included
    assert clock.waits == pytest.approx([0.002] * 4)
    assert clock.now == pytest.approx(100.008)


def test_a_loop_behind_never_bursts_and_far_behind_restarts(clock):
    pace = WallPace(1.0, clock.wait)
    pace.hold(0)
    clock.now += 0.2  # 200 ms of work for 4 ms of simulated time: behind, no wait
    pace.hold(4000)
    assert clock.waits == []
    clock.now += 1.0  # far behind: the schedule restarts at this step
    pace.hold(8000)
    pace.hold(12000)
    assert clock.waits == pytest.approx([0.004])
    pace.hold(0)  # simulated time went back (a restarted vehicle): restart, no wait
    assert clock.waits == pytest.approx([0.004])


def test_after_a_stall_no_stretch_runs_faster_than_the_pace(clock):
    pace = WallPace(5.0, clock.wait)
    for k in range(100):
        pace.hold(k * 4000)
    clock.now += 0.3  # a stall of 0.3 s (another process had the core)
    start = clock.now
    for k in range(100, 600):  # the next 2 s of simulated time, each step instant
        pace.hold(k * 4000)
    # at 5x, 2 s take 0.4 s of wall time, less at most the lag a loop may make up
    assert clock.now - start >= 2.0 / 5.0 - wall_pace.CATCH_UP_S - 1e-9
    assert pace.slipped_s == pytest.approx(0.3, abs=0.001) and pace.held


def test_a_lag_of_a_few_steps_is_made_up_so_the_mean_pace_holds(clock):
    pace = WallPace(4.0, clock.wait)
    for k in range(1000):  # every step's wait overshoots by 0.1 ms, as sleep does
        pace.hold(k * 4000)
        clock.now += 0.0001
    assert pace.slipped_s == 0.0
    assert pace.achieved() == pytest.approx(4.0, rel=0.01)


def test_pace_must_be_positive():
    with pytest.raises(ValueError, match="positive"):
        WallPace(0.0)


def test_a_machine_that_cannot_hold_the_pace_says_so_once_and_reports_the_factor(
    clock, caplog
):
    pace = WallPace(5.0, clock.wait)
    assert pace.achieved() is None
    for k in range(2000):  # 4 ms of simulated time cost 8 ms of wall time: 0.5x, not 5x
        pace.hold(k * 4000)
        clock.now += 0.008
    said = [r for r in caplog.records if "cannot hold 5x" in r.getMessage()]
    assert len(said) == 1, [r.getMessage() for r in caplog.records]
    assert not pace.held and clock.waits == []
    assert pace.achieved() == pytest.approx(0.5, rel=1e-3)


def test_a_machine_that_holds_the_pace_reports_it(clock, caplog):
    pace = WallPace(2.0, clock.wait)
    for k in range(500):
        pace.hold(k * 4000)
    assert pace.held and pace.slipped_s == 0.0 and not caplog.records
    assert pace.achieved() == pytest.approx(2.0, rel=0.01)
