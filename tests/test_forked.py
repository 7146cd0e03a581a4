"""runtime/forked.py: a function's result (or its exception) from a forked child, the same
as in this process; an idle child on SCHED_IDLE; the first of several children's results;
no child left behind."""

from __future__ import annotations

import os

import numpy as np
import pytest

from quadsil.runtime.forked import Forked, first_result


def _pid_and_square(values: np.ndarray) -> tuple[int, np.ndarray]:
    return os.getpid(), values * values


def _fails(text: str) -> None:
    raise ValueError(text)


class _Unpicklable:
    def __reduce__(self):
        raise TypeError("not picklable")


def _unpicklable() -> _Unpicklable:
    return _Unpicklable()


def test_the_result_comes_from_a_child_and_its_exception_is_raised_here():
    pid, squares = Forked(_pid_and_square, np.arange(4.0)).result()
    assert pid != os.getpid() and squares.tolist() == [0.0, 1.0, 4.0, 9.0]
    with pytest.raises(ValueError, match="named"):
        Forked(_fails, "named").result()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # the child reaped


def test_a_result_that_cannot_be_sent_is_computed_here():
    assert isinstance(Forked(_unpicklable).result(), _Unpicklable)


def _on_sigint() -> object:
    import signal

    return signal.getsignal(signal.SIGINT)


def test_a_background_child_ignores_sigint_and_can_be_cancelled():
    import signal

    # Python's own handler here whatever this process inherited (a shell's background job
    # starts with SIGINT ignored), so that the child is seen to change it
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        assert Forked(_on_sigint, background=True).result() is signal.SIG_IGN
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # not here
    finally:
        signal.signal(signal.SIGINT, previous)
    slow = Forked(__import__("time").sleep, 60.0, background=True)
    pid = slow._pid
    slow.cancel()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # killed and reaped, no minute waited


def _now() -> float:
    import time

    return time.monotonic()


def test_a_gated_child_runs_only_once_let_and_not_at_all_if_the_gate_closes():
    import time

    gated = Forked(_now, gated=True)
    let_at = time.monotonic()
    gated.go()
    assert gated.result() >= let_at  # it ran after go(), not at the fork
    unopened = Forked(_now, gated=True)
    pid = unopened._pid
    os.close(unopened._gate_fd)  # as when this process is gone: the gate closes unopened
    unopened._gate_fd = -1
    _, status = os.waitpid(pid, 0)
    unopened._pid = None
    os.close(unopened._read_fd)
    assert os.waitstatus_to_exitcode(status) == 1  # ended without running the function


def _policy_and_pid() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.getpid()


def _sleep_then(seconds: float, value: str) -> str:
    import time

    time.sleep(seconds)
    return value


@pytest.mark.skipif(not hasattr(os, "SCHED_IDLE"), reason="SCHED_IDLE is Linux's")
def test_an_idle_child_runs_on_sched_idle_and_this_process_does_not():
    policy, pid = Forked(_policy_and_pid, idle=True).result()
    assert pid != os.getpid() and policy == os.SCHED_IDLE
    assert os.sched_getscheduler(0) != os.SCHED_IDLE


def test_the_first_result_in_wins_and_the_other_child_is_stopped():
    import time

    slow = Forked(_sleep_then, 60.0, "slow", background=True)
    quick = Forked(_sleep_then, 0.0, "quick", background=True, gated=True)  # let go by it
    pids = (slow._pid, quick._pid)
    start = time.monotonic()
    assert first_result([slow, quick]) == "quick"
    assert time.monotonic() - start < 30.0
    for pid in pids:
        with pytest.raises(ChildProcessError):
            os.waitpid(pid, os.WNOHANG)  # both reaped, the slow one killed


def test_done_says_whether_a_child_has_its_result_in():
    import time

    waiting = Forked(_now, gated=True)
    assert not waiting.done()
    waiting.cancel()
    finished = Forked(_now)
    deadline = time.monotonic() + 30.0
    while not finished.done():  # the child needs a moment to run and send
        assert time.monotonic() < deadline
        time.sleep(0.01)
    assert isinstance(finished.result(), float)
