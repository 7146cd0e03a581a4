"""Deadline accounting of a real-time step loop (``quadsil vehicle --realtime``, ``up``).

Step k of a loop with period P is released at r_k = t0 + k P on the monotonic clock and is
due at d_k = r_k + P. For the HIL vehicle a step's work is the vehicle's (physics of the
previous step, sending the sensors) and the autopilot's (reading them, one core step,
answering); it is complete when the answer arrives (kernel receive time of the TCP segment).
A step whose answer arrives after d_k, or never, is a *missed deadline*; it is counted, and
how late it was goes into a histogram. A loop that falls so far behind that it re-anchors
its clock counts every period it skipped as missed too (``dropped``): nothing is absorbed.

:class:`DeadlineMonitor` keeps the counts and fixed-bin histograms (O(1) per step, bounded
memory), :func:`summary` turns a (possibly windowed: :func:`window`) stats dict into the
figures that are printed (p50/p99/max of response time, p99/max of lateness).
"""

from __future__ import annotations

import collections
import math

SCHEMA = "quadsil.deadlines/1"
#: Histogram bins: FINE_BINS of BIN_S (to 100 ms), then COARSE_BINS of COARSE_S (to 10 s);
#: the last bin holds everything beyond.
BIN_S = 50e-6
FINE_BINS = 2000
COARSE_S = 10e-3
COARSE_BINS = 990
BINS = FINE_BINS + COARSE_BINS
_FINE_END_S = FINE_BINS * BIN_S


def _bin(x_s: float) -> int:
    if x_s <= 0.0:
        return 0
    if x_s < _FINE_END_S:
        return int(x_s / BIN_S)
    return min(BINS - 1, FINE_BINS + int((x_s - _FINE_END_S) / COARSE_S))


def _upper_edge_s(i: int) -> float:
    if i < FINE_BINS:
        return (i + 1) * BIN_S
    return _FINE_END_S + (i - FINE_BINS + 1) * COARSE_S
#: Steps still waiting for an answer beyond this many are given up (counted missed).
MAX_PENDING = 250


class Histogram:
    """Counts of non-negative durations in ``BIN_S`` bins, with the exact maximum. Only the
    bins that were hit are kept (``counts``: bin index -> count), so that a snapshot costs
    what the hits spread over, not the ``BINS`` slots: a real-time vehicle takes one every
    second, between two of its steps."""

    __slots__ = ("counts", "n", "max_s")

    def __init__(self) -> None:
        self.counts: dict[int, int] = {}
        self.n = 0
        self.max_s = 0.0

    def add(self, x_s: float) -> None:
        i = _bin(x_s)
        counts = self.counts
        counts[i] = counts.get(i, 0) + 1
        self.n += 1
        if x_s > self.max_s:
            self.max_s = x_s

    def to_json(self) -> dict:
        """Sparse form: {"n", "max_s", "bins": {index: count}}, bins in ascending order."""
        counts = self.counts
        return {"n": self.n, "max_s": self.max_s,
                "bins": {str(i): counts[i] for i in sorted(counts)}}  # fmt: skip


def _hist_sub(a: dict, b: dict | None) -> dict:
    """Histogram of the interval between two snapshots; its max is the upper edge of its
    highest bin (within a bin width), or the overall max when that bin is the last one."""
    if not b:
        return a
    bins = {k: c - b["bins"].get(k, 0) for k, c in a["bins"].items()}
    bins = {k: c for k, c in bins.items() if c}
    top = max((int(k) for k in bins), default=-1)
    if top < 0:
        max_s = 0.0
    else:
        max_s = a["max_s"] if top >= BINS - 1 else min(a["max_s"], _upper_edge_s(top))
    return {"n": a["n"] - b["n"], "max_s": max_s, "bins": bins}


def quantile_s(hist: dict, q: float) -> float:
    """Upper edge of the bin holding quantile ``q`` of a sparse histogram (NaN when empty)."""
    n = hist["n"]
    if n <= 0:
        return math.nan
    want = q * n
    seen = 0
    for k in sorted(hist["bins"], key=int):
        seen += hist["bins"][k]
        if seen >= want:
            return min(_upper_edge_s(int(k)), hist["max_s"]) if int(k) < BINS - 1 else hist["max_s"]
    return hist["max_s"]


