"""Telemetry out: one :class:`TelemetryPublisher` per vehicle on ``quadsil/<vehicle>/<topic>``.

Rates are limited per topic on simulated time (the ``t`` of every sample), so any real-time
factor publishes the same samples: a topic at f Hz is sent at the first call with
``t >= t_due``, then ``t_due`` advances by exactly 1/f; a jump of more than a period (or back)
restarts the schedule at ``t``. ``events`` are not rate limited. A topic no subscriber
matches is neither built (payloads may be zero-argument callables) nor serialised.

The simulation never waits for a subscriber: a sample is built and encoded in the caller's
step, then handed to a sender thread that puts it (a put can wait, the hand-over never does;
why: docs/telemetry.md). Beyond :data:`MAX_PENDING` waiting messages new ones are dropped and
counted (``dropped``). High-rate topics use congestion control DROP, status and events BLOCK.
Called from one thread (the step loop); zenoh's threads only store the matching flags.
"""

from __future__ import annotations

import contextlib
import logging
import math
import queue
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

import zenoh

from quadsil.bridge.zenoh.telemetry_schema import (
    DEFAULT_RATES_HZ,
    HIGH_RATE_TOPICS,
    SCHEMA_VERSION,
    Event,
    Severity,
    Topic,
    encode,
    to_message,
    topic_key,
)

log = logging.getLogger(__name__)

#: Slack when comparing simulated times (float sums of steps).
_EPS_S = 1e-6

JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON.with_schema(SCHEMA_VERSION)
#: Messages waiting for the sender thread before new ones are dropped (about 1 s of every
#: topic at the default rates at 1x; seconds of backlog are of no use to anyone).
MAX_PENDING = 512
#: Wall seconds :meth:`TelemetryPublisher.close` waits for the sender to put what is queued.
CLOSE_WAIT_S = 2.0


def parse_rates(rates: Mapping[Topic | str, float] | None) -> dict[Topic, float]:
    """Default rates overridden by ``rates`` (Hz; 0 disables a topic). ValueError if bad."""
    out = dict(DEFAULT_RATES_HZ)
    for key, hz in (rates or {}).items():
        topic = _topic(key)
        out[topic] = _check_hz(topic, hz)
    return out


def _topic(key: Topic | str) -> Topic:
    try:
        topic = key if isinstance(key, Topic) else Topic(str(key))
    except ValueError:
        choices = ", ".join(t.value for t in Topic if t is not Topic.EVENTS)
        raise ValueError(f"unknown telemetry topic {key!r} (choose from {choices})") from None
    if topic is Topic.EVENTS:
        raise ValueError("events are not rate limited")
    return topic


def _check_hz(topic: Topic, hz) -> float:
    hz = float(hz)
    if not (math.isfinite(hz) and hz >= 0.0):
        raise ValueError(f"rate of {topic.value} must be a finite number >= 0 (got {hz})")
    return hz


def parse_rate_items(items: Iterable[str]) -> dict[Topic, float]:
    """``TOPIC=HZ`` items (``--telemetry-rate truth=100``) as {topic: Hz}; ValueError naming
    the bad item (unknown topic, events, a rate that is not a finite number >= 0)."""
    out: dict[Topic, float] = {}
    for item in items:
        name, sep, value = str(item).partition("=")
        if not sep:
            raise ValueError(f"telemetry rate {item!r} is not TOPIC=HZ")
        try:
            hz = float(value)
        except ValueError:
            raise ValueError(f"telemetry rate {item!r}: {value!r} is not a number") from None
        topic = _topic(name.strip())
        out[topic] = _check_hz(topic, hz)
    return out


def with_rate_overrides(
    base: Mapping[Topic | str, float], overrides: Mapping[Topic, float] | None
) -> dict[Topic, float]:
    """A process's rates (``base`` over the defaults) with ``overrides`` applied to the topics
    it publishes; a topic ``base`` turns off (0 Hz: another process publishes it) stays off."""
    rates = parse_rates(base)
    for topic, hz in (overrides or {}).items():
        if rates.get(topic, 0.0) > 0.0:
            rates[topic] = hz
    return rates


