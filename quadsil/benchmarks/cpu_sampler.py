"""The CPU counters ``quadsil bench fly`` samples while a flight runs, read cheaply.

A process's user + system CPU (Linux's /proc/PID/stat, as psutil reads it) and its main
thread's run-queue wait and involuntary switches (/proc/PID/schedstat and status), each file
kept open and re-read with ``pread``; the process tree is walked through /proc's ``children``
lists only until the vehicle and the autopilot have been found. The sampler shares the two
CPUs with the flight it measures, so it must cost next to nothing; a walk of the whole tree on
every sample (psutil's reads every process's stat file) slowed the flights it timed
(bench/README.md, "The sampler's own cost").
"""

from __future__ import annotations

import contextlib
import os
import threading
import time
from collections.abc import Callable

_CLK_TCK = os.sysconf("SC_CLK_TCK")
_PREEMPTED_KEY = b"nonvoluntary_ctxt_switches:"


class ProcCounters:
    """The counters of one process, from its /proc files kept open (``read``)."""

    def __init__(self, pid: int) -> None:
        self.pid = pid
        self._fds: dict[str, int] = {}
        for name in ("stat", "schedstat", "status"):
            # schedstat is absent where the kernel does not keep it
            with contextlib.suppress(OSError):
                self._fds[name] = os.open(f"/proc/{pid}/{name}", os.O_RDONLY)
        if "stat" not in self._fds:
            self.close()
            raise ProcessLookupError(pid)

    def _read(self, name: str) -> bytes | None:
        fd = self._fds.get(name)
        if fd is None:
            return None
        try:
            return os.pread(fd, 4096, 0) or None
        except OSError:  # the process is gone
            return None

    def read(self, name: str, out: dict[str, float]) -> bool:
        """Adds ``name`` (CPU seconds), ``name:runq`` (main thread's run-queue wait, s) and
        ``name:preempted`` (its involuntary switches) to ``out``; False when the process is
        gone (then nothing is added)."""
        stat = self._read("stat")
        if stat is None:
            return False
        fields = stat[stat.rfind(b")") + 2 :].split()  # after "pid (comm) "
        if len(fields) < 13:
            return False
        out[name] = (int(fields[11]) + int(fields[12])) / _CLK_TCK  # utime, stime
        add_sched(out, name, self._read("schedstat"), self._read("status"))
        return True

    def close(self) -> None:
        for fd in self._fds.values():
            os.close(fd)
        self._fds.clear()


def add_sched(out: dict[str, float], name: str, schedstat: bytes | None,
              status: bytes | None) -> None:
    """``name:runq`` (s) and ``name:preempted`` from a main thread's /proc schedstat and status
    text (nothing for a file missing or not as expected)."""
    if not schedstat or not status:
        return
    fields = schedstat.split()
    at = status.find(_PREEMPTED_KEY)
    if len(fields) < 2 or at < 0:
        return
    out[f"{name}:runq"] = int(fields[1]) * 1e-9
    out[f"{name}:preempted"] = float(status[at + len(_PREEMPTED_KEY) :].split(None, 1)[0])


def child_pids(pid: int) -> list[int]:
    """The direct children of ``pid`` (every thread's /proc ``children`` list)."""
    out: list[int] = []
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        try:
            with open(f"/proc/{pid}/task/{tid}/children", "rb") as fh:
                out.extend(int(c) for c in fh.read().split())
        except OSError:
            continue
    return out


def descendants(pid: int) -> list[int]:
    """Every process below ``pid``, children first."""
    out, todo = [], [pid]
    while todo:
        kids = child_pids(todo.pop())
        out.extend(kids)
        todo.extend(kids)
    return out


class CpuSampler(threading.Thread):
    """Samples the counters of a root process (as ``root_name``) and of the descendants that
    ``kind_of(pid)`` names, every ``period_s``; ``kinds`` are the names it looks for, and it
    walks the tree again only while one of them is missing. ``cpu_s`` is its own CPU."""

    def __init__(self, pid: int, root_name: str, kinds: tuple[str, ...],
                 kind_of: Callable[[int], str | None], period_s: float) -> None:
        super().__init__(daemon=True)
        self.samples: list[tuple[float, dict[str, float]]] = []
        self._root = (root_name, ProcCounters(pid))
        self._kinds, self._kind_of, self._period_s = kinds, kind_of, period_s
        self._found: dict[str, ProcCounters] = {}
        self._halt = threading.Event()
        self.cpu_s = 0.0  # the sampler thread's own CPU, once stopped

    def _discover(self) -> None:
        for pid in descendants(self._root[1].pid):
            if any(c.pid == pid for c in self._found.values()):
                continue
            kind = self._kind_of(pid)
            if kind in self._kinds and kind not in self._found:
                try:
                    self._found[kind] = ProcCounters(pid)
                except ProcessLookupError:
                    continue

    def take(self) -> None:
        """One sample now."""
        if len(self._found) < len(self._kinds):
            self._discover()
        now = time.time()
        cpu: dict[str, float] = {}
        name, root = self._root
        root.read(name, cpu)
        for kind, counters in list(self._found.items()):
            if not counters.read(kind, cpu):
                counters.close()
                del self._found[kind]
        if cpu:
            self.samples.append((now, cpu))

    def run(self) -> None:
        t0 = time.thread_time()
        while not self._halt.is_set():
            self.take()
            self._halt.wait(self._period_s)
        self.cpu_s = time.thread_time() - t0

    def stop(self) -> None:
        self._halt.set()
        self.join(5.0)
        for counters in [self._root[1], *self._found.values()]:
            counters.close()
        self._found.clear()
