"""quadsil fly --pin-cpus (runtime/cpu_pinning.py): which CPUs an instance gets, a machine
with one CPU refused in one line, and the placement applied to real processes and given back;
a process that is gone is left out."""

from __future__ import annotations

import os
import subprocess
import sys
import threading

import pytest

from quadsil.runtime.cpu_pinning import MissionPlacement, fly_cpus
from quadsil.runtime.errors import UsageError

pytestmark = pytest.mark.skipif(not hasattr(os, "sched_setaffinity"),
                                reason="this system cannot pin processes to CPUs")


def test_instances_take_the_cpu_pairs_in_turn_and_swap_roles():
    assert [fly_cpus(i, [0, 1]) for i in range(4)] == [(0, 1), (1, 0), (0, 1), (1, 0)]
    assert [fly_cpus(i, [3, 2, 1, 0]) for i in range(5)] == [(0, 1), (2, 3), (1, 0), (3, 2),
                                                             (0, 1)]
    assert [fly_cpus(i, [4, 7, 9]) for i in range(2)] == [(4, 7), (7, 4)]  # an odd one unused


def test_one_cpu_is_refused_naming_the_fix():
    with pytest.raises(UsageError, match=r"--pin-cpus needs two CPUs.*only on CPU 5.*taskset"):
        fly_cpus(0, [5])


def test_a_one_cpu_process_is_refused_before_anything_starts(tmp_path):
    one = min(os.sched_getaffinity(0))
    # as `taskset -c <one> quadsil fly ...` (no preexec_fn: this process may have threads)
    start = ("import os, runpy, sys\n"
             f"os.sched_setaffinity(0, {{{one}}})\n"
             f"sys.argv = ['quadsil', 'fly', 'circle', '--pin-cpus', '--out', "
             f"{str(tmp_path / 'run')!r}]\n"
             "runpy.run_module('quadsil', run_name='__main__')\n")
    done = subprocess.run([sys.executable, "-c", start], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode != 0
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "--pin-cpus needs two CPUs" in lines[0], done.stderr
    assert not (tmp_path / "run").exists()  # nothing started, no run directory


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs two CPUs")
def test_pin_places_the_processes_and_release_gives_their_cpus_back():
    a, b = fly_cpus(0)
    before = os.sched_getaffinity(0)
    kids = [subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
            for _ in range(2)]
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait(timeout=30)
    seen: dict[str, object] = {}

    def in_a_thread() -> None:  # the calling thread is pinned: not the test's own
        placement = MissionPlacement((a, b))
        placement.pin({"vehicle": kids[0].pid, "autopilot": kids[1].pid, "gone": gone.pid})
        seen["pinned"] = [os.sched_getaffinity(k.pid) for k in kids]
        seen["thread"] = os.sched_getaffinity(0)
        placement.release()
        placement.release()  # a second release changes nothing
        seen["released"] = [os.sched_getaffinity(k.pid) for k in kids]
        seen["thread after"] = os.sched_getaffinity(0)

    try:
        t = threading.Thread(target=in_a_thread)
        t.start()
        t.join(30)
    finally:
        for k in kids:
            k.kill()
            k.wait(timeout=30)
    assert seen["pinned"] == [{a}, {a}] and seen["thread"] == {b}
    assert seen["released"] == [before, before] and seen["thread after"] == before
    assert os.sched_getaffinity(0) == before
