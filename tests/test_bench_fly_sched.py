"""bench fly's CPU counters (benchmarks/cpu_sampler.py): two CPU-bound processes sharing one
CPU each wait on the run queue and are preempted, which the counters show; a process that is
gone gives none; the sampler finds the processes it is told to by kind below the root, counts
their CPU, and stops walking the tree once it has them."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import pytest

from quadsil.benchmarks.cpu_sampler import CpuSampler, ProcCounters, descendants

SPIN = "import time\nend = time.perf_counter() + {s}\nwhile time.perf_counter() < end: pass\n"

def sched_counters(pid: int) -> dict[str, float]:
    """``x:runq`` and ``x:preempted`` of ``pid`` now (empty when it is gone)."""
    out: dict[str, float] = {}
    try:
        counters = ProcCounters(pid)
    except ProcessLookupError:
        return out
    try:
        counters.read("x", out)
    finally:
        counters.close()
    out.pop("x", None)
    return out


pytestmark = pytest.mark.skipif(not os.path.exists("/proc/self/schedstat"),
                                reason="Linux's schedstat is not available here")


def test_two_spinners_on_one_cpu_wait_for_each_other():
    cpu = min(os.sched_getaffinity(0))
    procs = [subprocess.Popen([sys.executable, "-c", SPIN.format(s=0.6)]) for _ in range(2)]
    try:
        for p in procs:
            os.sched_setaffinity(p.pid, {cpu})
        before = [sched_counters(p.pid) for p in procs]
        time.sleep(0.4)  # both spin on the one CPU meanwhile
        after = [sched_counters(p.pid) for p in procs]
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
    assert sched_counters(p.pid) == {}


def test_the_sampler_finds_its_kinds_below_the_root_and_counts_their_cpu():
    # root (a shell) -> a spinner named "autopilot" and a shell -> a sleeper named "vehicle"
    spin = SPIN.format(s=3.0).replace("\n", "; ").replace("; while", "\nwhile")
    script = (f"{sys.executable} -c '{spin}' autopilot & "
              f"sh -c '{sys.executable} -c \"import time; time.sleep(3)\" vehicle; :' & wait")
    root = subprocess.Popen(["sh", "-c", script])
    try:
        def kind(pid: int) -> str | None:
            with open(f"/proc/{pid}/cmdline", "rb") as fh:
                words = fh.read().split(b"\0")
            return next((w.decode() for w in words if w in (b"autopilot", b"vehicle")), None)

        sampler = CpuSampler(root.pid, "root", ("autopilot", "vehicle"), kind, 0.02)
        walks = []
        discover = sampler._discover
        sampler._discover = lambda: (walks.append(1), discover())[1]
        deadline = time.monotonic() + 10
        while len(sampler._found) < 2 and time.monotonic() < deadline:
            sampler.take()
            time.sleep(0.02)
        assert set(sampler._found) == {"autopilot", "vehicle"}
        assert all(c.pid in descendants(root.pid) for c in sampler._found.values())
        n_walks = len(walks)
        sampler.samples.clear()
        sampler.start()
        time.sleep(1.0)
        sampler.stop()
        assert len(walks) == n_walks  # both found: no more walks of the tree
        first, last = sampler.samples[0][1], sampler.samples[-1][1]
        spent = {k: last[k] - first[k] for k in ("root", "autopilot", "vehicle")}
        assert spent["autopilot"] > 0.5  # spun for the whole second, about 1 s
        assert spent["vehicle"] < 0.2 and spent["root"] < 0.2  # asleep
    finally:
        root.wait(timeout=30)
