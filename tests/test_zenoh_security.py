"""Zenoh across hosts, rehearsed on 127.0.0.1: mutual TLS, user/password and the roles.

A private CA and certificates are made with openssl (quadsil.bridge.zenoh.certs, the steps of
docs/telemetry.md). The vehicle side is a loopback peer session (telemetry, a MissionServer
with a recording handler); a router connects to it and listens on tls/127.0.0.1; scripts
connect to the router over TLS as clients, as they would from another machine.
"""

from __future__ import annotations

import contextlib
import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh
from zenoh_harness import REPO, wait_until

from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.access import OBSERVER, OPERATOR, Subjects, access_control
from quadsil.bridge.zenoh.certs import make_ca, make_cert, write_security_file
from quadsil.bridge.zenoh.client import NoServerError, Vehicle
from quadsil.bridge.zenoh.mission_service import MissionServer, MissionState
from quadsil.bridge.zenoh.security import SecurityError, ZenohSecurity, load_security
from quadsil.bridge.zenoh.session import (
    EndpointError,
    SessionMode,
    free_tcp_port,
    loopback_endpoint,
    open_session,
    security_json,
    session_config,
    validate_endpoint,
)
from quadsil.cli import main as quadsil_main

pytestmark = pytest.mark.skipif(
    subprocess.run(["which", "openssl"], capture_output=True).returncode != 0,
    reason="openssl is needed to make the test certificates",
)


@pytest.fixture(scope="module")
def pki(tmp_path_factory) -> dict[str, ZenohSecurity]:
    """Security of each party: router, observer-1, operator-1, laptop (no role by its
    certificate), rogue (certificate of another CA)."""
    d = tmp_path_factory.mktemp("pki")
    ca = make_ca(d, "quadsil-ca")
    other = make_ca(d, "other-ca")
    out = {
        name: ZenohSecurity(ca=ca[0], cert=pem, key=key)
        for name in ("router", "observer-1", "operator-1", "laptop")
        for pem, key in [make_cert(d, ca, name)]
    }
    rogue = make_cert(d, other, "rogue")
    out["rogue"] = ZenohSecurity(ca=ca[0], cert=rogue[0], key=rogue[1])
    (d / "users.txt").write_text("alice:alice-pw\nbob:bob-pw\n")
    out["dir"] = d  # type: ignore[assignment]
    return out


class RecordingHandler:
    """A MissionHandler that records every call and starts whatever it is asked to."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.state = MissionState.IDLE

    def start(self, name, params) -> None:
        self.calls.append(("start", name))
        self.state = MissionState.RUNNING

    def stop(self) -> None:
        self.calls.append(("stop",))
        self.state = MissionState.IDLE

    def status(self) -> dict:
        return {"state": self.state, "mission": None, "t": 0.0}

    def external_reference(self, sample) -> None:
        self.calls.append(("reference", sample.t))


@contextlib.contextmanager
def stack(router_security: ZenohSecurity):
    """(vehicle-side peer session, MissionServer handler, router tls endpoint): the router
    connects to the peer over loopback tcp, as on the vehicles' host."""
    local = loopback_endpoint(free_tcp_port())
    tls = f"tls/127.0.0.1:{free_tcp_port()}"
    handler = RecordingHandler()
    peer = open_session(listen=[local])
    try:
        server = MissionServer(peer, "v0", handler)
        router = open_session(mode=SessionMode.ROUTER, listen=[tls], connect=[local],
                              security=router_security)  # fmt: skip
        try:
            wait_until(lambda: list(router.info.peers_zid()), 5.0, "the router joins the peer")
            yield peer, handler, tls
        finally:
            router.close()
            server.close()
    finally:
        peer.close()


def _status_bytes(t: float) -> bytes:
    status = ts.Status(armed=False, mode="OFFBOARD", landed_state="on_ground", failsafe=False)
    return ts.encode(ts.to_message(t, status))


def _receives_telemetry(peer: zenoh.Session, vehicle: Vehicle) -> bool:
    """Whether ``vehicle`` gets the peer's status messages (put until one arrives, 5 s)."""
    pub = peer.declare_publisher(ts.topic_key("v0", ts.Topic.STATUS))
    try:
        got: list[dict] = []
        sub = vehicle.session.declare_subscriber(
            ts.topic_key("v0", ts.Topic.STATUS),
            lambda s: got.append(ts.decode(s.payload.to_bytes())),
        )
        try:
            deadline = time.monotonic() + 5.0
            while not got and time.monotonic() < deadline:
                pub.put(_status_bytes(1.0))
                time.sleep(0.05)
        finally:
            sub.undeclare()
        return bool(got) and got[0]["mode"] == "OFFBOARD"
    finally:
        pub.undeclare()


