"""``quadsil fly --pin-cpus``: the vehicle and the embedded autopilot on one CPU, the offboard
node on another, for the mission.

The two processes that hand each lockstep step to each other then wake each other on the same
CPU, where a wake-up is a context switch instead of an interrupt to another CPU, and the node,
whose answer is wanted one step later, keeps a CPU and its caches to itself. Before the mission
(the node has little to do) and after it (landing, the offline comparison) the processes run
wherever the scheduler puts them: pinned, the vehicle and the autopilot could not overlap their
work while the node idles. Why and what it gains: docs/architecture.md (modes of running);
figures in bench/README.md.
"""

from __future__ import annotations

import contextlib
import logging
import os

from quadsil.runtime.errors import UsageError

log = logging.getLogger(__name__)


def allowed_cpus() -> list[int]:
    """The CPUs this process may run on (its affinity: taskset, the cgroup's cpuset), sorted."""
    if not hasattr(os, "sched_getaffinity"):
        raise UsageError("--pin-cpus: this system cannot pin a process to a CPU (no "
                         "sched_setaffinity); fly without it")
    return sorted(os.sched_getaffinity(0))


def fly_cpus(instance: int, allowed: list[int] | None = None) -> tuple[int, int]:
    """(the vehicle's and autopilot's CPU, the node's CPU) for vehicle instance ``instance``
    among ``allowed`` (default: this process's CPUs): the CPUs in neighbouring pairs, one pair
    per instance in turn, the pair's roles swapped each time round, so that flights run at once
    on consecutive instances spread their processes over the CPUs (on two CPUs: instance 0
    has the vehicle and autopilot on the first, instance 1 on the second). UsageError with
    fewer than two CPUs."""
    cpus = allowed_cpus() if allowed is None else sorted(allowed)
    if len(cpus) < 2:
        raise UsageError(f"--pin-cpus needs two CPUs; this process may run only on CPU "
                         f"{','.join(map(str, cpus))} (taskset or the cgroup's cpuset): "
                         "give it two, or fly without --pin-cpus")
    pairs = len(cpus) // 2
    first, second = cpus[2 * (instance % pairs)], cpus[2 * (instance % pairs) + 1]
    return (second, first) if (instance // pairs) % 2 else (first, second)


class MissionPlacement:
    """Pins processes to ``cpus`` (``pin``) and gives them their CPUs back (``release``):
    the processes given to ``pin`` on the first CPU, the calling thread on the second."""

    def __init__(self, cpus: tuple[int, int]) -> None:
        self.cpus = cpus
        self._saved: dict[int, set[int]] = {}  # pid (0: the calling thread) -> its CPUs before

    def pin(self, procs: dict[str, int]) -> None:
        """The processes (name -> pid) on ``cpus[0]``, the calling thread on ``cpus[1]``; one
        that is gone is left out (whoever watches it reports its exit), one the system
        refuses to pin runs where it did (a warning says so)."""
        for pid, cpu in [*((p, self.cpus[0]) for p in procs.values()), (0, self.cpus[1])]:
            try:
                before = os.sched_getaffinity(pid)
                os.sched_setaffinity(pid, {cpu})
            except ProcessLookupError:
                continue
            except OSError as exc:
                log.warning("--pin-cpus: cannot pin %s to CPU %d (%s); it runs unpinned",
                            f"process {pid}" if pid else "the offboard node", cpu, exc)
                continue
            self._saved.setdefault(pid, before)
        log.info("--pin-cpus: %s on CPU %d, the offboard node on CPU %d for the mission",
                 " and ".join(f"{name} ({pid})" for name, pid in procs.items()), *self.cpus)

    def release(self) -> None:
        """Every pinned process back on the CPUs it had (none twice; nothing if never pinned)."""
        saved, self._saved = self._saved, {}
        for pid, cpus in saved.items():
            with contextlib.suppress(ProcessLookupError):
                os.sched_setaffinity(pid, cpus)


__all__ = ["MissionPlacement", "allowed_cpus", "fly_cpus"]
