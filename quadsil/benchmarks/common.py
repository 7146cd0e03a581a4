"""Helpers shared by the benchmarks: the --json option (results written atomically), the
work directory, the host's speed of the moment and the words of a process's command line."""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from quadsil.runtime.rundir import write_json_atomic

__all__ = ["add_json_option", "command_words", "host_loop_s", "work_directory",
           "write_json_atomic"]

#: Iterations of :func:`host_loop_s`'s loop (about 0.075 s on this project's 2-core host).
HOST_LOOP_ITERATIONS = 3_000_000


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", type=Path, help="also write the figures as JSON")


def work_directory(
    keep: Path | None, prefix: str
) -> tuple[Path, tempfile.TemporaryDirectory | None]:
    """Where a benchmark's runs go: ``keep`` (created) or a temporary directory, returned
    with the handle to clean up (None for ``keep``)."""
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
        return keep, None
    tmp = tempfile.TemporaryDirectory(prefix=prefix)
    return Path(tmp.name), tmp


def host_loop_s(iterations: int = HOST_LOOP_ITERATIONS, repeat: int = 3) -> float:
    """Best of ``repeat`` wall times of a fixed pure-Python loop: the host's speed of the
    moment, for benchmarks of several processes that have no baseline to run in the same
    process. The same code has run 3.5x slower on a shared host from one hour to the next
    (bench/README.md); a figure divided by this one compares across such hours."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        total = 0
        for i in range(iterations):
            total += i
        best = min(best, time.perf_counter() - t0)
    return best


def command_words(cmdline: list[str]) -> set[str]:
    """The words of a process's command line as psutil gives it: its arguments, or the one
    title string of a process ``quadsil fly`` or ``quadsil up`` forked (setproctitle,
    quadsil/runtime/forked_command.py), which benchmarks tell a vehicle from an autopilot by."""
    return set(" ".join(cmdline).split())
