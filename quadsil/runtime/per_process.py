"""``--per-process K|auto`` of ``quadsil up`` and ``quadsil bench swarm``: how many real-time
vehicles share a process (and their autopilots another; quadsil/runtime/swarm_host.py).

``auto`` (the default) keeps one process per vehicle and per autopilot while the swarm has
no more vehicles than the machine has CPUs, and otherwise hosts ``ceil(N / cpus)`` of each per
process, at most ``AUTO_MAX_PER_PROCESS``: past one vehicle per CPU the wake-ups of separate
processes cost more CPU than the steps (why, and the figures: docs/architecture.md,
bench/README.md's real-time swarm). Lockstep (``--speed``) and PX4 SITL keep one each.
"""

from __future__ import annotations

import argparse
import math
import os

#: The largest group ``auto`` makes (why 4: bench/README.md, real-time swarm).
AUTO_MAX_PER_PROCESS = 4


def parse_per_process(text: str) -> int | None:
    """argparse type: a count of at least 1, or ``auto`` (None)."""
    if text == "auto":
        return None
    try:
        k = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"wants a number or auto, got {text!r}") from None
    if k < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {k}")
    return k


def per_process_for(k: int | None, vehicles: int, hosted: bool, cpus: int | None = None) -> int:
    """The K to run: ``k`` when given, else ``auto``'s (module doc). ``hosted``: real-time
    vehicles with the embedded autopilot, the only ones a swarm host runs."""
    if k is not None:
        return k
    cpus = cpus or os.cpu_count() or 1
    if not hosted or vehicles <= cpus:
        return 1
    return min(AUTO_MAX_PER_PROCESS, math.ceil(vehicles / cpus))


def describe(k_given: int | None, k: int) -> str:
    """How the vehicles are hosted, for ``quadsil up``'s first lines."""
    how = ("one process per vehicle and per autopilot" if k == 1
           else f"{k} vehicles per process, their autopilots {k} per process")  # fmt: skip
    return how + (" (--per-process auto)" if k_given is None else "")
