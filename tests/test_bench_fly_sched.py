"""bench fly's scheduler counters (benchmarks/fly.py ``_add_sched``): two CPU-bound
processes sharing one CPU each wait on the run queue and are preempted, which the counters
show; a process that is gone gives none."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from quadsil.benchmarks.fly import _add_sched

SPIN = "import time\nend = time.perf_counter() + {s}\nwhile time.perf_counter() < end: pass\n"

pytestmark = pytest.mark.skipif(not os.path.exists("/proc/self/schedstat"),
                                reason="Linux's schedstat is not available here")


def test_two_spinners_on_one_cpu_wait_for_each_other():
    cpu = min(os.sched_getaffinity(0))
    procs = [subprocess.Popen([sys.executable, "-c", SPIN.format(s=0.6)]) for _ in range(2)]
    try:
        for p in procs:
            os.sched_setaffinity(p.pid, {cpu})
        before = []
        for p in procs:
            out: dict[str, float] = {}
            _add_sched(out, "x", p.pid)
            before.append(out)
        time.sleep(0.4)  # both spin on the one CPU meanwhile
        after = []
        for p in procs:
            out = {}
            _add_sched(out, "x", p.pid)
            after.append(out)
    finally:
        for p in procs:
            p.wait(timeout=30)
    for b, a in zip(before, after, strict=True):
        # sharing the CPU for 0.4 s: about 0.2 s waiting each, and preempted to share it
        assert a["x:runq"] - b["x:runq"] > 0.08
        assert a["x:preempted"] - b["x:preempted"] >= 1


def test_a_process_that_is_gone_gives_nothing():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait(timeout=30)
    out: dict[str, float] = {}
    _add_sched(out, "x", p.pid)
    assert out == {}