def _refused(security: ZenohSecurity | None, endpoint: str, tls_json: dict | None = None):
    """Open a client to ``endpoint``; the ZError it fails with (AssertionError if it joins)."""
    cfg = session_config(SessionMode.CLIENT, connect=[endpoint], security=security)
    if tls_json is not None:
        cfg.insert_json5("transport/link/tls", json.dumps(tls_json))
    t0 = time.monotonic()
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        assert time.monotonic() - t0 < 5.0
        return exc
    session.close()
    raise AssertionError(f"a client joined {endpoint}")


def test_tls_router_admits_only_certificates_of_its_ca(pki):
    with stack(pki["router"]) as (peer, _handler, tls):
        with Vehicle("v0", tls, security=pki["observer-1"], timeout_s=2.0) as v:
            assert _receives_telemetry(peer, v)
            assert v.status()["state"] == "idle"  # no roles: TLS alone, everything allowed
        # a client that trusts the router but shows no certificate
        _refused(None, tls.replace("tls/", "tcp/"))  # plain tcp to the TLS listener
        no_cert = {"root_ca_certificate": str(pki["router"].ca), "enable_mtls": False}
        _refused(pki["observer-1"], tls, tls_json=no_cert)
        _refused(pki["rogue"], tls)  # a certificate of another CA
        # a client that does not trust the router's CA
        other_ca = Path(pki["dir"]) / "other-ca.pem"
        _refused(pki["observer-1"].with_tls(ca=other_ca), tls)


def _roles_router(pki) -> ZenohSecurity:
    return ZenohSecurity(
        ca=pki["router"].ca, cert=pki["router"].cert, key=pki["router"].key,
        dictionary_file=Path(pki["dir"]) / "users.txt",
        roles={OBSERVER: Subjects(cert_common_names=("observer-1",)),
               OPERATOR: Subjects(cert_common_names=("operator-1",), usernames=("bob",))},
    )  # fmt: skip


def _as(pki, name: str, user: str, password: str) -> ZenohSecurity:
    s = pki[name]
    return ZenohSecurity(ca=s.ca, cert=s.cert, key=s.key, user=user, password=password)


def test_roles_observer_is_denied_commands_operator_is_not(pki):
    with stack(_roles_router(pki)) as (peer, handler, tls):
        with Vehicle("v0", tls, security=_as(pki, "observer-1", "alice", "alice-pw"),
                     timeout_s=2.0) as obs:  # fmt: skip
            assert _receives_telemetry(peer, obs)
            assert obs.status()["state"] == "idle"
            for request in (lambda: obs.start("circle"), obs.stop, obs.start_external):
                t0 = time.monotonic()
                with pytest.raises(NoServerError, match="access control"):
                    request()  # denied: no reply at all, at once (not after timeout_s)
                assert time.monotonic() - t0 < 1.5
            obs.send_reference({"t": 1.0, "pos_enu_m": [0, 0, 1]})
            fake = []
            fake_sub = peer.declare_subscriber("quadsil/v0/state", lambda s: fake.append(s))
            obs.session.put("quadsil/v0/state", _status_bytes(2.0))  # fake telemetry
            fake_q = obs.session.declare_queryable(  # a fake mission service
                "quadsil/v0/mission/status", lambda q: q.reply(q.key_expr, b'{"fake":1}')
            )
            # the laptop's certificate holds no role; user bob is an operator
            with Vehicle("v0", tls, security=_as(pki, "laptop", "bob", "bob-pw"),
                         timeout_s=2.0) as op:  # fmt: skip
                replies = op.session.get("quadsil/v0/mission/status", timeout=1.0,
                                         consolidation=zenoh.ConsolidationMode.NONE)  # fmt: skip
                assert [json.loads(r.ok.payload.to_bytes())["state"] for r in replies] == ["idle"]
                assert op.start("circle")["state"] == "running"
                assert op.stop()["state"] == "idle"
                op.send_reference({"t": 3.0, "pos_enu_m": [0, 0, 1]})
                wait_until(lambda: ("reference", 3.0) in handler.calls, 5.0, "the reference")
            time.sleep(0.3)
            fake_sub.undeclare()
            fake_q.undeclare()
        assert handler.calls == [("start", "circle"), ("stop",), ("reference", 3.0)]
        assert fake == []
        with Vehicle("v0", tls, security=_as(pki, "operator-1", "alice", "alice-pw"),
                     timeout_s=2.0) as op:  # fmt: skip  (operator by its certificate)
            assert op.start("hover")["state"] == "running"
        assert handler.calls[-1] == ("start", "hover")
        # user/password: a wrong password, and none at all, do not join
        _refused(_as(pki, "operator-1", "bob", "wrong"), tls)
        _refused(pki["operator-1"], tls)


