"""The mission interface over Zenoh (docs/telemetry.md, "Missions").

Queryables on ``quadsil/<vehicle>/mission/``: ``start`` (payload ``{"mission": NAME,
...parameters}``, or ``"external"`` to follow ``reference/in``; replies the status after),
``stop`` (the handler decides how) and ``status`` (``{"state": "idle"|"starting"|"running"|
"completed"|"failed", "mission", "t", ...}``). A subscriber on ``reference/in`` takes external
samples (``{"t", "pos_enu_m", "vel_enu_m_s"?, ...}``, world ENU, SI, missing derivatives zero)
as :class:`quadsil.missions.references.ReferenceSample`; malformed ones are counted and dropped.

Replies are JSON with ``"schema": "quadsil.mission/1"``, carrying the queryable's own key. Bad
input (malformed or too deep JSON, wrong or non-finite parameters, a handler ``ValueError``)
gets ``reply_err`` ``{"schema", "request", "error"}`` and leaves the handler's state alone;
``start``/``stop`` refuse wildcard queries. The :class:`MissionHandler` is called from zenoh's
threads one call at a time (default) or, with ``poll_mode=True``, only inside
:meth:`MissionServer.poll` on the owner's thread.
"""

from __future__ import annotations

import enum
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
import zenoh

from quadsil.bridge.zenoh.telemetry_schema import (
    to_plain,
    topic_key,
)
from quadsil.missions.references import ReferenceSample

log = logging.getLogger(__name__)

MISSION_SCHEMA_VERSION = "quadsil.mission/1"
EXTERNAL = "external"
JSON_ENCODING = zenoh.Encoding.APPLICATION_JSON.with_schema(MISSION_SCHEMA_VERSION)


class MissionState(enum.Enum):
    IDLE = "idle"
    STARTING = "starting"
    RUNNING = "running"
    COMPLETED = "completed"
    FAILED = "failed"


class Request(enum.Enum):
    START = "start"
    STOP = "stop"
    STATUS = "status"


def mission_key(vehicle: str, request: Request | str) -> str:
    name = request.value if isinstance(request, Request) else str(request)
    return topic_key(vehicle, f"mission/{name}")


def reference_in_key(vehicle: str) -> str:
    return topic_key(vehicle, "reference/in")


class MissionHandler(Protocol):
    """What the offboard node implements for :class:`MissionServer`."""

    def start(self, name: str, params: dict[str, Any]) -> None:
        """Start mission ``name`` (or "external") with ``params``; ValueError(reason) to refuse
        (unknown mission or parameter, vehicle not ready, already running) without any
        change of state."""

    def stop(self) -> None:
        """Stop the running mission; ValueError(reason) if there is nothing to stop."""

    def status(self) -> dict[str, Any]:
        """At least {"state": MissionState value, "mission": name or None, "t": sim seconds}."""

    def external_reference(self, sample: ReferenceSample) -> None:
        """One reference sample from ``reference/in``; ValueError(reason) to drop it."""


# --------------------------------------------------------------------------- parsing
class RequestError(ValueError):
    """A request is malformed; the message is the reason sent back."""


#: Deepest list nesting a start parameter may have (a list of lists is two).
MAX_PARAM_DEPTH = 4
#: Longest reason sent back in an error reply (a reason may quote the request).
MAX_REASON_CHARS = 500


