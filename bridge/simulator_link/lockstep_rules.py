"""The lockstep participant's rules and account, one for every holder of the lockstep.

A holder steps the clock on only once every participant has answered the sample it was shown,
waiting at most the participant's ``timeout_s`` of wall time. Two hold: the vehicle's gate
(:mod:`.lockstep_gate`, for PX4, where the vehicle holds the sensors) and the embedded
autopilot's API link (``quadsil.autopilot.mavlink.offboard``, where the autopilot holds its own
step and the setpoint is the answer). Both keep each participant's state here: the hold rule
(:meth:`Participant.due`), the miss that stops the waits until the next answer
(:meth:`Participant.lapse`), and the account that goes into the holder's report
(:class:`LockstepAccount`). Reasoning: docs/lockstep-participants.md.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

log = logging.getLogger(__name__)

#: The longest timeout a participant may ask for (seconds of wall time).
MAX_TIMEOUT_S = 5.0


@dataclass
class Participant:
    """One participant of the lockstep and its account."""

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
    #: The holder itself showed it every sample (the embedded autopilot sends the ODOMETRY
    #: it answers): only a shown, unanswered sample is ever due
    shown_by_holder: bool = False
    seen_usec: int = -1  # the latest sample it has seen (-1: none that asks an answer)
    unseen: int = 0  # steps on which a due sample had not reached it (not waited for)
    expect_from_usec: int = 0  # after such a step: the next step to look for it again
    answered_usec: int | None = None  # the latest answered sample
    lapsed: bool = False  # missed its deadline; not waited for until it answers again
    holds: int = 0  # steps the holder held for it
    hold_s: float = 0.0  # wall time of those holds
    max_hold_s: float = 0.0
    misses: int = 0  # holds that ran out of time
    late: int = 0  # answers to a sample older than the one owed (not applied)

    def due(self, t_usec: int) -> bool:
        """The step at ``t_usec`` must wait for this participant's next answer.

        Samples at a fixed period: the next sample (one period after the answered one) is due
        ``deadline_us`` after its own time. A participant that says what it has seen (or was
        shown every sample by the holder) is waited for, fully, only for a sample it has seen,
        from that sample's own deadline on (the autopilot's samples need not come at a fixed
        period); for a sample due by the period but not seen, only briefly
        (:meth:`.LockstepGate.hold`)."""
        a = self.answered_usec
        if a is None or self.lapsed:
            return False
        if self.seen_timeout_s is None and not self.shown_by_holder:
            return t_usec >= a + self.period_us + self.deadline_us
        if self.seen_usec > a:
            return t_usec >= self.seen_usec + self.deadline_us
        if self.shown_by_holder:
            return False
        return t_usec >= max(a + self.period_us + self.deadline_us, self.expect_from_usec)

    @property
    def owes_seen(self) -> bool:
        """It has seen a sample it has not answered yet."""
        return self.answered_usec is not None and self.seen_usec > self.answered_usec

    def answer(self, t_usec: int) -> None:
        """Its answer to the sample stamped ``t_usec`` is inside the autopilot (an older one
        than it answered before changes nothing); a lapsed participant is waited for again."""
        if self.answered_usec is not None and t_usec <= self.answered_usec:
            return
        if self.lapsed:
            log.info("lockstep participant %r answers again (t=%d us)", self.name, t_usec)
        self.answered_usec, self.lapsed = t_usec, False

    def lapse(self) -> None:
        """Its hold ran out of ``timeout_s``: counted, logged (the first five and every
        hundredth), and not waited for until it answers again."""
        self.lapsed = True
        self.misses += 1
        n = self.misses
        if n <= 5 or n % 100 == 0:
            log.warning("lockstep participant %r missed its answer to the sample after t=%s us "
                        "(%.2f s of wall time): stepping on without it until it answers again "
                        "(%d time(s))", self.name, self.answered_usec, self.timeout_s, n)

    def held(self, waited_s: float) -> None:
        """One hold of ``waited_s`` wall seconds was made for it."""
        self.holds += 1
        self.hold_s += waited_s
        self.max_hold_s = max(self.max_hold_s, waited_s)

    def account(self) -> dict:
        """Its figures for the holder's report."""
        return {"name": self.name, "period_us": self.period_us, "holds": self.holds,
                "hold_s": round(self.hold_s, 3), "max_hold_s": round(self.max_hold_s, 4),
                "misses": self.misses, "unseen": self.unseen, "late": self.late,
                "answered_usec": self.answered_usec}


def participant_key(address: tuple) -> str:
    """A participant's name in an account: its address, ``host:port``."""
    return f"{address[0]}:{address[1]}"


@dataclass
class LockstepAccount:
    """A holder's account over all its participants (the vehicle's manifest
    ``lockstep_participants``, the embedded autopilot's last line)."""

    joins: int = 0
    holds: int = 0
    hold_s: float = 0.0
    max_hold_s: float = 0.0
    misses: int = 0
    unseen: int = 0
    participants: dict = field(default_factory=dict)  # key -> a participant that left

    def held(self, waited_s: float, participants) -> None:
        """One hold of ``waited_s`` wall seconds, made for each of ``participants``."""
        for p in participants:
            p.held(waited_s)
        self.holds += 1
        self.hold_s += waited_s
        self.max_hold_s = max(self.max_hold_s, waited_s)

    def missed(self, p: Participant) -> None:
        """``p``'s hold ran out of time (:meth:`Participant.lapse`)."""
        p.lapse()
        self.misses += 1

    def left(self, key: str, p: Participant) -> None:
        """``p`` is no longer a participant: keep it in the account (a hold that was waiting
        for it when it left still counts there)."""
        self.participants[key] = p

    def summary(self, current: dict[str, Participant]) -> dict:
        """The account of every participant (``current`` by key, or left) and the totals."""
        parts = {key: p.account() for key, p in {**self.participants, **current}.items()}
        return {"joins": self.joins, "holds": self.holds, "hold_s": round(self.hold_s, 3),
                "max_hold_s": round(self.max_hold_s, 4), "misses": self.misses,
                "unseen": self.unseen, "participants": parts}