# --------------------------------------------------------------------------- rules, no network
def test_off_host_endpoints_need_tls_or_insecure(pki, caplog):
    with pytest.raises(EndpointError, match="tls/192.0.2.1:7447.*--insecure"):
        validate_endpoint("tcp/192.0.2.1:7447", allow_remote=True)
    with pytest.raises(EndpointError, match="needs TLS files"):
        validate_endpoint("tls/127.0.0.1:7447")
    with pytest.raises(EndpointError, match="--allow-remote"):
        validate_endpoint("tls/192.0.2.1:7447", security=pki["router"])
    assert validate_endpoint("tls/192.0.2.1:7447", True, pki["router"])
    assert validate_endpoint("tcp/127.0.0.1:7447")  # loopback: as before, no TLS
    insecure = ZenohSecurity(insecure=True)
    with caplog.at_level("WARNING"):
        assert validate_endpoint("tcp/192.0.2.1:7447", True, insecure)
        assert validate_endpoint("tcp/192.0.2.2:7447", True, insecure)
    warnings = [r for r in caplog.records if "--insecure" in r.getMessage()]
    assert len(warnings) <= 1  # once per process (an earlier test may have had it)


def test_security_json_keys(pki):
    sec = _roles_router(pki)
    out = security_json(sec)
    assert out["transport/link/tls"]["enable_mtls"] is True
    assert out["transport/link/tls"]["verify_name_on_connect"] is True
    assert set(out["transport/link/tls"]) >= {
        "root_ca_certificate", "listen_certificate", "listen_private_key",
        "connect_certificate", "connect_private_key",
    }  # fmt: skip
    assert out["transport/auth/usrpwd"] == {"dictionary_file": str(sec.dictionary_file)}
    acl = out["access_control"]
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert acl == access_control(sec.roles)
    with pytest.raises(EndpointError, match="roles"):
        session_config(SessionMode.CLIENT, connect=["tcp/127.0.0.1:7447"], security=sec)


def test_security_file_and_its_errors(pki, tmp_path):
    d = Path(pki["dir"])
    cert = (d / "laptop.pem", d / "laptop.key")
    extra = ('[auth]\nuser = "bob"\npassword = "bob-pw"\n'
             '[roles.operator]\nusernames = ["bob"]\n')  # fmt: skip
    path = write_security_file(tmp_path / "s.toml", d / "quadsil-ca.pem", cert, extra)
    sec = load_security(path)
    assert sec.tls and sec.user == "bob" and sec.roles[OPERATOR].usernames == ("bob",)
    bad = {
        "[tls]\nca = 'nope.pem'\ncert = 'x'\nkey = 'y'\n": "not a readable file",
        f"[tls]\nca = '{d / 'quadsil-ca.pem'}'\n": "missing --zenoh-tls-cert",
        "[tls]\ncafile = 'x'\n": "unknown key 'cafile'",
        "[roles.admin]\nusernames = ['x']\n": "unknown role 'admin'",
        "[auth]\nuser = 'bob'\n": "both user and password",
    }
    for text, message in bad.items():
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(SecurityError, match=message):
            load_security(tmp_path / "bad.toml")


