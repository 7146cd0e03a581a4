"""``quadsil record`` and ``quadsil router``: real processes on loopback ports."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import pytest
from zenoh_harness import started, wait_until

from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.session import (
    SessionMode,
    free_tcp_port,
    loopback_endpoint,
    open_session,
)
from quadsil.bridge.zenoh.telemetry import TelemetryPublisher

QUADSIL = [sys.executable, "-m", "quadsil"]


@pytest.mark.e2e
def test_record_writes_one_flushed_file_per_vehicle_and_topic(tmp_path):
    endpoint = loopback_endpoint(free_tcp_port())
    out = tmp_path / "rec"
    session = open_session(listen=[endpoint])
    try:
        pubs = [TelemetryPublisher(session, f"v{i}", {"truth": 50, "status": 10}) for i in (0, 1)]
        cmd = [*QUADSIL, "record", "--zenoh-connect", endpoint, "--out", str(out),
               "--duration", "60"]
        with started(cmd) as proc:
            wait_until(
                lambda: all(p.listened(ts.Topic.TRUTH) for p in pubs) or proc.poll() is not None,
                30.0,
                "quadsil record to subscribe",
            )
            assert proc.poll() is None
            for k in range(1, 251):  # 1 s of simulated time at 250 Hz
                t = k * 0.004
                for i, p in enumerate(pubs):
                    p.publish(ts.Topic.TRUTH, t, {"pos_enu_m": [i, 0.0, t]})
                    p.publish(ts.Topic.STATUS, t, {"armed": True})
            pubs[1].event(1.0, "mission", "circle completed")
            session.put("quadsil/v0/reference/in", b'{"t": 1.0, "pos_enu_m": [0, 0, 1]}')
            session.put("quadsil/v0/raw", b"\xff not json")
            truth0 = out / "v0" / "truth.jsonl"
            # flushed as it goes: complete while the recorder still runs
            wait_until(
                lambda: truth0.exists() and len(truth0.read_text().splitlines()) == 50,
                10.0,
                "v0 truth lines",
            )
            wait_until(lambda: (out / "v0" / "raw.jsonl").exists(), 10.0, "the raw line")
            assert proc.poll() is None
        assert proc.returncode == 0  # SIGTERM ends it cleanly
        for p in pubs:
            p.close()
    finally:
        session.close()
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*.jsonl"))
    assert files == [
        "v0/raw.jsonl",
        "v0/reference.in.jsonl",
        "v0/status.jsonl",
        "v0/truth.jsonl",
        "v1/events.jsonl",
        "v1/status.jsonl",
        "v1/truth.jsonl",
    ]
    lines = [json.loads(s) for s in (out / "v1" / "truth.jsonl").read_text().splitlines()]
    assert len(lines) == 50
    assert all(m["schema"] == ts.SCHEMA_VERSION and m["pos_enu_m"][0] == 1 for m in lines)
    assert [m["t"] for m in lines] == sorted(m["t"] for m in lines)
    assert len((out / "v0" / "status.jsonl").read_text().splitlines()) == 10
    assert json.loads((out / "v1" / "events.jsonl").read_text())["kind"] == "mission"
    assert json.loads((out / "v0" / "raw.jsonl").read_text())["key"] == "quadsil/v0/raw"


@pytest.mark.parametrize(
    "args",
    [
        ["record", "--zenoh-connect", "tcp/10.0.0.1:7447"],
        ["record", "--zenoh-connect", "udp/127.0.0.1:7447"],
        ["record", "--duration", "-1"],
        ["record", "--key", "quadsil//x"],
        ["router", "--zenoh-listen", "tcp/0.0.0.0:7447"],
        ["router", "--zenoh-listen", "tcp/127.0.0.1:7447", "--zenoh-connect", "tcp/10.1.1.1:7447"],
    ],
)
def test_bad_values_are_one_line_errors(args, capsys):
    from quadsil.cli import main

    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("quadsil: error:") and len(err.splitlines()) == 1
    if args[0] == "router":
        assert "--allow-remote" in err


@pytest.mark.e2e
def test_two_routers_join_sessions_of_two_hosts(tmp_path):
    """Two 'machines' on loopback: router A <- router B; a publisher peer on A's side, a
    client on B's side (docs/telemetry.md, Two machines)."""
    a, b = loopback_endpoint(free_tcp_port()), loopback_endpoint(free_tcp_port())
    with (
        started([*QUADSIL, "router", "--zenoh-listen", a], stdout=subprocess.PIPE, text=True) as ra,
        started(
            [*QUADSIL, "router", "--zenoh-listen", b, "--zenoh-connect", a],
            stdout=subprocess.PIPE, text=True,
        ) as rb,
    ):
        for r in (ra, rb):  # each prints its first line once it listens
            assert "listening on" in r.stdout.readline()
        got = []
        pub_session = _open_retrying(listen=[loopback_endpoint(0)], router=a)
        try:
            pub = TelemetryPublisher(pub_session, "v0", {"truth": 100})
            client = _open_retrying(mode=SessionMode.CLIENT, connect=[b])
            try:
                client.declare_subscriber("quadsil/**", lambda s: got.append(str(s.key_expr)))
                wait_until(lambda: pub.listened(ts.Topic.TRUTH), 30.0, "a match across routers")
                for k in range(1, 11):
                    pub.publish(ts.Topic.TRUTH, k * 0.01, {})
                wait_until(lambda: len(got) == 10, 10.0, "10 samples across two routers")
            finally:
                client.close()
            pub.close()
        finally:
            pub_session.close()
    assert set(got) == {"quadsil/v0/truth"}


def _open_retrying(**kw):
    """Open a session once the router process accepts connections (bounded)."""
    import zenoh

    last = None
    for _ in range(100):
        try:
            return open_session(**kw)
        except zenoh.ZError as exc:
            last = exc
            time.sleep(0.1)
    raise AssertionError(f"router never came up: {last}")
