"""The Python client of quadsil's Zenoh interface (docs/telemetry.md).

    with Vehicle("v0") as v:                      # client session to tcp/127.0.0.1:7447
        v.fly("circle")                           # start, wait for "completed"
        for msg in v.telemetry("state", limit=10):  # decoded messages; atelemetry for asyncio
            print(msg["t"], msg["pos_enu_m"])

:meth:`Vehicle.fly` waits on simulated time: it asks for the mission status each time the
simulated clock (``status``/``events`` topics) has advanced by ``poll_sim_s``, or once per wall
second without telemetry; its timeout is in simulated seconds, so any real-time factor waits
alike. A wall-clock ``stall_s`` guards against a stopped clock. Requests raise
:class:`MissionError` on an error reply and :class:`NoServerError` when nobody answers (also
what a request denied by a router's access control gets). Across hosts:
``Vehicle("v0", "tls/HOST:7447", allow_remote=True, security="me.toml")`` (mutual TLS).
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import functools
import json
import logging
import math
import queue
import time
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import Any

import zenoh

from quadsil.bridge.zenoh.mission_service import (
    EXTERNAL,
    JSON_ENCODING,
    MissionState,
    Request,
    mission_key,
    reference_in_key,
    reference_payload,
)
from quadsil.bridge.zenoh.security import (
    ZenohSecurity,
    load_security,
)
from quadsil.bridge.zenoh.session import (
    DEFAULT_ENDPOINT,
    SessionMode,
    open_session,
    zenoh_error_text,
)
from quadsil.bridge.zenoh.telemetry_schema import (
    SchemaError,
    Topic,
    decode,
    topic_key,
)

log = logging.getLogger(__name__)

#: Mission seconds allowed beyond a mission's own duration (settling, landing).
FLY_MARGIN_S = 60.0
#: Wall seconds a mission may stay "starting" (the node loads its kernels, connects, arms).
START_TIMEOUT_S = 120.0


class MissionError(RuntimeError):
    """A mission request was refused or a mission failed; ``reason`` says why."""

    def __init__(self, reason: str, status: dict | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.status = status


class MissionTimeoutError(MissionError, TimeoutError):
    """A mission did not reach the awaited state within a bound (the reason names it)."""


def _overdue(
    status: dict,
    sim_s: float,
    wall_s: float,
    stalled_s: float,
    timeout_sim_s: float | None,
    mission_timeout_s: float | None,
    start_timeout_s: float | None,
    stall_s: float,
) -> str | None:
    """Which bound of :meth:`Vehicle.wait` the mission is past, in words; None if none."""
    if timeout_sim_s is not None and sim_s > timeout_sim_s:
        return f"{timeout_sim_s:g} simulated seconds passed"
    mission_t = status.get("mission_t")
    if (mission_timeout_s is not None and isinstance(mission_t, (int, float))
            and mission_t > mission_timeout_s):  # fmt: skip
        return f"still {status.get('state')} after {mission_timeout_s:g} s of mission time"
    if (start_timeout_s is not None and status.get("state") == MissionState.STARTING.value
            and wall_s > start_timeout_s):  # fmt: skip
        return f"still starting after {start_timeout_s:g} s of wall time"
    if stalled_s > stall_s:
        return f"simulated time stood still for {stall_s:g} s of wall time"
    return None


class NoServerError(MissionError):
    """Nobody answered on ``quadsil/<vehicle>/mission/*``."""


def _topic_name(topic: Topic | str) -> str:
    return topic.value if isinstance(topic, Topic) else str(topic)


def mission_duration_s(mission: str, params: dict[str, Any]) -> float | None:
    """A paper mission's duration (missions.references), or params["duration_s"]."""
    if "duration_s" in params:
        return float(params["duration_s"])
    from quadsil.model.reference_layout import (
        DURATION_S,
        mission_from_name,
    )

    try:
        return DURATION_S[mission_from_name(mission)]
    except ValueError:
        return None


class _TopicReader:
    """What :meth:`Vehicle.telemetry` and :meth:`Vehicle.atelemetry` do with each payload:
    decode it, skip (and log) one of another schema, count towards ``limit``."""

    def __init__(
        self, vehicle: str, topic: Topic | str, timeout_s: float | None, limit: int | None
    ) -> None:
        self.vehicle = vehicle
        self.topic = _topic_name(topic)
        self.timeout_s = timeout_s
        self.limit = limit
        self.n = 0

    def more(self) -> bool:
        return self.limit is None or self.n < self.limit

    def timed_out(self) -> TimeoutError:
        return TimeoutError(f"no {self.topic} message from {self.vehicle} in {self.timeout_s:g} s")

    def take(self, data: bytes) -> dict | None:
        """The decoded message, or None when it is skipped."""
        try:
            msg = decode(data)
        except SchemaError as exc:
            log.warning("%s %s: %s", self.vehicle, self.topic, exc)
            return None
        self.n += 1
        return msg


class Vehicle:
    """One vehicle's mission interface and telemetry (module doc).

    ``session`` shares an open session (several vehicles in one script); otherwise a client
    session to ``connect`` is opened and closed with the vehicle. ``security`` (a
    ZenohSecurity or the path of a security file) gives it TLS files and user/password.
    """

    def __init__(
        self,
        name: str = "v0",
        connect: str = DEFAULT_ENDPOINT,
        *,
        session: zenoh.Session | None = None,
        timeout_s: float = 5.0,
        allow_remote: bool = False,
        security: ZenohSecurity | str | Path | None = None,
    ) -> None:
        self.name = name
        self.timeout_s = float(timeout_s)
        self._own_session = session is None
        if isinstance(security, (str, Path)):
            security = load_security(security)
        if session is None:
            try:
                session = open_session(mode=SessionMode.CLIENT, connect=[connect],
                                       allow_remote=allow_remote, security=security)  # fmt: skip
            except zenoh.ZError as exc:
                raise NoServerError(
                    f"no quadsil Zenoh session at {connect} (is `quadsil up` running?): "
                    f"{zenoh_error_text(exc)}"
                ) from None
        self.session = session
        self._ref_pub: zenoh.Publisher | None = None
        self._closed = False

    # ------------------------------------------------------------------ requests
    def _request(self, request: Request, body: dict | None = None) -> dict:
        key = mission_key(self.name, request)
        payload = None if body is None else json.dumps(body, allow_nan=False).encode()
        replies = self.session.get(key, payload=payload, timeout=self.timeout_s)
        for reply in replies:
            if reply.ok is not None:
                return json.loads(reply.ok.payload.to_bytes())
            err = reply.err.payload.to_bytes()
            try:
                reason = json.loads(err).get("error", err.decode(errors="replace"))
            except (ValueError, AttributeError):
                reason = err.decode(errors="replace")
            raise MissionError(f"{self.name} {request.value}: {reason}")
        raise NoServerError(
            f"no answer on {key} within {self.timeout_s:g} s (is the vehicle's offboard node "
            "up? does the router's access control grant this request?)"
        )

    def start(self, mission: str, **params: Any) -> dict:
        """Start ``mission`` (a name or "external") with parameters; the status after."""
        return self._request(Request.START, {"mission": mission, **params})

    def stop(self) -> dict:
        return self._request(Request.STOP)

    def status(self) -> dict:
        """{"state", "mission", "t", ...} (module zenoh_missions)."""
        return self._request(Request.STATUS)

    def start_external(self, **params: Any) -> dict:
        """Start following samples sent with :meth:`send_reference`."""
        return self.start(EXTERNAL, **params)

    def send_reference(self, sample: Any) -> None:
        """Send one reference sample (a ReferenceSample or its dict) to ``reference/in``."""
        if self._ref_pub is None:
            self._ref_pub = self.session.declare_publisher(
                reference_in_key(self.name),
                encoding=JSON_ENCODING,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
        body = reference_payload(sample)
        self._ref_pub.put(json.dumps(body, allow_nan=False).encode())

    # ------------------------------------------------------------------ waiting
    def wait(
        self,
        states: tuple[MissionState, ...] = (MissionState.COMPLETED, MissionState.FAILED),
        timeout_sim_s: float | None = None,
        poll_sim_s: float = 0.5,
        stall_s: float = 20.0,
        mission_timeout_s: float | None = None,
        start_timeout_s: float | None = None,
    ) -> dict:
        """Wait until the mission state is one of ``states``; the last status.

        Bounds, each raising :class:`MissionTimeoutError`: ``timeout_sim_s`` simulated seconds
        from now; ``mission_timeout_s`` seconds of mission time (the status's ``mission_t``);
        ``start_timeout_s`` wall seconds in ``starting`` (the node loads, connects and arms on
        the wall clock); ``stall_s`` wall seconds without the simulated clock advancing. Every
        bound asks for the status once more before it raises, so an end that came meanwhile is
        never missed.
        """
        wanted = {s.value for s in states}
        wake: queue.SimpleQueue[tuple[float, bool]] = queue.SimpleQueue()
        events_key = topic_key(self.name, Topic.EVENTS)

        def on_sample(sample: zenoh.Sample) -> None:
            try:
                t = json.loads(sample.payload.to_bytes()).get("t")
            except (ValueError, AttributeError):
                return
            if isinstance(t, (int, float)) and math.isfinite(t):
                wake.put((float(t), str(sample.key_expr) == events_key))

        subs = [
            self.session.declare_subscriber(topic_key(self.name, topic), on_sample)
            for topic in (Topic.STATUS, Topic.EVENTS)
        ]
        try:
            status = self.status()
            t0 = float(status.get("t") or 0.0)
            wall0 = time.monotonic()
            last_t, last_query_t, last_advance = t0, t0, wall0
            while status.get("state") not in wanted:
                try:
                    t, is_event = wake.get(timeout=1.0)
                    if not is_event and last_query_t <= t < last_t + poll_sim_s:
                        continue
                except queue.Empty:
                    pass
                status = self.status()
                t = float(status.get("t") or last_t)
                last_query_t = t
                now = time.monotonic()
                if t > last_t:
                    last_t, last_advance = t, now
                overdue = _overdue(status, last_t - t0, now - wall0, now - last_advance,
                                   timeout_sim_s, mission_timeout_s, start_timeout_s, stall_s)
                if overdue:
                    status = self.status()  # an end that came meanwhile wins
                    if status.get("state") in wanted:
                        break
                    raise MissionTimeoutError(
                        f"{self.name}: mission not {'/'.join(sorted(wanted))}: {overdue} "
                        f"(state {status.get('state')}, phase {status.get('phase', '-')}, "
                        f"t = {float(status.get('t') or last_t):.3f} s)", status
                    )
            return status
        finally:
            for s in subs:
                s.undeclare()

    def fly(
        self,
        mission: str,
        *,
        timeout_sim_s: float | None = None,
        poll_sim_s: float = 0.5,
        stall_s: float = 20.0,
        start_timeout_s: float = START_TIMEOUT_S,
        **params: Any,
    ) -> dict:
        """Start ``mission`` and wait until it completes; the final status.

        MissionError if it is refused, ends "failed" or does not end in time: the mission may
        run its duration plus :data:`FLY_MARGIN_S` of mission time (``timeout_sim_s``
        replaces that bound), and stay ``starting`` for ``start_timeout_s`` wall seconds.
        """
        self.start(mission, **params)
        mission_timeout_s = None
        if timeout_sim_s is None:
            duration = mission_duration_s(mission, params)
            mission_timeout_s = None if duration is None else duration + FLY_MARGIN_S
        status = self.wait(timeout_sim_s=timeout_sim_s, poll_sim_s=poll_sim_s, stall_s=stall_s,
                           mission_timeout_s=mission_timeout_s, start_timeout_s=start_timeout_s)
        if status.get("state") == MissionState.FAILED.value:
            raise MissionError(
                f"{self.name}: mission {mission} failed: {status.get('reason', '')}", status
            )
        return status

    async def afly(self, mission: str, **kwargs: Any) -> dict:
        """:meth:`fly` for asyncio, in a thread of its own (the loop stays free, and any number
        of vehicles fly at once: the loop's default pool would hold all but a few back)."""
        loop = asyncio.get_running_loop()
        pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix=f"{self.name}-fly")
        try:
            return await loop.run_in_executor(pool, functools.partial(self.fly, mission, **kwargs))
        finally:
            pool.shutdown(wait=False)

    # ------------------------------------------------------------------ telemetry
    def telemetry(
        self,
        topic: Topic | str,
        timeout_s: float | None = None,
        limit: int | None = None,
        maxsize: int = 10_000,
        latest: bool = False,
    ) -> Iterator[dict]:
        """Decoded messages of ``quadsil/<vehicle>/<topic>`` as they come (sync).

        Stops after ``limit`` messages; TimeoutError after ``timeout_s`` wall seconds without
        one. Messages of another schema major version are skipped (logged). When more than
        ``maxsize`` wait unread, the newest are dropped. With ``latest``, only the newest
        message is kept: a slow reader skips what it missed instead of falling behind (what
        a loop that answers telemetry with setpoints wants).
        """
        q: queue.Queue[bytes] = queue.Queue(1 if latest else maxsize)

        def on_sample(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            while True:
                try:
                    q.put_nowait(data)
                    return
                except queue.Full:
                    if not latest:
                        return
                    with contextlib.suppress(queue.Empty):
                        q.get_nowait()

        reader = _TopicReader(self.name, topic, timeout_s, limit)
        with self._subscribed(topic, on_sample):
            while reader.more():
                try:
                    data = q.get(timeout=timeout_s)
                except queue.Empty:
                    raise reader.timed_out() from None
                msg = reader.take(data)
                if msg is not None:
                    yield msg

    async def atelemetry(
        self,
        topic: Topic | str,
        timeout_s: float | None = None,
        limit: int | None = None,
        maxsize: int = 10_000,
    ) -> AsyncIterator[dict]:
        """``async for`` variant of :meth:`telemetry`."""
        loop = asyncio.get_running_loop()
        q: asyncio.Queue[bytes] = asyncio.Queue(maxsize)

        def put(data: bytes) -> None:
            with contextlib.suppress(asyncio.QueueFull):
                q.put_nowait(data)

        def on_sample(sample: zenoh.Sample) -> None:
            data = sample.payload.to_bytes()
            with contextlib.suppress(RuntimeError):  # loop closed
                loop.call_soon_threadsafe(put, data)

        reader = _TopicReader(self.name, topic, timeout_s, limit)
        with self._subscribed(topic, on_sample):
            while reader.more():
                try:
                    data = await asyncio.wait_for(q.get(), timeout_s)
                except TimeoutError:
                    raise reader.timed_out() from None
                msg = reader.take(data)
                if msg is not None:
                    yield msg

    @contextlib.contextmanager
    def _subscribed(self, topic: Topic | str, on_sample: Any) -> Iterator[None]:
        """``quadsil/<vehicle>/<topic>`` subscribed to ``on_sample`` for the with-block."""
        sub = self.session.declare_subscriber(topic_key(self.name, _topic_name(topic)), on_sample)
        try:
            yield
        finally:
            sub.undeclare()

    # ------------------------------------------------------------------ lifetime
    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._ref_pub is not None:
            with contextlib.suppress(zenoh.ZError):
                self._ref_pub.undeclare()
            self._ref_pub = None
        if self._own_session:
            self.session.close()

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    async def __aenter__(self) -> Vehicle:
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()
