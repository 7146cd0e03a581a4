"""The vehicle's end of the lockstep participants: hold the next step until they answered.

Participants join on UDP 127.0.0.1:4560+i (protocol in
:mod:`quadsil.bridge.simulator_link.lockstep_participant`, reasoning in
docs/lockstep-participants.md). A participant that has answered the sample stamped A, with
samples every P and answers due D after their sample, holds the sensors stamped s while
s >= A + P + D. The wait is bounded by the participant's ``timeout_s``; a participant that
misses it is counted and logged and not waited for until its next answer, so a participant
that died costs one bounded wait, never a silent skip or a stalled vehicle.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from quadsil.bridge.simulator_link.lockstep_participant import decode, encode

log = logging.getLogger(__name__)

#: The longest timeout a participant may ask for (seconds of wall time).
MAX_TIMEOUT_S = 5.0
#: The longest single wait before the gate looks at the stop flag again.
POLL_S = 0.1


@dataclass
class Participant:
    """One joined participant and its account."""

    name: str
    address: tuple
    period_us: int
    deadline_us: int
    timeout_s: float
    release: bool = False  # told when the vehicle holds for it, and answers only then
    released_after: int | None = -1  # answered_usec when it was last released
    #: Wall seconds the vehicle waits for a sample the participant has not even seen (it
    #: says "seen" on receipt) before it takes that sample as never sent (None: no such wait)
    seen_timeout_s: float | None = None
    seen_usec: int = -1  # the latest sample it has seen
    unseen: int = 0  # steps on which a due sample had not reached it (not waited for)
    expect_from_usec: int = 0  # after such a step: the next step to look for it again
    answered_usec: int | None = None  # the latest answered sample
    lapsed: bool = False  # missed its deadline; not waited for until it answers again
    holds: int = 0  # steps the vehicle held for it
    hold_s: float = 0.0  # wall time of those holds
    max_hold_s: float = 0.0
    misses: int = 0  # holds that ran out of time

    def due(self, t_usec: int) -> bool:
        """The sensors stamped ``t_usec`` must wait for this participant's next answer: the
        next sample (one period after the answered one) is due. A participant that says what
        it has seen is waited for, fully, only for a sample it has seen, from that sample's
        own deadline on (the autopilot's samples need not come at a fixed period); for one it
        has not seen, only briefly (:meth:`LockstepGate.hold`)."""
        a = self.answered_usec
        if a is None or self.lapsed:
            return False
        if self.seen_timeout_s is None:
            return t_usec >= a + self.period_us + self.deadline_us
        if self.seen_usec > a:
            return t_usec >= self.seen_usec + self.deadline_us
        return t_usec >= max(a + self.period_us + self.deadline_us, self.expect_from_usec)

    @property
    def owes_seen(self) -> bool:
        """It has seen a sample it has not answered yet."""
        return self.answered_usec is not None and self.seen_usec > self.answered_usec


@dataclass
class GateStats:
    """The gate's account over all participants (for the vehicle's manifest)."""

    joins: int = 0
    holds: int = 0
    hold_s: float = 0.0
    max_hold_s: float = 0.0
    misses: int = 0
    unseen: int = 0
    participants: dict = field(default_factory=dict)  # address -> that participant's account


class LockstepGate:
    """The participant endpoint of one vehicle (``port`` 0: any free one)."""

    def __init__(self, port: int, step_us: int, host: str = "127.0.0.1") -> None:
        self.step_us = step_us
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((host, port))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.participants: dict[tuple, Participant] = {}
        self.stats = GateStats()
        self._now_usec = 0

    def close(self) -> None:
        self.sock.close()

    def hold(self, t_usec: int, stopped: Callable[[], bool]) -> None:
        """Before the sensors stamped ``t_usec`` go out: read what participants sent, and wait
        (bounded, counted) for every participant that owes an answer."""
        self._now_usec = t_usec
        self._drain()
        due = [p for p in self.participants.values() if p.due(t_usec)]
        if not due:
            return
        waiting = list(due)
        self._release(due, t_usec)
        start = time.monotonic()
        end = start + max(p.timeout_s for p in due)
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
                    p.lapsed = True
                    p.misses += 1
                    self.stats.misses += 1
                    if p.release:  # it is waiting for a release that will not come
                        self._tell(p.address, encode("lapsed", t=t_usec))
                    log.warning(
                        "lockstep participant %r missed its answer to the sample after "
                        "t=%d us (%.2f s of wall time): stepping on without it until it "
                        "answers again", p.name, p.answered_usec, p.timeout_s)
            due = [p for p in due if p.due(t_usec)]
            if not due:
                break
            if select.select([self.sock], [], [], max(0.0, min(POLL_S, end - now)))[0]:
                self._drain()
                due = [p for p in due if p.due(t_usec)]
                self._release(due, t_usec)  # one behind (catching up): the next, at once
        waited = time.monotonic() - start
        for p in waiting:
            p.holds += 1
            p.hold_s += waited
            p.max_hold_s = max(p.max_hold_s, waited)
        self.stats.holds += 1
        self.stats.hold_s += waited
        self.stats.max_hold_s = max(self.stats.max_hold_s, waited)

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
            if isinstance(t, int) and (p.answered_usec is None or t > p.answered_usec):
                if p.lapsed:
                    log.info("lockstep participant %r answers again (t=%d us)", p.name, t)
                p.answered_usec, p.lapsed = t, False
        elif op == "join":
            self._join(msg, addr)
        elif op == "leave" and p is not None:
            log.info("lockstep participant %r left (%s)", p.name, self._account(p))
            self.stats.participants[f"{addr[0]}:{addr[1]}"] = self._account(p)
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

    @staticmethod
    def _account(p: Participant) -> dict:
        return {"name": p.name, "period_us": p.period_us, "holds": p.holds,
                "hold_s": round(p.hold_s, 3), "max_hold_s": round(p.max_hold_s, 4),
                "misses": p.misses, "unseen": p.unseen, "answered_usec": p.answered_usec}

    def summary(self) -> dict:
        """The account of every participant (joined now or left) and the totals."""
        parts = dict(self.stats.participants)
        for addr, p in self.participants.items():
            parts[f"{addr[0]}:{addr[1]}"] = self._account(p)
        s = self.stats
        return {"joins": s.joins, "holds": s.holds, "hold_s": round(s.hold_s, 3),
                "max_hold_s": round(s.max_hold_s, 4), "misses": s.misses, "unseen": s.unseen,
                "participants": parts}
