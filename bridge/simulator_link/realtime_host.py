"""Several real-time vehicles, or several autopilots, in one process on one scheduler.

Why: at 250 Hz a process that sleeps between steps pays for every wake-up (the scheduler, a
timer, cold caches of the interpreter's code and data after other processes ran): measured
on the project's 2-core VM, the vehicle's step costs ~45 us of CPU in a hot loop and ~130 us
when it sleeps 4 ms between steps, while 8 vehicles stepped after one wake-up cost ~60 us
each. ``quadsil up --realtime --per-process K`` therefore hosts K vehicles in one process
(:class:`RealtimeHost`) and their K autopilots in another (:func:`run_autopilots`). Nothing
else changes: every vehicle keeps its own HIL server (TCP 127.0.0.1:4560+i), every autopilot
its own HIL client and MAVLink links (UDP 18570+i, 14580+i), real MAVLink over real sockets;
only the processes' wake-ups are shared.

:class:`RealtimeHost` runs the pieces of :meth:`HilServer._serve_realtime
<quadsil.bridge.simulator_link.hil_server.HilServer._serve_realtime>` for all its vehicles on one clock:
sleep until the common absolute deadline, then vehicle by vehicle take the answers and
integrate the step (``rt_due``) and send the next sensors (``rt_release``). Every vehicle
keeps its own deadline accounting, measured from the nominal release, so the time the
host spends on the vehicles before it is part of a vehicle's response time.
"""

from __future__ import annotations

import contextlib
import logging
import select
import threading
import time
from collections.abc import Sequence

from quadsil.bridge.simulator_link.hil_server import (
    REANCHOR_S,
    HilServer,
    _LinkClosedError,
)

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
        period = self.period_s
        monotonic = time.monotonic
        release = monotonic()
        next_accept = 0.0
        try:
            while not self._stop.is_set():
                if release >= next_accept:
                    next_accept = release + CONNECT_PERIOD_S
                    for k, s in enumerate(servers):
                        if conns[k] is None:
                            conns[k] = self._attach(s, release)
                deadline = release + period
                now = monotonic()
                if deadline > now:
                    time.sleep(deadline - now)
                    now = monotonic()
                late = now - deadline
                if late > REANCHOR_S:
                    skipped = [s.rt_skip(late, period) for k, s in enumerate(servers) if conns[k]]
                    deadline += skipped[0] if skipped else int(late / period) * period
                for k, s in enumerate(servers):
                    conn = conns[k]
                    if conn is None:
                        continue
                    try:
                        s.rt_due(conn, now, deadline)
                        s.rt_release(conn, deadline)
                    except _LinkClosedError:
                        s._drop(conn)
                        conns[k] = None
                release = deadline
        finally:
            for s in servers:
                s.close()

    @staticmethod
    def _attach(s: HilServer, release: float):
        conn = s._accept(0.0)
        if conn is None:
            return None
        s.rt_attach(conn)
        try:
            s.rt_release(conn, release)
        except _LinkClosedError:
            s._drop(conn)
            return None
        return conn


def run_autopilots(autopilots: Sequence, stop: threading.Event) -> None:
    """Run several :class:`~quadsil.autopilot.process.Autopilot` in one loop until
    ``stop``: one ``select`` over their simulator sockets wakes the process; each autopilot
    with data handles it as its own ``run`` loop does (answer each HIL_SENSOR at once, poll
    its endpoint on its schedule); an autopilot without sensors polls its endpoint every
    ``IDLE_ENDPOINT_PERIOD_S`` (its clock frozen); lost simulator links are reconnected."""
    monotonic = time.monotonic
    last_poll = [monotonic()] * len(autopilots)
    next_connect = 0.0
    try:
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
                if now - last_poll[k] > IDLE_ENDPOINT_PERIOD_S:
                    ap._poll_endpoint()  # clock frozen: still answer the ground links
                    last_poll[k] = now
    finally:
        for ap in autopilots:
            with contextlib.suppress(Exception):
                ap.close()