class DeadlineMonitor:
    """Per-step deadline accounting (see module doc). Times are monotonic seconds."""

    def __init__(self, period_s: float) -> None:
        self.period_s = period_s
        self.steps = 0  # steps resolved (answered or given up)
        self.missed = 0  # of which late or never answered
        self.unanswered = 0  # of the missed: given up without an answer
        self.dropped = 0  # periods skipped when the loop re-anchored (also in missed)
        self.response = Histogram()  # completion - release, every answered step
        self.lateness = Histogram()  # completion - deadline, missed steps
        self.wake = Histogram()  # the loop's own wake-up lateness (actual - planned release)
        self._pending: collections.deque = collections.deque()

    def sent(self, t_usec: int, release_s: float) -> None:
        """The sensors for ``t_usec`` went out for the step released at ``release_s``."""
        p = self._pending
        p.append((t_usec, release_s))
        if len(p) > MAX_PENDING:
            _t, r = p.popleft()
            self._miss(r + MAX_PENDING * self.period_s, r + self.period_s, answered=False)

    def woke(self, late_s: float) -> None:
        self.wake.add(late_s)

    def answered(self, t_usec: int, arrival_s: float) -> None:
        """An answer for ``t_usec`` arrived at ``arrival_s``: it completes every step sent up
        to ``t_usec``."""
        p = self._pending
        period = self.period_s
        while p and p[0][0] <= t_usec:
            _t, r = p.popleft()
            resp = arrival_s - r
            self.response.add(resp)
            if resp > period:
                self._miss(arrival_s, r + period, answered=True)
            else:
                self.steps += 1

    def _miss(self, when_s: float, deadline_s: float, answered: bool) -> None:
        self.steps += 1
        self.missed += 1
        if not answered:
            self.unanswered += 1
        self.lateness.add(when_s - deadline_s)

    def skipped(self, periods: int) -> None:
        """The loop re-anchored its clock, skipping ``periods`` releases: all missed."""
        self.steps += periods
        self.missed += periods
        self.dropped += periods

    def reset_link(self) -> None:
        """A new connection: steps still waiting are not the new autopilot's."""
        self._pending.clear()

    def to_json(self) -> dict:
        return {
            "schema": SCHEMA,
            "period_s": self.period_s,
            "steps": self.steps,
            "missed": self.missed,
            "unanswered": self.unanswered,
            "dropped": self.dropped,
            "response": self.response.to_json(),
            "lateness": self.lateness.to_json(),
            "wake": self.wake.to_json(),
        }


def window(now: dict, before: dict | None) -> dict:
    """The stats of the interval between two :meth:`DeadlineMonitor.to_json` snapshots."""
    if not before:
        return now
    out = dict(now)
    for k in ("steps", "missed", "unanswered", "dropped"):
        out[k] = now[k] - before[k]
    for k in ("response", "lateness", "wake"):
        out[k] = _hist_sub(now[k], before[k])
    return out


def summary(stats: dict) -> dict:
    """Figures of a stats dict: counts, missed fraction, response and lateness in ms."""
    steps = stats["steps"]
    ms = 1e3
    return {
        "steps": steps,
        "missed": stats["missed"],
        "missed_fraction": stats["missed"] / steps if steps else math.nan,
        "unanswered": stats["unanswered"],
        "dropped": stats["dropped"],
        "response_p50_ms": quantile_s(stats["response"], 0.50) * ms,
        "response_p99_ms": quantile_s(stats["response"], 0.99) * ms,
        "response_max_ms": stats["response"]["max_s"] * ms,
        "late_p99_ms": quantile_s(stats["lateness"], 0.99) * ms,
        "late_max_ms": stats["lateness"]["max_s"] * ms,
        "wake_p99_ms": quantile_s(stats["wake"], 0.99) * ms,
        "wake_max_ms": stats["wake"]["max_s"] * ms,
    }


def format_summary(name: str, s: dict) -> str:
    """One line: 'vehicle 0: 5000 steps, 3 missed (0.06 %), response p50 ... ms'."""
    if not s["steps"]:
        return f"{name}: no steps answered yet"
    line = (f"{name}: {s['steps']} steps, {s['missed']} missed ({100 * s['missed_fraction']:.2f} %)"
            f", response p50 {s['response_p50_ms']:.2f} / p99 {s['response_p99_ms']:.2f} / max "
            f"{s['response_max_ms']:.1f} ms")  # fmt: skip
    if s["missed"]:
        line += f", late p99 {s['late_p99_ms']:.2f} / max {s['late_max_ms']:.1f} ms"
        if s["unanswered"] or s["dropped"]:
            line += f" ({s['unanswered']} unanswered, {s['dropped']} dropped)"
    return line
