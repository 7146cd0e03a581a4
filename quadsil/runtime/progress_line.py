"""A progress line on stderr for work that runs longer than a few seconds.

One line rewritten in place (carriage return) while the work runs, ended by a newline: on a
terminal only, so that logs and pipes stay clean; ``QUADSIL_PROGRESS=1`` forces it (for
logs that want it, and tests), ``--quiet`` silences it. :class:`ProgressPoller` redraws it
from a function every ``period_s`` in a thread of its own, so the work needs no hooks;
:class:`CountProgress` counts runs done of a total, with the time left.
"""

from __future__ import annotations

import os
import sys
import threading
import time
from collections.abc import Callable
from typing import TextIO


def add_quiet_argument(p) -> None:
    """``--quiet``: no progress line (one spelling on every command that draws one)."""
    p.add_argument("--quiet", action="store_true",
                   help="no progress line (drawn on a terminal only; QUADSIL_PROGRESS=1 forces it)")


def progress_wanted(quiet: bool = False, stream: TextIO | None = None) -> bool:
    """Whether to draw: not ``quiet``, and a terminal or ``QUADSIL_PROGRESS=1``."""
    stream = stream or sys.stderr
    if quiet:
        return False
    if os.environ.get("QUADSIL_PROGRESS") == "1":
        return True
    return hasattr(stream, "isatty") and stream.isatty()


class ProgressPoller:
    """Calls ``text()`` every ``period_s`` and draws what it returns (None: nothing yet)."""

    def __init__(self, text: Callable[[], str | None], enabled: bool,
                 period_s: float = 0.5, stream: TextIO | None = None) -> None:
        self.text, self.enabled, self.period_s = text, enabled, period_s
        self.stream = stream or sys.stderr
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._width = 0

    def __enter__(self) -> ProgressPoller:
        if self.enabled:
            self._thread = threading.Thread(target=self._run, name="progress", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        if self._thread is not None:
            self._stop.set()
            self._thread.join(2.0)
            if self._width:
                self.stream.write("\n")
                self.stream.flush()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            try:
                line = self.text()
            except Exception:  # a progress line must never end the work it reports on
                continue
            if line:
                self._width = max(self._width, len(line))
                self.stream.write("\r" + line.ljust(self._width))
                self.stream.flush()


#: What a progress line says while a step may be compiling on an empty numba cache.
FIRST_RUN = "the first run on a machine compiles the kernels, once"


def elapsed_text(what: str) -> Callable[[], str]:
    """A :class:`ProgressPoller` text for one step of work: ``what, 12 s``."""
    t0 = time.perf_counter()
    return lambda: f"{what}, {time.perf_counter() - t0:.0f} s"


class CountProgress:
    """``[k/n] label, 1 min 20 s left`` over the previous one (campaigns, reports): the time
    left from the mean time per unit done since ``start`` (a resumed campaign's earlier runs
    took no time here); a newline once ``k == n``."""

    def __init__(self, total: int, enabled: bool | None = None,
                 stream: TextIO | None = None, start: int = 0) -> None:
        self.total, self.start, self.stream = total, start, stream or sys.stderr
        self.enabled = progress_wanted(stream=self.stream) if enabled is None else enabled
        self.t0 = time.perf_counter()
        self._width = 0

    def show(self, done: int, label: str = "") -> None:
        if not self.enabled:
            return
        left = ""
        if self.start < done < self.total:
            per = (time.perf_counter() - self.t0) / (done - self.start)
            left = f", {format_duration(per * (self.total - done))} left"
        if done == self.start:  # nothing done yet: the first unit may be compiling
            left = f" ({FIRST_RUN})"
        line = f"[{done}/{self.total}] {label}{left}".rstrip()
        self._width = max(self._width, len(line))
        self.stream.write("\r" + line.ljust(self._width))
        if done >= self.total:
            self.end()
        self.stream.flush()

    def end(self) -> None:
        """End the line (once; also when the work stopped before the total)."""
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0


def format_duration(seconds: float) -> str:
    """``45 s``, ``3 min 05 s``, ``2 h 04 min``."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s} s"
    if s < 3600:
        return f"{s // 60} min {s % 60:02d} s"
    return f"{s // 3600} h {s % 3600 // 60:02d} min"
