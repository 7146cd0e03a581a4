"""Mission interface over Zenoh: replies, error replies on bad input with state unchanged,
reference/in, through the client library. The handler here is a test double for the
transport only (the offboard node implements the real one)."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
from zenoh_harness import wait_until

from quadsil.bridge.zenoh.client import (
    MissionError,
    NoServerError,
    Vehicle,
)
from quadsil.bridge.zenoh.mission_service import (
    MissionServer,
    MissionState,
    mission_key,
)
from quadsil.bridge.zenoh.session import (
    SessionMode,
    free_tcp_port,
    loopback_endpoint,
    open_session,
)

MISSIONS = ("step", "circle", "eight", "square", "spiral", "external")


class RecordingHandler:
    """In-test MissionHandler: a state machine that records what reached it."""

    def __init__(self) -> None:
        self.ready = True
        self.state = MissionState.IDLE
        self.mission: str | None = None
        self.t = 0.0
        self.calls: list[tuple] = []
        self.samples: list = []

    def start(self, name, params):
        if name not in MISSIONS:
            raise ValueError(f"unknown mission {name!r}")
        if not self.ready:
            raise ValueError("vehicle not ready (no position estimate)")
        if self.state in (MissionState.STARTING, MissionState.RUNNING):
            raise ValueError(f"mission {self.mission} already running")
        for key in params:
            if key not in ("radius_m", "speed"):
                raise ValueError(f"unknown parameter {key!r}")
        self.calls.append(("start", name, params))
        self.state, self.mission = MissionState.RUNNING, name

    def stop(self):
        if self.state is not MissionState.RUNNING:
            raise ValueError("no mission running")
        self.calls.append(("stop",))
        self.state = MissionState.IDLE

    def status(self):
        return {"state": self.state, "mission": self.mission, "t": self.t}

    def external_reference(self, sample):
        if self.mission != "external":
            raise ValueError("not flying an external reference")
        self.samples.append(sample)


@pytest.fixture(params=[False, True], ids=["callback", "poll"])
def served(request):
    """(handler, server, client Vehicle) on a fresh loopback port; poll mode runs a poller."""
    port = free_tcp_port()
    endpoint = loopback_endpoint(port)
    session = open_session(listen=[endpoint])
    handler = RecordingHandler()
    stop = threading.Event()
    poller = None
    try:
        server = MissionServer(session, "v0", handler, poll_mode=request.param)
        if request.param:

            def poll_loop():
                while not stop.is_set():
                    if not server.poll():
                        stop.wait(0.005)

            poller = threading.Thread(target=poll_loop, daemon=True)
            poller.start()
        vehicle = Vehicle("v0", connect=endpoint, timeout_s=5.0)
        try:
            wait_until(lambda: _answers(vehicle), 10.0, "the mission server")
            yield handler, server, vehicle
        finally:
            vehicle.close()
            stop.set()
            if poller is not None:
                poller.join(5.0)
            server.close()
    finally:
        session.close()


def _answers(vehicle) -> bool:
    try:
        vehicle.status()
        return True
    except NoServerError:
        return False


def _raw(vehicle, request, payload):
    """Replies to a raw query (bytes payload): list of ("ok"|"err", decoded JSON)."""
    out = []
    for r in vehicle.session.get(mission_key("v0", request), payload=payload, timeout=5.0):
        if r.ok is not None:
            out.append(("ok", json.loads(r.ok.payload.to_bytes())))
        else:
            out.append(("err", json.loads(r.err.payload.to_bytes())))
    return out


def test_start_status_stop(served):
    handler, server, v = served
    st = v.status()
    assert st["schema"] == "quadsil.mission/1"
    assert st["state"] == "idle" and st["mission"] is None and st["t"] == 0.0
    st = v.start("circle", radius_m=1.5)
    assert st["state"] == "running" and st["mission"] == "circle" and st["vehicle"] == "v0"
    assert handler.calls == [("start", "circle", {"radius_m": 1.5})]
    assert v.status()["state"] == "running"
    assert v.stop()["state"] == "idle"
    assert server.served["start"] == 1 and server.served["stop"] == 1


BAD_STARTS = [
    (b"", "needs a JSON object"),
    (b"{not json", "malformed JSON"),
    (b"[1, 2]", "must be a JSON object"),
    (b'{"radius_m": 1}', '"mission"'),
    (b'{"mission": 3}', "non-empty string"),
    (b'{"mission": ""}', "non-empty string"),
    (b'{"mission": "circle", "radius_m": NaN}', "finite"),
    (b'{"mission": "circle", "radius_m": {"a": 1}}', "must be a number"),
    (b'{"mission": "circle", "radius_m": [1, Infinity]}', "finite"),
    (b'{"mission": "loop-the-loop"}', "unknown mission"),
    (b'{"mission": "circle", "wingspan": 2}', "unknown parameter"),
]


@pytest.mark.parametrize("payload,reason", BAD_STARTS)
def test_bad_start_gets_error_reply_and_changes_nothing(served, payload, reason):
    handler, server, v = served
    before = v.status()
    replies = _raw(v, "start", payload or None)
    assert len(replies) == 1 and replies[0][0] == "err", replies
    body = replies[0][1]
    assert body["request"] == "start" and reason in body["error"]
    assert v.status() == before and handler.calls == []
    assert server.errors == 1


def test_not_ready_and_already_running_are_refused(served):
    handler, _server, v = served
    handler.ready = False
    with pytest.raises(MissionError, match="not ready"):
        v.start("circle")
    assert v.status()["state"] == "idle" and handler.calls == []
    handler.ready = True
    v.start("eight")
    with pytest.raises(MissionError, match="already running"):
        v.start("circle")
    st = v.status()
    assert st["state"] == "running" and st["mission"] == "eight"
    assert len(handler.calls) == 1


def test_stop_without_mission_is_refused(served):
    handler, _server, v = served
    with pytest.raises(MissionError, match="no mission running"):
        v.stop()
    replies = _raw(v, "stop", b"{bad")
    assert replies[0][0] == "err" and "malformed JSON" in replies[0][1]["error"]
    assert handler.calls == [] and v.status()["state"] == "idle"


def test_reference_in_reaches_the_handler_and_bad_samples_are_dropped(served):
    handler, server, v = served
    v.start_external()
    for k in range(20):
        t = 0.02 * k
        pos = [np.cos(t), np.sin(t), 1.0]
        v.send_reference({"t": t, "pos_enu_m": pos, "vel_enu_m_s": [0, 1, 0], "yaw_rad": 0.1})
    for bad in (
        {"pos_enu_m": [0, 0, 1]},  # no t
        {"t": 1.0, "pos_enu_m": [0, 0]},
        {"t": 1.0, "pos_enu_m": [0, "a", 1]},
        {"t": 1.0},
    ):
        v.send_reference(bad)
    v.session.put("quadsil/v0/reference/in", b"{garbage")
    wait_until(lambda: server.bad_references == 5 and len(handler.samples) == 20, 5.0, "samples")
    s = handler.samples[-1]
    assert s.t == pytest.approx(0.38)
    np.testing.assert_allclose(s.pos_enu_m, [np.cos(0.38), np.sin(0.38), 1.0])
    np.testing.assert_allclose(s.vel_enu_m_s, [0, 1, 0])
    np.testing.assert_allclose(s.acc_enu_m_s2, [0, 0, 0])
    assert s.yaw_rad == pytest.approx(0.1) and s.yaw_rate_rad_s == 0.0
    assert [x.t for x in handler.samples] == sorted(x.t for x in handler.samples)


def test_no_server_is_a_clear_error():
    port = free_tcp_port()
    session = open_session(listen=[loopback_endpoint(port)])
    try:
        client = open_session(mode=SessionMode.CLIENT, connect=[loopback_endpoint(port)])
        try:
            v = Vehicle("v3", session=client, timeout_s=0.5)
            with pytest.raises(NoServerError, match="quadsil/v3/mission/status"):
                v.status()
            v.close()
        finally:
            client.close()
    finally:
        session.close()


def test_external_reference_holds_and_extrapolates_the_latest_sample():
    from quadsil.bridge.zenoh.mission_service import parse_reference
    from quadsil.bridge.zenoh.offboard import (
        MAX_EXTRAPOLATION_S,
        ExternalReference,
    )
    from quadsil.model.reference_layout import (
        R_VX,
        R_X,
        R_Z,
    )

    ext = ExternalReference(10.0)
    ext.t0_fn = lambda: 100.0  # mission t = 0 at vehicle time 100 s
    ext.hold_enu_m = np.array([0.0, 0.0, 0.1])
    np.testing.assert_allclose(ext.vector(0.0)[R_X : R_Z + 1], [0.0, 0.0, 0.1])  # no sample
    for t, x in ((100.5, 1.0), (100.0, 0.0), (101.0, 2.0)):  # out of order on purpose
        body = {"t": t, "pos_enu_m": [x, 0, 1], "vel_enu_m_s": [1, 0, 0]}
        ext.add(parse_reference(json.dumps(body).encode()))
    assert ext.vector(0.25)[R_X] == pytest.approx(0.25)  # sample at 100.0 + 0.25 s of v
    assert ext.vector(0.5)[R_X] == pytest.approx(1.0)
    assert ext.vector(0.75)[R_X] == pytest.approx(1.25)
    late = ext.vector(5.0)
    assert late[R_X] == pytest.approx(2.0 + MAX_EXTRAPOLATION_S) and late[R_VX] == 1.0
    assert ext.at(0.5).pos_enu_m[0] == pytest.approx(1.0)


def test_nobody_at_the_endpoint_is_a_clear_error():
    with pytest.raises(NoServerError, match="no quadsil Zenoh session"):
        Vehicle("v0", connect=loopback_endpoint(free_tcp_port()))
