"""Several real-time vehicles, or several autopilots, in one process on one scheduler.

``quadsil up --realtime --per-process K`` hosts K vehicles in one process
(:class:`RealtimeHost`) and their K autopilots in another (:func:`run_autopilots`), so that
one wake-up serves K steps (why: docs/hil-step.md). Nothing else changes: every vehicle keeps
its own HIL server (TCP 127.0.0.1:4560+i), every autopilot its own HIL client and MAVLink
links (UDP 18570+i, 14580+i), real MAVLink over real sockets; only the wake-ups are shared.

:class:`RealtimeHost` runs the single-vehicle REALTIME loop's pieces for all its vehicles on
one :class:`~quadsil.bridge.simulator_link.hil_server.RealtimeClock`: sleep until the common
deadline, then vehicle by vehicle take the answers, integrate the step and send the next
sensors (``HilServer.rt_step``), and only then run each one's step hook (logs, telemetry) and
deadline report (``HilServer.rt_after_release``). Every vehicle keeps its own deadline
accounting, measured from the nominal release, so the time spent on the vehicles before it
counts in its response.
"""

from __future__ import annotations

import logging
import select
import threading
import time
from collections.abc import Sequence

from quadsil.bridge.simulator_link.hil_server import HilServer, RealtimeClock

log = logging.getLogger(__name__)

#: Wall time between looks for new autopilot connections (and simulator reconnects).
CONNECT_PERIOD_S = 0.05
#: The autopilots' endpoints are polled at least this often while no sensors come.
IDLE_ENDPOINT_PERIOD_S = 0.01


class RealtimeHost:
    """Serves ``servers`` (REALTIME HIL servers of the same period) on one clock."""

    def __init__(self, servers: Sequence[HilServer]) -> None:
        if not servers:
            raise ValueError("no servers")
        periods = {s.deadlines.period_s for s in servers}
        if len(periods) != 1:
            raise ValueError(f"servers with different periods {sorted(periods)}")
        self.servers = list(servers)
        self.period_s = periods.pop()
        self._stop = threading.Event()

    def stop(self) -> None:
        """Ask :meth:`run` to return soon (thread- and signal-safe)."""
        self._stop.set()

    def run(self) -> None:
        servers = self.servers
        conns: list = [None] * len(servers)
        for s in servers:
            s.bind()
        clock = RealtimeClock(self.period_s)
        report_spread_s = servers[0].config.report_interval_s / len(servers)
        next_accept = 0.0
        try:
            while not self._stop.is_set():
                if clock.release >= next_accept:
                    next_accept = clock.release + CONNECT_PERIOD_S
                    for k, s in enumerate(servers):
                        if conns[k] is None and not s.stopping:
                            conns[k] = s.rt_connect(clock.release, k * report_spread_s)
                now, behind = clock.wait()
                if behind is not None:
                    for k, s in enumerate(servers):
                        if conns[k]:
                            s.rt_skip(*behind)
                for k, s in enumerate(servers):
                    if conns[k] is None:
                        continue
                    if s.stopping:  # its vehicle's state diverged: this one stops alone
                        s.close()
                        conns[k] = None
                    elif not s.rt_step(conns[k], now, clock.deadline):
                        conns[k] = None
                for k, s in enumerate(servers):  # after every vehicle's sensors went out
                    if conns[k] is not None:
                        s.rt_after_release(clock.deadline)
                clock.advance()
        finally:
            for s in servers:
                s.close()


def run_autopilots(autopilots: Sequence, stop: threading.Event) -> None:
    """Run several :class:`~quadsil.autopilot.process.Autopilot` in one loop until
    ``stop``: one ``select`` over their simulator sockets wakes the process; each autopilot
    with data handles it as its own ``run`` loop does (answer each HIL_SENSOR at once), and
    once all of them have answered, each polls its endpoint on its schedule and runs its step
    hook (``Autopilot.after_answer``), so that no answer waits for another's telemetry; an
    autopilot without sensors polls its endpoint every ``IDLE_ENDPOINT_PERIOD_S`` (its clock
    frozen); lost simulator links are reconnected.
    The caller, who built them, closes them."""
    monotonic = time.monotonic
    last_poll = [monotonic()] * len(autopilots)
    for ap in autopilots:
        ap.defer_after_answer = True  # every waiting answer first, then the endpoints
    next_connect = 0.0
    while not stop.is_set():
        now = monotonic()
        if now >= next_connect:
            next_connect = now + CONNECT_PERIOD_S
            for ap in autopilots:
                if not ap.hil.connected:
                    ap.hil.try_connect()
        socks = [ap.hil.sock for ap in autopilots if ap.hil.sock is not None]
        if socks:
            try:
                ready = set(select.select(socks, [], [], IDLE_ENDPOINT_PERIOD_S)[0])
            except (OSError, ValueError):
                ready = set(socks)  # a socket closed meanwhile: its poll says so
        else:
            time.sleep(IDLE_ENDPOINT_PERIOD_S)
            ready = set()
        now = monotonic()
        for k, ap in enumerate(autopilots):
            if ap.hil.sock is not None and ap.hil.sock in ready:
                stepped = False
                for m in ap.hil.poll(0.0):
                    ap.handle(m)
                    stepped = stepped or m.mtype == "HIL_SENSOR"
                if stepped:
                    last_poll[k] = now
        for k, ap in enumerate(autopilots):
            if ap.after_answer_due:
                ap.after_answer()
            elif now - last_poll[k] > IDLE_ENDPOINT_PERIOD_S:
                ap._poll_endpoint()  # clock frozen: still answer the ground links
                last_poll[k] = now

