"""Missed-deadline reports of real-time vehicles (``quadsil up --realtime``, ``bench swarm``).

Every ``quadsil vehicle --realtime --deadline-report FILE`` rewrites FILE (atomically) every
second with its deadline statistics (:mod:`quadsil.bridge.deadlines`, cumulative since it
started). :class:`DeadlineReports` reads the files of a set of instances and turns them into
per-vehicle summaries, over the whole run or over the interval since the previous call.
"""

from __future__ import annotations

import contextlib
import json
import logging
from pathlib import Path

from quadsil.bridge.deadlines import format_summary, summary, window

log = logging.getLogger(__name__)


def report_path(directory: Path, instance: int) -> Path:
    """Where vehicle ``instance`` writes its deadline statistics."""
    return Path(directory) / f"vehicle-{instance}.json"


class DeadlineReports:
    """The deadline statistics files of ``instances`` in ``directory``."""

    def __init__(self, directory: Path, instances: range) -> None:
        self.directory = Path(directory)
        self.instances = instances
        self._previous: dict[int, dict] = {}

    def read(self, instance: int) -> dict | None:
        """The latest statistics of one vehicle (None while it has written none)."""
        with contextlib.suppress(OSError, ValueError):
            return json.loads(report_path(self.directory, instance).read_text())
        return None

    def snapshot(self) -> dict[int, dict | None]:
        return {i: self.read(i) for i in self.instances}

    def interval(self) -> dict[int, dict | None]:
        """Per-vehicle summaries since the previous call (the first: since start)."""
        out: dict[int, dict | None] = {}
        for i, now in self.snapshot().items():
            if now is None:
                out[i] = None
                continue
            out[i] = summary(window(now, self._previous.get(i)))
            self._previous[i] = now
        return out

    def totals(self) -> dict[int, dict | None]:
        """Per-vehicle summaries since each vehicle started."""
        return {i: None if s is None else summary(s) for i, s in self.snapshot().items()}


def format_lines(summaries: dict[int, dict | None]) -> list[str]:
    """One line per vehicle, then the whole swarm's missed fraction."""
    lines = []
    steps = missed = 0
    for i, s in summaries.items():
        if s is None:
            lines.append(f"vehicle {i}: no deadline report yet")
            continue
        lines.append(format_summary(f"vehicle {i}", s))
        steps += s["steps"]
        missed += s["missed"]
    if len(summaries) > 1 and steps:
        lines.append(f"all: {steps} steps, {missed} missed ({100 * missed / steps:.2f} %)")
    return lines