def _finite_number(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise RequestError(f"{name} must be a number (got {type(v).__name__})")
    try:
        x = float(v)  # an integer beyond the float range (JSON allows any) overflows
    except OverflowError:
        raise RequestError(
            f"{name} must be finite (got an integer beyond the float range)"
        ) from None
    if not math.isfinite(x):
        raise RequestError(f"{name} must be finite (got {x})")
    return x


def _check_param(name: str, v: Any, depth: int = 0) -> Any:
    if isinstance(v, (bool, str)):
        return v
    if isinstance(v, (int, float)):
        _finite_number(f"parameter {name!r}", v)
        return v
    if isinstance(v, list):
        if depth >= MAX_PARAM_DEPTH:
            raise RequestError(f"parameter {name!r} nests lists deeper than {MAX_PARAM_DEPTH}")
        return [_check_param(f"{name}[{i}]", x, depth + 1) for i, x in enumerate(v)]
    raise RequestError(
        f"parameter {name!r} must be a number, boolean, string or list (got {type(v).__name__})"
    )


def _json_object(data: bytes | None, what: str, required: bool) -> dict:
    if not data:
        if required:
            raise RequestError(f"{what} needs a JSON object payload")
        return {}
    try:
        obj = json.loads(data)
    except RecursionError:  # not a ValueError: deep nesting would read as a server fault
        raise RequestError("malformed JSON: nested too deeply") from None
    except ValueError as exc:  # JSONDecodeError, UnicodeDecodeError, integers too long
        raise RequestError(f"malformed JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise RequestError(f"{what} payload must be a JSON object (got {type(obj).__name__})")
    return obj


def parse_start(data: bytes | None) -> tuple[str, dict[str, Any]]:
    """(mission, parameters) of a start payload; RequestError with the reason otherwise."""
    obj = _json_object(data, "start", required=True)
    obj.pop("schema", None)
    name = obj.pop("mission", None)
    if name is None:
        raise RequestError('start needs "mission": a mission name or "external"')
    if not isinstance(name, str) or not name.strip():
        raise RequestError(f'"mission" must be a non-empty string (got {name!r})')
    params = {str(k): _check_param(str(k), v) for k, v in obj.items()}
    return name.strip().lower(), params


def _vector3(obj: dict, name: str, required: bool) -> np.ndarray:
    v = obj.get(name)
    if v is None:
        if required:
            raise RequestError(f"reference sample needs {name!r}")
        return np.zeros(3)
    if not isinstance(v, list) or len(v) != 3:
        raise RequestError(f"{name!r} must be a list of 3 numbers")
    return np.array([_finite_number(f"{name}[{i}]", x) for i, x in enumerate(v)])


def parse_reference(data: bytes | None) -> ReferenceSample:
    """A ReferenceSample from a ``reference/in`` payload; RequestError if malformed."""
    obj = _json_object(data, "reference sample", required=True)
    if "t" not in obj:
        raise RequestError("reference sample needs 't' (simulated seconds)")

    def scalar(name: str) -> float:
        return 0.0 if obj.get(name) is None else _finite_number(name, obj[name])

    return ReferenceSample(
        t=_finite_number("t", obj["t"]),
        pos_enu_m=_vector3(obj, "pos_enu_m", required=True),
        vel_enu_m_s=_vector3(obj, "vel_enu_m_s", required=False),
        acc_enu_m_s2=_vector3(obj, "acc_enu_m_s2", required=False),
        yaw_rad=scalar("yaw_rad"),
        yaw_rate_rad_s=scalar("yaw_rate_rad_s"),
        yaw_acc_rad_s2=scalar("yaw_acc_rad_s2"),
    )


def reference_payload(sample: ReferenceSample | dict) -> dict:
    """The JSON object of a reference sample (what :func:`parse_reference` reads)."""
    if isinstance(sample, dict):
        return sample
    return {
        "t": float(sample.t),
        "pos_enu_m": [float(x) for x in sample.pos_enu_m],
        "vel_enu_m_s": [float(x) for x in sample.vel_enu_m_s],
        "acc_enu_m_s2": [float(x) for x in sample.acc_enu_m_s2],
        "yaw_rad": float(sample.yaw_rad),
        "yaw_rate_rad_s": float(sample.yaw_rate_rad_s),
        "yaw_acc_rad_s2": float(sample.yaw_acc_rad_s2),
    }


def _encode(obj: dict) -> bytes:
    """Strict JSON; non-finite floats (e.g. an index never computed) become null."""
    return json.dumps(to_plain(obj), separators=(",", ":"), allow_nan=False).encode()


def _status_reply(status: dict) -> dict:
    out = {"schema": MISSION_SCHEMA_VERSION}
    out.update(status)
    state = out.get("state")
    if isinstance(state, MissionState):
        out["state"] = state.value
    return out


# --------------------------------------------------------------------------- server
class MissionServer:
    """Serves the mission queryables and ``reference/in`` of one vehicle (module doc)."""

    def __init__(
        self,
        session: zenoh.Session,
        vehicle: str,
        handler: MissionHandler,
        poll_mode: bool = False,
    ) -> None:
        self.vehicle = vehicle
        self.handler = handler
        self.poll_mode = poll_mode
        self._lock = threading.Lock()
        self.served: dict[str, int] = {r.value: 0 for r in Request}
        self.errors = 0
        self.references = 0
        self.bad_references = 0
        self._last_warn = 0.0
        self._entities: list[Any] = []
        self._queryables: dict[Request, Any] = {}
        for request in Request:
            handler_arg: Any = (
                zenoh.handlers.FifoChannel(64) if poll_mode else self._callback(request)
            )
            q = session.declare_queryable(mission_key(vehicle, request), handler_arg)
            self._queryables[request] = q
            self._entities.append(q)
        ref_arg: Any = zenoh.handlers.FifoChannel(1024) if poll_mode else self._on_reference
        self._ref_sub = session.declare_subscriber(reference_in_key(vehicle), ref_arg)
        self._entities.append(self._ref_sub)

    # ------------------------------------------------------------------ dispatch
    def _callback(self, request: Request) -> Callable[[zenoh.Query], None]:
        def callback(query: zenoh.Query) -> None:
            self._serve(request, query)

        return callback

    def poll(self) -> int:
        """Serve the queued requests and reference samples (poll mode); how many."""
        n = 0
        for request, q in self._queryables.items():
            while (query := q.try_recv()) is not None:
                self._serve(request, query)
                query.drop()
                n += 1
        while (sample := self._ref_sub.try_recv()) is not None:
            self._on_reference(sample)
            n += 1
        return n

    def _serve(self, request: Request, query: zenoh.Query) -> None:
        data = query.payload.to_bytes() if query.payload is not None else None
        key = mission_key(self.vehicle, request)
        with self._lock:
            if request is not Request.STATUS and str(query.key_expr) != key:
                # A wildcard (quadsil/v0/**, .../mission/*) reaches every queryable: browsing
                # or polling status that way must not start or stop a mission.
                self._reply_err(query, request, f"{request.value} must be addressed to {key} "
                                f"exactly (got {query.key_expr})")  # fmt: skip
                return
            try:
                reply = _encode(self._answer(request, data))
            except ValueError as exc:  # RequestError or the handler's refusal
                self._reply_err(query, request, str(exc))
                return
            except Exception as exc:  # a handler bug must not kill zenoh's thread
                log.exception("mission %s failed", request.value)
                self._reply_err(query, request, f"internal error: {exc}")
                return
            self.served[request.value] += 1
        try:
            # the queryable's own key: replies to a wildcard query stay apart (zenoh
            # consolidates replies by key)
            query.reply(key, reply, encoding=JSON_ENCODING)
        except (zenoh.ZError, ValueError, TypeError) as exc:
            log.warning("mission %s reply failed: %s", request.value, exc)

    def _answer(self, request: Request, data: bytes | None) -> dict:
        if request is Request.START:
            name, params = parse_start(data)
            self.handler.start(name, params)
            log.info("%s: mission %s started %s", self.vehicle, name, params or "")
        elif request is Request.STOP:
            _json_object(data, "stop", required=False)
            self.handler.stop()
            log.info("%s: mission stopped", self.vehicle)
        reply = _status_reply(self.handler.status())
        reply["vehicle"] = self.vehicle
        return reply

    def _reply_err(self, query: zenoh.Query, request: Request, reason: str) -> None:
        self.errors += 1
        if len(reason) > MAX_REASON_CHARS:
            reason = reason[: MAX_REASON_CHARS - 3] + "..."
        log.info("%s: mission %s refused: %s", self.vehicle, request.value, reason)
        body = {"schema": MISSION_SCHEMA_VERSION, "request": request.value, "error": reason}
        try:
            query.reply_err(_encode(body), encoding=JSON_ENCODING)
        except zenoh.ZError as exc:
            log.warning("mission %s error reply failed: %s", request.value, exc)

    def _on_reference(self, sample: zenoh.Sample) -> None:
        try:
            ref = parse_reference(sample.payload.to_bytes())
            with self._lock:
                self.handler.external_reference(ref)
        except ValueError as exc:
            self.bad_references += 1
            now = time.monotonic()
            if self.bad_references <= 5 or now - self._last_warn > 5.0:
                self._last_warn = now
                log.warning(
                    "%s: reference sample dropped (%d so far): %s",
                    self.vehicle,
                    self.bad_references,
                    exc,
                )
            return
        except Exception:
            self.bad_references += 1
            log.exception("external reference handler failed")
            return
        self.references += 1

    def close(self) -> None:
        for e in self._entities:
            try:
                e.undeclare()
            except zenoh.ZError as exc:
                log.debug("undeclare: %s", exc)
        self._entities.clear()

    def __enter__(self) -> MissionServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
