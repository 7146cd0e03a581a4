"""Child processes of a command: stopping them by pid, giving them a scheduling priority.

``quadsil up``, ``quadsil fly`` and the benchmarks start their vehicles and autopilots with
:class:`subprocess.Popen`; this module stops exactly those processes (by pid, never by name)
and parses and applies ``--priority fifo:N|nice:N``.
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import subprocess
import time

log = logging.getLogger(__name__)


def parse_priority(text: str) -> tuple[str, int]:
    """``fifo:N`` or ``nice:N`` (argparse type)."""
    kind, _, value = text.partition(":")
    try:
        n = int(value)
    except ValueError:
        n = None
    if kind == "fifo" and n is not None and 1 <= n <= 99:
        return kind, n
    if kind == "nice" and n is not None and -20 <= n <= 19:
        return kind, n
    raise argparse.ArgumentTypeError(f"want fifo:1..99 or nice:-20..19, got {text!r}")


def raise_priority(procs: list[tuple[str, subprocess.Popen]], priority: tuple[str, int]) -> None:
    """Give ``procs`` the ``--priority`` (logs once if the system refuses)."""
    kind, n = priority
    for name, p in procs:
        try:
            if kind == "fifo":
                os.sched_setscheduler(p.pid, os.SCHED_FIFO, os.sched_param(n))
            else:
                os.setpriority(os.PRIO_PROCESS, p.pid, n)
        except (OSError, AttributeError) as exc:
            log.warning("cannot set %s %s priority %d: %s", name, kind, n, exc)


def stop_all(procs: list[tuple[str, subprocess.Popen]], timeout_s: float = 5.0) -> None:
    """SIGTERM every process we started (by pid), wait, SIGKILL the ones that stay."""
    for _name, p in reversed(procs):
        if p.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGTERM)
    deadline = time.monotonic() + timeout_s
    for name, p in procs:
        try:
            p.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            log.warning("%s (pid %d) did not stop: killing it", name, p.pid)
            with contextlib.suppress(ProcessLookupError):
                os.kill(p.pid, signal.SIGKILL)
            try:  # a loaded machine can take seconds to reap a killed process
                p.wait(10.0)
            except subprocess.TimeoutExpired:
                log.error("%s (pid %d) still there 10 s after SIGKILL", name, p.pid)
