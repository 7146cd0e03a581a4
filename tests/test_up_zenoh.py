"""``quadsil up`` with its Zenoh telemetry (on by default): a client session receives truth,
state and status of the vehicle at their rates on simulated time; and every socket that
``quadsil up --vehicles 2`` and its processes open is on 127.0.0.1."""

from __future__ import annotations

import contextlib
import json
import socket
import threading
import time

import psutil
import pytest
from up_harness import running_up
from zenoh_harness import private_mesh

from quadsil.autopilot.process import port_free
from quadsil.bridge.zenoh.session import (
    open_session,
)
from quadsil.bridge.zenoh.telemetry_schema import (
    DEFAULT_RATES_HZ,
    Topic,
    topic_key,
    vehicle_name,
)

pytestmark = [pytest.mark.e2e]

SPEED = 2.0


def up(tmp_path, n: int, extra: tuple[str, ...] = ()):
    return running_up(tmp_path, n, SPEED, extra=extra)


def test_up_publishes_truth_state_status_at_their_rates(tmp_path):
    topics = (Topic.TRUTH, Topic.STATE, Topic.STATUS)
    with private_mesh() as (endpoint, _mesh), up(tmp_path, 1, ("--zenoh-connect", endpoint)) as (
            i, _p, _children):
        got: dict = {t: [] for t in topics}
        lock = threading.Lock()
        session = open_session(mode="client", connect=[endpoint])
        subs = []
        try:
            for topic in topics:
                def on_sample(sample, topic=topic):
                    msg = json.loads(sample.payload.to_bytes())
                    with lock:
                        got[topic].append(msg["t"])

                subs.append(session.declare_subscriber(
                    topic_key(vehicle_name(i), topic), on_sample))  # fmt: skip

            def span(topic) -> float:
                with lock:
                    ts = got[topic]
                    return ts[-1] - ts[0] if len(ts) > 1 else 0.0

            # 6 s of simulated time on every topic (3 s wall at --speed 2 when unloaded)
            deadline = time.monotonic() + 90.0
            while min(span(t) for t in topics) < 6.0:
                assert time.monotonic() < deadline, {t.value: len(v) for t, v in got.items()}
                time.sleep(0.1)
        finally:
            for s in subs:
                s.undeclare()
            session.close()
    for topic in topics:
        ts = got[topic]
        assert all(b > a for a, b in zip(ts, ts[1:])), f"{topic.value}: t not increasing"
        rate = (len(ts) - 1) / (ts[-1] - ts[0])
        want = DEFAULT_RATES_HZ[topic]
        assert abs(rate - want) <= 0.05 * want, (topic.value, rate, want)


def _sockets(procs) -> list:
    out = []
    for proc in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            out += [(proc.pid, c) for c in proc.net_connections(kind="inet")]
    return out


def _zenoh_listeners(procs) -> set:
    return {(pid, c.laddr.port) for pid, c in _sockets(procs)
            if c.type == socket.SOCK_STREAM and c.status == psutil.CONN_LISTEN
            and not 4560 <= c.laddr.port < 4570}  # fmt: skip


def test_up_two_vehicles_binds_only_loopback(tmp_path):
    with up(tmp_path, 2) as (first, p, children):
        procs = [psutil.Process(p.pid), *children]
        want = {("tcp", 4560 + i) for i in (first, first + 1)}
        want |= {("udp", base + i) for i in (first, first + 1) for base in (18570, 14580)}

        def bound() -> set:
            return {("tcp" if c.type == socket.SOCK_STREAM else "udp", c.laddr.port)
                    for _pid, c in _sockets(procs) if c.laddr}  # fmt: skip

        assert want <= bound()  # running_up waits for them
        deadline = time.monotonic() + 30.0
        while len(_zenoh_listeners(procs)) < 4:  # each process's session listens
            assert time.monotonic() < deadline, _zenoh_listeners(procs)
            time.sleep(0.2)
        conns = _sockets(procs)
    bad = [(pid, c.laddr, c.raddr) for pid, c in conns
           if (c.laddr and c.laddr.ip != "127.0.0.1") or (c.raddr and c.raddr.ip != "127.0.0.1")]
    assert not bad, f"sockets off loopback: {bad}"


def test_up_missions_zenoh_serves_status_and_leaves_the_api_port_free(tmp_path):
    """``--missions zenoh``: the mission queryables answer (idle) and UDP 14540+i stays free
    for MAVSDK scripts between flights (the service binds it only while a mission flies)."""
    from quadsil.bridge.zenoh.client import (
        NoServerError,
        Vehicle,
    )

    with private_mesh() as (endpoint, _mesh), up(
            tmp_path, 1, ("--missions", "zenoh", "--zenoh-connect", endpoint)) as (i, _p, _c):
        v = Vehicle(vehicle_name(i), endpoint)
        try:
            deadline = time.monotonic() + 90.0
            while True:
                try:
                    st = v.status()
                    break
                except NoServerError:
                    assert time.monotonic() < deadline, "no mission server"
                    time.sleep(0.2)
            assert st["state"] == "idle"
        finally:
            v.close()
        assert port_free(14540 + i, socket.SOCK_DGRAM)

