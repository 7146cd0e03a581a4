"""Zenoh mission API fuzz: against a real ``quadsil up --missions zenoh``,
10,000 random and malformed requests to ``quadsil/v<i>/mission/{start,stop,status}`` and
malformed samples on ``reference/in`` (seeded). Every start and stop gets exactly one error
reply with a reason (never an "internal error"), every status a valid status; the vehicle is
unchanged afterwards (mission idle, not armed, autopilot position where it was), nothing was
logged as a crash, and the server still answers."""

from __future__ import annotations

import json
import math
import threading
import time

import numpy as np
import pytest
import zenoh
from up_harness import running_up
from zenoh_harness import wait_until

from quadsil.bridge.zenoh.client import (
    MissionError,
    NoServerError,
    Vehicle,
)
from quadsil.bridge.zenoh.mission_service import (
    MISSION_SCHEMA_VERSION,
    mission_key,
    parse_start,
    reference_in_key,
)
from quadsil.bridge.zenoh.session import (
    free_tcp_port,
    loopback_endpoint,
    open_session,
)
from quadsil.bridge.zenoh.telemetry_schema import (
    Topic,
    topic_key,
    vehicle_name,
)
from quadsil.model.reference_layout import MISSION_NAMES

pytestmark = [pytest.mark.e2e]

SEED = 20261214
N_QUERIES = 10_000
N_REFERENCES = 2_000
IN_FLIGHT = 128  # queries outstanding at once
QUERY_TIMEOUT_S = 30.0
KNOWN = (*MISSION_NAMES, "external")


# --------------------------------------------------------------------------- generator
def _would_start(payload: bytes | None) -> bool:
    """Whether the offboard mission service could accept this start (the fuzz must not fly):
    it parses, names a known mission and every parameter is one the service takes."""
    try:
        name, params = parse_start(payload)
    except Exception:  # refused (or a parser defect, which the replies then show)
        return False
    if name not in KNOWN:
        return False
    for key, v in params.items():
        if key == "duration_s":
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 < v <= 600.0:
                return False
        elif key == "printed_circle":
            if not isinstance(v, bool):
                return False
        else:
            return False
    return name != "external" or "duration_s" in params


