"""Ctrl-C and SIGTERM for the offline commands (sim, compare, paper, montecarlo): the run's
manifest ends ``sigint`` / ``sigterm`` with a reason and a time, the command says so in one
line and exits 128 + the signal number.

:func:`signals_end_run` turns either signal into :class:`RunInterrupted` inside its block;
it is a BaseException, so that no ``except Exception`` inside the work (numba's compile, a
worker pool) swallows it. :func:`stoppable_run` installs that before it creates the run
directory, so that no signal falls between the two, and ends the command on it.
"""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Callable, Iterator
from typing import TypeVar

RunDir = TypeVar("RunDir")


class RunInterrupted(BaseException):
    """SIGINT or SIGTERM arrived while a run's work ran."""

    def __init__(self, signum: int) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum


@contextlib.contextmanager
def signals_end_run() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`RunInterrupted` inside the block; handlers restored."""

    def _on_signal(signum, _frame) -> None:
        raise RunInterrupted(signum)

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, h in old.items():
            signal.signal(s, h)


@contextlib.contextmanager
def stoppable_run(command: str, make_run_dir: Callable[[], RunDir],
                  note: str = "") -> Iterator[RunDir]:
    """The run directory ``make_run_dir()`` makes, with SIGINT/SIGTERM ending the command
    inside the block: the manifest finished as stopped, one line, SystemExit(128 + signal)."""
    made: list = []
    try:
        with signals_end_run():
            made.append(make_run_dir())
            yield made[0]
    except RunInterrupted as exc:
        raise SystemExit(end_interrupted(made[0] if made else None, exc, command, note)) from None


def end_interrupted(run_dir, exc: RunInterrupted, command: str, note: str = "") -> int:
    """Finish ``run_dir`` (if any yet) as stopped by the signal, say it in one line; the
    exit code."""
    ended = "sigint" if exc.signum == signal.SIGINT else "sigterm"
    where = ""
    if run_dir is not None:
        run_dir.finish(ended, reason=f"stopped by {exc}" + (f"; {note}" if note else ""))
        where = f"; run directory {run_dir.path} ({ended})"
    sys.stderr.write(f"quadsil: {command} stopped by {exc}{where}\n")
    return 128 + exc.signum