def test_router_refuses_plain_tcp_off_host_before_binding(pki, tmp_path, capsys):
    bad = [sys.executable, "-m", "quadsil.cli", "router", "--allow-remote",
           "--zenoh-listen", "tcp/192.0.2.1:7447"]  # fmt: skip
    proc = subprocess.run(bad, cwd=REPO, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "tls/192.0.2.1:7447" in lines[0] and "--insecure" in lines[0]
    assert "--zenoh-security" in lines[0]
    # the same with TLS files validates (--check binds nothing)
    d = Path(pki["dir"])
    sec = write_security_file(tmp_path / "r.toml", d / "quadsil-ca.pem",
                              (d / "router.pem", d / "router.key"))  # fmt: skip
    ok = ["router", "--allow-remote", "--zenoh-listen", "tls/192.0.2.1:7447", "--zenoh-security",
          str(sec), "--check"]  # fmt: skip
    assert quadsil_main(ok) == 0
    assert "mutual TLS" in capsys.readouterr().out
    assert quadsil_main(["router", "--allow-remote", "--insecure", "--zenoh-listen",
                         "tcp/192.0.2.1:7447", "--check"]) == 0  # fmt: skip
    assert "INSECURE" in capsys.readouterr().out
    assert quadsil_main(["record", "--zenoh-connect", "tls/127.0.0.1:7447", "--duration", "1"]) == 2
    assert "needs TLS files" in capsys.readouterr().err


def test_record_over_tls(pki, tmp_path, capsys):
    d = Path(pki["dir"])
    sec = write_security_file(tmp_path / "o.toml", d / "quadsil-ca.pem",
                              (d / "observer-1.pem", d / "observer-1.key"))  # fmt: skip
    with stack(pki["router"]) as (peer, _handler, tls):
        pub = peer.declare_publisher("quadsil/v0/status")
        stop = threading.Event()

        def put_until_stopped() -> None:
            while not stop.wait(0.05):
                pub.put(_status_bytes(1.0))

        th = threading.Thread(target=put_until_stopped)
        th.start()
        try:
            code = quadsil_main(["record", "--zenoh-connect", tls, "--zenoh-security", str(sec),
                                 "--out", str(tmp_path / "rec"), "--duration", "1.5"])  # fmt: skip
        finally:
            stop.set()
            th.join()
            pub.undeclare()
    assert code == 0
    lines = (tmp_path / "rec" / "v0" / "status.jsonl").read_text().splitlines()
    assert lines and json.loads(lines[0])["mode"] == "OFFBOARD"


def test_two_hosts_topology_of_the_docs(pki):
    """Host B's router joins host A's over TLS and carries host-b's role (operator) for the
    scripts behind it, which stay on loopback; a certificate that names no address (laptop-1)
    still connects straight to A as a client."""
    d = Path(pki["dir"])
    ca = (d / "quadsil-ca.pem", d / "quadsil-ca.key")
    host_b = ZenohSecurity(ca[0], *make_cert(d, ca, "host-b"))
    laptop = ZenohSecurity(ca[0], *make_cert(d, ca, "laptop-1", alt_names=("DNS:laptop-1",)))
    roles = {OPERATOR: Subjects(cert_common_names=("host-b",)),
             OBSERVER: Subjects(cert_common_names=("laptop-1",))}  # fmt: skip
    router_a = ZenohSecurity(ca[0], pki["router"].cert, pki["router"].key, roles=roles)
    with stack(router_a) as (_peer, handler, tls):
        local_b = loopback_endpoint(free_tcp_port())
        router_b = open_session(mode=SessionMode.ROUTER, listen=[local_b], connect=[tls],
                                security=host_b)  # fmt: skip
        try:
            with Vehicle("v0", local_b, timeout_s=2.0) as script:  # plain loopback on B
                wait_until(lambda: _answers(script), 5.0, "A's mission service through B")
                assert script.start("circle")["state"] == "running"
            with Vehicle("v0", tls, security=laptop, timeout_s=2.0) as obs:
                assert obs.status()["state"] == "running"
                with pytest.raises(NoServerError):
                    obs.stop()
        finally:
            router_b.close()
    assert handler.calls == [("start", "circle")]


def _answers(vehicle: Vehicle) -> bool:
    try:
        vehicle.status()
    except NoServerError:
        return False
    return True


def test_commands_share_one_spelling_and_hand_it_to_children(pki):
    """fly_telemetry with security (what quadsil fly and up take): the options are checked
    before anything starts and handed on to the vehicle and autopilot processes."""
    import argparse

    from quadsil.runtime import fly_telemetry
    from quadsil.runtime.errors import UsageError
    from quadsil.runtime.zenoh_options import check_zenoh_endpoints

    sec = pki["observer-1"]
    p = argparse.ArgumentParser()
    fly_telemetry.add_arguments(p, security=True)
    tls_options = ["--zenoh-tls-ca", str(sec.ca), "--zenoh-tls-cert", str(sec.cert),
                   "--zenoh-tls-key", str(sec.key)]  # fmt: skip
    args = p.parse_args(["--zenoh-connect", "tls/127.0.0.1:7500", *tls_options])
    assert check_zenoh_endpoints(args, "--zenoh-listen", "--zenoh-connect").tls
    [(_name, cmd)] = fly_telemetry.FlyTelemetry(args).commands([("vehicle", ["quadsil"])])
    assert cmd == ["quadsil", "--zenoh-connect", "tls/127.0.0.1:7500", *tls_options]
    with pytest.raises(UsageError, match="--zenoh-connect: .*needs TLS files"):
        check_zenoh_endpoints(p.parse_args(["--zenoh-connect", "tls/127.0.0.1:7500"]),
                              "--zenoh-connect")  # fmt: skip
    with pytest.raises(UsageError, match="--zenoh-tls-key"):
        check_zenoh_endpoints(p.parse_args(["--zenoh-tls-ca", str(sec.ca)]))
    # without security the options stay as they were: loopback tcp only, at parse time
    plain = argparse.ArgumentParser()
    fly_telemetry.add_arguments(plain)
    with pytest.raises(SystemExit):
        plain.parse_args(["--zenoh-connect", "tls/127.0.0.1:7500"])