class Fuzz:
    """Seeded generator of malformed payloads."""

    WEIRD_NUMBERS = ("NaN", "-NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1e-999",
                     "1" * 400, "-" + "9" * 4000, "1" * 5000, "0", "-0.0", "-1", "601",
                     "1e308", "4.9e-324", "0x10", "01", "1.", ".5", "+1", "1e", "--1")
    WEIRD_VALUES = ("null", "true", "false", '""', '"5"', "[]", "{}", "[5]", '{"a": 1}',
                    '"\\u0000"', '"\\ud800"', '"\\udfff\\ud800"', '"\u202e\u0301\U0001f681"',
                    '"' + "x" * 10_000 + '"', "[" * 50 + "]" * 50, "[1, [2, [3, NaN]]]")

    def __init__(self, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def pick(self, seq):
        return seq[int(self.rng.integers(len(seq)))]

    def text(self, n: int) -> str:
        """Random unicode (any plane, surrogates escaped by the JSON encoder)."""
        cps = self.rng.integers(0, 0x110000, n)
        return "".join(chr(int(c)) for c in cps)

    def mission_name(self) -> str:
        kind = int(self.rng.integers(6))
        base = self.pick(KNOWN)
        if kind == 0:
            return self.text(int(self.rng.integers(1, 30)))
        if kind == 1:
            return base[: max(1, len(base) - 1)]  # truncated
        if kind == 2:
            return base + self.pick(("2", "-", "_", "\u0301", "\x00", " x"))
        if kind == 3:
            return base.replace("c", "\u0441").replace("e", "\u0435")  # Cyrillic look-alikes
        if kind == 4:
            return "  " + base.upper() + "\t"  # a known mission, so a bad parameter is added
        return base

    def value(self) -> str:
        """A JSON value text: weird numbers, wrong types, deep nesting, unicode."""
        kind = int(self.rng.integers(6))
        if kind == 0:
            return self.pick(self.WEIRD_NUMBERS)
        if kind == 1:
            return self.pick(self.WEIRD_VALUES)
        if kind == 2:
            depth = int(self.pick((10, 500, 2000, 100_000)))
            open_, close = self.pick((("[", "]"), ('{"a":', "}")))
            return open_ * depth + "1" + close * depth
        if kind == 3:
            return json.dumps(self.text(int(self.rng.integers(0, 40))))
        if kind == 4:
            return repr(float(self.rng.normal() * 10 ** int(self.rng.integers(-5, 300))))
        return json.dumps([float(x) for x in self.rng.normal(size=int(self.rng.integers(0, 5)))])

    def start_object(self) -> bytes:
        """An object naming a mission, with bad and random parameters."""
        fields = []
        if self.rng.random() < 0.9:
            name = self.mission_name()
            mission = json.dumps(name) if self.rng.random() < 0.8 else self.value()
            fields.append(f'"mission": {mission}')
        for _ in range(int(self.rng.integers(0, 4))):
            key = self.pick(("duration_s", "printed_circle", "radius_m", "schema", "mission",
                             "", self.text(5), "x" * 300))
            fields.append(f"{json.dumps(key)}: {self.value()}")
        if self.rng.random() < 0.3:
            fields.append('"duration_s": ' + self.pick(("-1", "0", "601", "1e9", "true",
                                                        '"10"', "[10]", "null", "NaN")))
        order = self.rng.permutation(len(fields))
        return ("{" + ", ".join(fields[i] for i in order) + "}").encode("utf-8", "surrogatepass")

    def payload(self) -> bytes | None:
        kind = int(self.rng.integers(10))
        if kind == 0:
            return self.rng.bytes(int(self.rng.integers(1, 300)))  # random bytes
        if kind == 1:
            return self.pick((None, b"", b" ", b"\x00", b"\xef\xbb\xbf{}", b"\xff\xfe{\x00}\x00"))
        if kind == 2:
            good = self.start_object()
            return good[: int(self.rng.integers(0, len(good)))]  # truncated JSON
        if kind == 3:
            return self.value().encode("utf-8", "surrogatepass")  # not an object
        if kind == 4:
            return self.pick((b"\xc0\xaf", b'{"mission": "\xed\xa0\x80"}', b"{'mission': 1}",
                              b'{"mission": "circle",}', b"{" * 3 + b"}" * 3, b'{"a":1}{"b":2}'))
        if kind == 5 and self.rng.random() < 0.05:
            return b'{"mission": "' + b"z" * int(self.rng.integers(100_000, 1_000_000)) + b'"}'
        return self.start_object()

    def start(self) -> bytes | None:
        while True:
            p = self.payload()
            if not _would_start(p):
                return p

    def reference(self) -> bytes:
        kind = int(self.rng.integers(4))
        if kind == 0:
            p = self.payload()
            return p or b""
        fields = {"t": self.value(), "pos_enu_m": self.pick(
            ("[0, 0, 1]", "[0, 0]", '[0, "a", 1]', "[NaN, 0, 0]", "[1e999, 0, 0]", "{}",
             self.value(), "[" + ",".join([self.value()] * 3) + "]"))}
        for key in ("vel_enu_m_s", "acc_enu_m_s2", "yaw_rad", "yaw_rate_rad_s", "extra"):
            if self.rng.random() < 0.3:
                fields[key] = self.value()
        if kind == 1:
            fields["t"] = "1.0"  # otherwise a well-formed sample: dropped, no external mission
            fields["pos_enu_m"] = "[1, 2, 3]"
        body = "{" + ", ".join(f"{json.dumps(k)}: {v}" for k, v in fields.items()) + "}"
        return body.encode("utf-8", "surrogatepass")


# --------------------------------------------------------------------------- checks
class Replies:
    """Concurrent queries with callbacks: replies per request, at most ``IN_FLIGHT`` open."""

    def __init__(self) -> None:
        self.replies: dict[int, list[tuple[str, bytes]]] = {}
        self.done: set[int] = set()
        self.slots = threading.Semaphore(IN_FLIGHT)
        self.lock = threading.Lock()
        self.all_done = threading.Event()
        self.expected = 0

    def send(self, session, k: int, key: str, payload: bytes | None) -> None:
        self.slots.acquire()
        with self.lock:
            self.replies[k] = []

        def on_reply(reply) -> None:
            if reply.ok is not None:
                item = ("ok", reply.ok.payload.to_bytes())
            else:
                item = ("err", reply.err.payload.to_bytes())
            with self.lock:
                self.replies[k].append(item)

        def on_done() -> None:
            with self.lock:
                self.done.add(k)
                if len(self.done) == self.expected:
                    self.all_done.set()
            self.slots.release()

        kwargs = {} if payload is None else {"payload": payload}
        session.get(key, zenoh.handlers.Callback(on_reply, on_done), timeout=QUERY_TIMEOUT_S,
                    **kwargs)


def _check_error(kind: str, payload, replies) -> str | None:
    """None if ``replies`` is exactly one proper error reply to ``kind``; else the defect."""
    if len(replies) != 1 or replies[0][0] != "err":
        return f"{kind}: expected one error reply, got {[r[0] for r in replies]}"
    try:
        body = json.loads(replies[0][1])
    except ValueError:
        return f"{kind}: error reply is not JSON: {replies[0][1][:80]!r}"
    if body.get("schema") != MISSION_SCHEMA_VERSION or body.get("request") != kind:
        return f"{kind}: error reply {body}"
    reason = body.get("error")
    if not isinstance(reason, str) or not reason:
        return f"{kind}: no reason in {body}"
    if reason.startswith("internal error"):
        return f"{kind}: {reason} (payload {payload[:60]!r})" if payload else reason
    return None


def _check_status(replies, name: str) -> str | None:
    if len(replies) != 1 or replies[0][0] != "ok":
        return f"status: expected one reply, got {[r[0] for r in replies]}"
    body = json.loads(replies[0][1])
    if (body.get("schema") != MISSION_SCHEMA_VERSION or body.get("state") != "idle"
            or body.get("mission") is not None or body.get("vehicle") != name
            or not isinstance(body.get("t"), (int, float))):
        return f"status: {body}"
    return None


def _check_wildcard(replies, name: str) -> str | None:
    """A wildcard query: status answers, start and stop refuse (never start or stop)."""
    oks = [r for r in replies if r[0] == "ok"]
    errs = sorted(json.loads(r[1]).get("request") for r in replies if r[0] == "err")
    if len(oks) != 1 or errs != ["start", "stop"]:
        return f"wildcard: replies {[r[0] for r in replies]}, errors from {errs}"
    return _check_status(oks, name)


class Latest:
    """The newest decoded message of a few telemetry topics."""

    def __init__(self, session, name: str, topics) -> None:
        self.msgs: dict = {}
        self.subs = [session.declare_subscriber(topic_key(name, t), self._cb(t)) for t in topics]

    def _cb(self, topic):
        def cb(sample) -> None:
            self.msgs[topic] = json.loads(sample.payload.to_bytes())

        return cb

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def _snapshot(latest: Latest, v: Vehicle) -> dict:
    st = v.status()
    status, state = latest.msgs[Topic.STATUS], latest.msgs[Topic.STATE]
    return {"mission_state": st["state"], "mission": st["mission"], "armed": status["armed"],
            "mode": status["mode"], "pos": state["pos_enu_m"], "t": state["t"]}


# --------------------------------------------------------------------------- test
def test_ten_thousand_malformed_requests_change_nothing(tmp_path, capfd):
    # a private mesh held by this test (``up --zenoh-connect``): the shared 7447 mesh of the
    # machine's other runs is not involved (its holder may exit during the test)
    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    extra = ("--missions", "zenoh", "--zenoh-connect", endpoint)
    try:
        _fuzz(tmp_path, capfd, session, extra)
    finally:
        session.close()


def _fuzz(tmp_path, capfd, session, extra) -> None:
    with running_up(tmp_path, 1, 2.0, extra=extra) as (i, proc, _children):
        name = vehicle_name(i)
        latest = Latest(session, name, (Topic.STATUS, Topic.STATE))
        v = Vehicle(name, session=session, timeout_s=10.0)
        try:
            def serving() -> bool:
                try:
                    return v.status()["state"] == "idle" and len(latest.msgs) == 2
                except NoServerError:
                    return False

            wait_until(serving, 60.0, "the mission server and telemetry", period_s=0.2)
            before = _snapshot(latest, v)
            fuzz = Fuzz(SEED)
            kinds = fuzz.rng.choice(["start", "stop", "status", "wildcard"], N_QUERIES,
                                    p=[0.58, 0.2, 0.2, 0.02])  # fmt: skip
            requests = [(str(k), fuzz.start() if k == "start" else fuzz.payload())
                        for k in kinds]  # fmt: skip
            # wildcards reach start, stop and status at once, here with a valid start
            wildcards = (f"quadsil/{name}/mission/*", f"quadsil/{name}/**")
            requests = [(k, b'{"mission": "circle"}' if k == "wildcard" and j % 2 else p)
                        for j, (k, p) in enumerate(requests)]  # fmt: skip
            refs = [fuzz.reference() for _ in range(N_REFERENCES)]
            ref_pub = session.declare_publisher(
                reference_in_key(name), congestion_control=zenoh.CongestionControl.BLOCK)
            out = Replies()
            out.expected = len(requests)
            t0 = time.monotonic()
            for k, (kind, payload) in enumerate(requests):
                key = wildcards[k % 2] if kind == "wildcard" else mission_key(name, kind)
                out.send(session, k, key, payload)
                if k % 5 == 0:
                    ref_pub.put(refs[(k // 5) % len(refs)])
            assert out.all_done.wait(QUERY_TIMEOUT_S + 30.0), (
                f"{out.expected - len(out.done)} queries never finished")
            wall = time.monotonic() - t0
            ref_pub.undeclare()
            defects = []
            for k, (kind, payload) in enumerate(requests):
                replies = out.replies[k]
                if kind == "wildcard":
                    d = _check_wildcard(replies, name)
                elif kind == "status":
                    d = _check_status(replies, name)
                else:
                    d = _check_error(kind, payload, replies)
                if d:
                    defects.append(d)
            assert not defects, f"{len(defects)} wrong replies, e.g. {defects[:5]}"
            # the vehicle is where it was, the server still answers, the process is alive
            t_fuzz = latest.msgs[Topic.STATE]["t"]
            wait_until(lambda: latest.msgs[Topic.STATE]["t"] > t_fuzz + 1.0, 30.0,
                       "telemetry after the fuzz")
            after = _snapshot(latest, v)
            assert after["mission_state"] == "idle" and after["mission"] is None, after
            assert not after["armed"] and after["mode"] == before["mode"], (before, after)
            moved = math.dist(after["pos"], before["pos"])
            assert moved < 0.1, f"the autopilot's position moved by {moved:.3f} m"
            assert after["t"] > before["t"]  # and its clock ran on
            with pytest.raises(MissionError, match="no mission running"):
                v.stop()
            assert proc.poll() is None
        finally:
            v.close()
            latest.close()
    err = capfd.readouterr().err
    assert "Traceback" not in err and "internal error" not in err, err[-3000:]
    with capfd.disabled():
        print(f"\nfuzz: {len(requests)} queries and {N_REFERENCES} reference samples answered "
              f"in {wall:.1f} s ({len(requests) / wall:.0f} queries/s)")


# --------------------------------------------------------------------------- parser cases
@pytest.mark.parametrize(
    ("payload", "reason"),
    [
        (b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
        (b'{"mission": "circle", "a": ' + b'{"a":' * 5000 + b"1" + b"}" * 5000 + b"}",
         "nested too deeply"),
        (b'{"mission": "circle", "a": ' + b"[" * 600 + b"]" * 600 + b"}", "deeper than"),
        (b'{"mission": "circle", "duration_s": ' + b"9" * 400 + b"}", "beyond the float range"),
        (b'{"mission": "circle", "duration_s": ' + b"9" * 5000 + b"}", "malformed JSON"),
        (b'{"mission": "circle", "duration_s": -1e999}', "finite"),
    ],
    ids=["deep-array", "deep-object", "deep-param-list", "huge-int", "too-long-int", "-inf"],
)
def test_parser_refuses_with_a_reason(payload, reason):
    """The defects the fuzz found, without processes: each is a RequestError (an error
    reply), not a RecursionError/OverflowError (an "internal error" and a traceback)."""
    from quadsil.bridge.zenoh.mission_service import (
        RequestError,
        parse_reference,
    )

    with pytest.raises(RequestError, match=reason):
        parse_start(payload)
    if reason != "deeper than":  # reference samples have no list parameters
        ref = payload.replace(b'"mission": "circle", "duration_s"', b'"pos_enu_m": [0, 0, 1], "t"')
        with pytest.raises(RequestError):
            parse_reference(ref)


class _CountingHandler:
    """A MissionHandler that accepts everything and counts what reached it."""

    def __init__(self) -> None:
        self.calls: list[str] = []

    def start(self, name, params) -> None:
        self.calls.append("start")

    def stop(self) -> None:
        self.calls.append("stop")

    def status(self) -> dict:
        return {"state": "idle", "mission": None, "t": 0.0}

    def external_reference(self, sample) -> None:
        self.calls.append("reference")


@pytest.mark.parametrize(
    "selector", ["quadsil/v0/mission/*", "quadsil/v0/**", "quadsil/*/mission/*"]
)
def test_wildcard_queries_neither_start_nor_stop(selector):
    """A wildcard reaches start, stop and status: only status answers (with its own key, so
    zenoh keeps the three replies apart); the handler never sees a start or stop."""
    from quadsil.bridge.zenoh.mission_service import MissionServer
    from quadsil.bridge.zenoh.session import SessionMode

    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    handler = _CountingHandler()
    server = MissionServer(session, "v0", handler)
    client = open_session(mode=SessionMode.CLIENT, connect=[endpoint])
    try:
        def status_answers() -> bool:
            return bool(list(client.get(mission_key("v0", "status"), timeout=1.0)))

        wait_until(status_answers, 10.0, "the mission server")
        replies = list(client.get(selector, payload=b'{"mission": "circle"}', timeout=5.0))
        got = [("ok", str(r.ok.key_expr)) if r.ok is not None
               else ("err", json.loads(r.err.payload.to_bytes())["request"]) for r in replies]
        assert sorted(got) == [("err", "start"), ("err", "stop"),
                               ("ok", "quadsil/v0/mission/status")], got
        assert handler.calls == []
        # addressed exactly, start still works
        replies = list(client.get(mission_key("v0", "start"), payload=b'{"mission": "circle"}',
                                  timeout=5.0))
        assert len(replies) == 1 and replies[0].ok is not None and handler.calls == ["start"]
    finally:
        client.close()
        server.close()
        session.close()
