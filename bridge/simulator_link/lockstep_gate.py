"""The vehicle's end of the lockstep participants: hold the next step until they answered.

Participants join on UDP 127.0.0.1:4560+i (protocol in
:mod:`quadsil.bridge.simulator_link.lockstep_participant`, reasoning in
docs/lockstep-participants.md). A participant that has answered the sample stamped A, with
samples every P and answers due D after their sample, holds the sensors stamped s while
s >= A + P + D. The wait is bounded by the participant's ``timeout_s``; a participant that
misses it is counted and logged and not waited for until its next answer, so a participant
that died costs one bounded wait, never a silent skip or a stalled vehicle. The rules and the
account are :mod:`.lockstep_rules`, which the embedded autopilot's lockstep shares.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections.abc import Callable

from quadsil.bridge.simulator_link.lockstep_participant import decode, encode
from quadsil.bridge.simulator_link.lockstep_rules import (
    MAX_TIMEOUT_S,
    LockstepAccount,
    Participant,
    participant_key,
)

log = logging.getLogger(__name__)

#: The longest single wait before the gate looks at the stop flag again.
POLL_S = 0.1


class LockstepGate:
    """The participant endpoint of one vehicle (``port`` 0: any free one)."""

    def __init__(self, port: int, step_us: int, host: str = "127.0.0.1") -> None:
        self.step_us = step_us
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.participants: dict[tuple, Participant] = {}
        self.stats = LockstepAccount()
        self._now_usec = 0

    def close(self) -> None:
        self.sock.close()

    def hold(self, t_usec: int, stopped: Callable[[], bool],
             serve: tuple[socket.socket, Callable[[], None]] | None = None) -> None:
        """Before the step at ``t_usec`` (the vehicle: before the sensors stamped ``t_usec``
        go out): read what participants sent, and wait (bounded, counted) for every
        participant that owes an answer. ``serve``: a socket whose input the holder handles
        meanwhile (the embedded autopilot: its API link, where the answer and its proof
        arrive) and the call that handles it."""
        self._now_usec = t_usec
        self._drain()
        due = [p for p in self.participants.values() if p.due(t_usec)]
        if not due:
            return
        waiting = list(due)
        self._release(due, t_usec)
        start = time.monotonic()
        end = start + max(p.timeout_s for p in due)
        socks = [self.sock] if serve is None else [self.sock, serve[0]]
        while due and not stopped():
            now = time.monotonic()
            for p in due:
                if (p.seen_timeout_s is not None and not p.owes_seen
                        and now - start >= p.seen_timeout_s):
                    # no sample has reached it: none owed at this step (the autopilot's next
                    # one is later, or comes with the next step)
                    p.expect_from_usec = t_usec + self.step_us
                    p.unseen += 1
                    self.stats.unseen += 1
                elif now - start >= p.timeout_s:
                    self.stats.missed(p)
                    if p.release:  # it is waiting for a release that will not come
                        self._tell(p.address, encode("lapsed", t=t_usec))
            due = [p for p in due if p.due(t_usec)]
            if not due:
                break
            readable = select.select(socks, [], [], max(0.0, min(POLL_S, end - now)))[0]
            if serve is not None and serve[0] in readable:
                serve[1]()
            if self.sock in readable:
                self._drain()
                due = [p for p in due if p.due(t_usec)]
                self._release(due, t_usec)  # one behind (catching up): the next, at once
        self.stats.held(time.monotonic() - start, waiting)

    def _release(self, due: list[Participant], t_usec: int) -> None:
        """Tell each release-mode participant in ``due`` that the vehicle holds for it, once
        per answer it still owes."""
        for p in due:
            if p.seen_timeout_s is not None:
                if not p.owes_seen or p.released_after == p.seen_usec:
                    continue  # released only for a sample it has
                p.released_after = p.seen_usec
            elif p.released_after == p.answered_usec:
                continue
            else:
                p.released_after = p.answered_usec
            if p.release:
                self._tell(p.address, encode("release", t=t_usec))

    def _drain(self) -> None:
        while True:
            try:
                data, addr = self.sock.recvfrom(4096)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                log.debug("participant port: %s", exc)
                return
            self._on_datagram(data, addr)

    def _on_datagram(self, data: bytes, addr: tuple) -> None:
        msg = decode(data)
        if msg is None:
            return
        op = msg["op"]
        p = self.participants.get(addr)
        if op == "seen" and p is not None:
            t = msg.get("t")
            if isinstance(t, int) and t > p.seen_usec:
                p.seen_usec = t
        elif op == "answered" and p is not None:
            t = msg.get("t")
            if isinstance(t, int):
                p.answer(t)
        elif op == "join":
            self._join(msg, addr)
        elif op == "leave" and p is not None:
            log.info("lockstep participant %r left (%s)", p.name, p.account())
            self.stats.left(participant_key(addr), p)
            del self.participants[addr]

    def _join(self, msg: dict, addr: tuple) -> None:
        try:
            period = int(msg["period_us"])
            deadline = int(msg.get("deadline_us", period))
            timeout = min(MAX_TIMEOUT_S, float(msg.get("timeout_s", 1.0)))
            release = bool(msg.get("release", False))
            seen = msg.get("seen_timeout_s")
            seen_timeout = None if seen is None else min(MAX_TIMEOUT_S, float(seen))
        except (KeyError, TypeError, ValueError):
            log.warning("lockstep join from %s:%d without a valid period_us ignored", *addr)
            return
        if period <= 0 or deadline < 0 or not timeout > 0:
            log.warning("lockstep join from %s:%d with period %r, deadline %r, timeout %r "
                        "ignored", *addr, period, deadline, timeout)
            return
        p = self.participants.get(addr)
        name = str(msg.get("name", "participant"))[:64]
        if p is not None and (p.period_us, p.deadline_us, p.timeout_s, p.release) != (
                period, deadline, timeout, release):
            p.period_us, p.deadline_us, p.timeout_s, p.release = (period, deadline, timeout,
                                                                   release)
            log.info("lockstep participant %r now: period %d us, deadline %d us, timeout "
                     "%.2f s", name, period, deadline, timeout)
        elif p is None:
            self.participants[addr] = Participant(name, addr, period, deadline, timeout, release,
                                                  seen_timeout_s=seen_timeout)
            self.stats.joins += 1
            log.info("lockstep participant %r joined from %s:%d: period %d us, deadline %d us, "
                     "timeout %.2f s", name, *addr, period, deadline, timeout)
        self._tell(addr, encode("joined", step_us=self.step_us, time_usec=self._now_usec))

    def _tell(self, addr: tuple, data: bytes) -> None:
        try:
            self.sock.sendto(data, addr)
        except OSError as exc:
            log.debug("lockstep participant %s:%d not told: %s", *addr, exc)

    def summary(self) -> dict:
        """The account of every participant (joined now or left) and the totals."""
        return self.stats.summary({participant_key(a): p for a, p in self.participants.items()})