class RateLimiter:
    """The per-topic schedule on simulated time (module doc)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz if rate_hz > 0 else math.inf
        self.next_due: float | None = None
        self.last_t: float | None = None

    def due(self, t: float) -> bool:
        if self.period_s == math.inf:
            return False
        if self.next_due is None or (self.last_t is not None and t < self.last_t):
            return True
        return t >= self.next_due - _EPS_S

    def take(self, t: float) -> bool:
        """True (and advance the schedule) if a sample at t is due."""
        due = self.due(t)
        if due:
            restart = (
                self.next_due is None
                or (self.last_t is not None and t < self.last_t)
                or t - self.next_due >= self.period_s - _EPS_S
            )
            self.next_due = t + self.period_s if restart else self.next_due + self.period_s
        self.last_t = t
        return due


class TelemetryPublisher:
    """Publishes one vehicle's telemetry (module doc)."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle: str = "v0",
        rates: Mapping[Topic | str, float] | None = None,
    ) -> None:
        self.vehicle = vehicle
        self.rates = parse_rates(rates)
        self._session = session
        self._limiters = {topic: RateLimiter(hz) for topic, hz in self.rates.items()}
        self._pubs: dict[Topic, zenoh.Publisher] = {}
        self._listeners: list[Any] = []
        self._matching: dict[Topic, bool] = {}
        self.sent: dict[Topic, int] = dict.fromkeys(Topic, 0)
        #: Messages dropped because the sender thread was MAX_PENDING behind.
        self.dropped = 0
        #: CPU seconds the caller spent building, encoding and queueing messages (the cost of
        #: being listened to; a sample not due or not listened to is only a rate check).
        self.busy_s = 0.0
        self._queue: queue.Queue = queue.Queue(MAX_PENDING)
        self._sender: threading.Thread | None = None
        for topic in Topic:
            if topic is not Topic.EVENTS and self.rates.get(topic, 0.0) <= 0.0:
                continue
            drop = topic in HIGH_RATE_TOPICS
            pub = session.declare_publisher(
                topic_key(vehicle, topic),
                encoding=JSON_ENCODING,
                congestion_control=(
                    zenoh.CongestionControl.DROP if drop else zenoh.CongestionControl.BLOCK
                ),
                priority=zenoh.Priority.DATA if drop else zenoh.Priority.DATA_HIGH,
            )
            self._pubs[topic] = pub
            self._matching[topic] = bool(pub.matching_status.matching)
            self._listeners.append(pub.declare_matching_listener(self._on_matching(topic)))
        self._closed = False

    def _on_matching(self, topic: Topic) -> Callable[[Any], None]:
        def callback(status) -> None:
            self._matching[topic] = bool(status.matching)

        return callback

    def listened(self, topic: Topic) -> bool:
        """Whether some subscriber matches ``topic`` now."""
        return self._matching.get(topic, False)

    def due(self, topic: Topic, t: float) -> bool:
        """Whether :meth:`publish` at t would send ``topic`` (someone listens, rate allows)."""
        lim = self._limiters.get(topic)
        return lim is not None and self.listened(topic) and lim.due(t)

    def publish(self, topic: Topic, t: float, payload: Any) -> bool:
        """Send ``payload`` (a schema dataclass, a mapping, or a callable returning one) on
        ``topic`` at simulated time t if its rate allows; True if sent. Events always go."""
        if self._closed:
            return False
        if topic is Topic.EVENTS:
            return self._put(topic, t, payload)
        lim = self._limiters.get(topic)
        if lim is None or not lim.take(t):
            return False
        if not self._matching.get(topic, False):
            return False
        return self._put(topic, t, payload)

    def event(
        self,
        t: float,
        kind: str,
        text: str = "",
        severity: Severity = Severity.INFO,
        data: dict | None = None,
    ) -> bool:
        """Publish one event (not rate limited)."""
        return self.publish(Topic.EVENTS, t, Event(kind, text, severity, data))

    def _put(self, topic: Topic, t: float, payload: Any) -> bool:
        start = time.thread_time()
        try:
            if callable(payload):
                payload = payload()
            data = encode(to_message(t, payload))
        except (TypeError, ValueError) as exc:
            log.warning("%s sample at t=%.3f not published: %s", topic.value, t, exc)
            return False
        try:
            if self._sender is None:
                self._sender = threading.Thread(
                    target=self._send_loop, name=f"telemetry-{self.vehicle}", daemon=True
                )
                self._sender.start()
            self._queue.put_nowait((topic, data))
        except queue.Full:
            self.dropped += 1
            if self.dropped == 1 or self.dropped % 1000 == 0:
                log.warning("%s: a subscriber does not keep up: %d telemetry messages dropped",
                            self.vehicle, self.dropped)  # fmt: skip
            return False
        finally:
            self.busy_s += time.thread_time() - start
        self.sent[topic] += 1
        return True

    def _send_loop(self) -> None:
        """The sender thread: put every queued message, in order, until the None sentinel."""
        while True:
            item = self._queue.get()
            if item is None:
                return
            topic, data = item
            pub = self._pubs.get(topic)
            if pub is None:
                continue
            try:
                pub.put(data)
            except zenoh.ZError as exc:
                log.warning("%s put failed: %s", topic.value, exc)

    def close(self) -> None:
        """Undeclare the publishers (the session stays open: its owner closes it)."""
        if self._closed:
            return
        self._closed = True
        if self._sender is not None:  # let it put what is queued (bounded: it may be stuck)
            deadline = time.monotonic() + CLOSE_WAIT_S
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=CLOSE_WAIT_S)
            self._sender.join(max(0.0, deadline - time.monotonic()))
            if self._sender.is_alive():
                log.warning("%s: telemetry sender still busy after %g s; closing anyway",
                            self.vehicle, CLOSE_WAIT_S)  # fmt: skip
        sent = {t.value: n for t, n in self.sent.items() if n}
        log.info("%s: %d messages %s, %d dropped, %.3f s publishing", self.vehicle,
                 sum(sent.values()), sent, self.dropped, self.busy_s)  # fmt: skip
        for obj in [*self._listeners, *self._pubs.values()]:
            try:
                obj.undeclare()
            except zenoh.ZError as exc:  # session already closed
                log.debug("undeclare: %s", exc)
        self._listeners.clear()
        self._pubs.clear()

    def __enter__(self) -> TelemetryPublisher:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
