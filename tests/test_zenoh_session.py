"""Zenoh session configs: loopback tcp only unless opted in, multicast scouting always off."""

from __future__ import annotations

import json

import pytest
import zenoh
from zenoh_harness import wait_until

from quadsil.bridge.zenoh.security import ZenohSecurity
from quadsil.bridge.zenoh.session import (
    DEFAULT_ENDPOINT,
    EndpointError,
    SessionMode,
    free_tcp_port,
    is_multicast_disabled,
    loopback_endpoint,
    open_process_session,
    open_session,
    session_config,
    validate_endpoint,
)


def _get(cfg: zenoh.Config, key: str):
    return json.loads(cfg.get_json(key))


def test_default_peer_listens_on_loopback_7447_without_multicast():
    cfg = session_config()
    assert _get(cfg, "mode") == "peer"
    assert _get(cfg, "listen/endpoints") == [DEFAULT_ENDPOINT] == ["tcp/127.0.0.1:7447"]
    assert _get(cfg, "connect/endpoints") == []
    assert _get(cfg, "scouting/multicast/enabled") is False
    assert _get(cfg, "scouting/gossip/enabled") is True
    assert is_multicast_disabled(cfg)
    # zenoh's own default leaves multicast scouting on: the rule is ours to enforce
    assert not is_multicast_disabled(zenoh.Config())


@pytest.mark.parametrize("mode", list(SessionMode))
def test_multicast_is_off_in_every_mode(mode):
    kw = {"connect": ["tcp/127.0.0.1:7447"]}
    if mode is SessionMode.CLIENT:
        kw["listen"] = []
    assert is_multicast_disabled(session_config(mode, **kw))


def test_client_connects_and_does_not_listen():
    cfg = session_config(SessionMode.CLIENT, connect=["tcp/127.0.0.1:7450"])
    assert _get(cfg, "listen/endpoints") == []
    assert _get(cfg, "connect/endpoints") == ["tcp/127.0.0.1:7450"]
    with pytest.raises(EndpointError):
        session_config(SessionMode.CLIENT)
    with pytest.raises(EndpointError):
        session_config(SessionMode.CLIENT, listen=["tcp/127.0.0.1:1"], connect=[DEFAULT_ENDPOINT])


def test_router_endpoint_is_added_to_connect():
    cfg = session_config(listen=["tcp/127.0.0.1:0"], router="tcp/127.0.0.1:7448")
    assert _get(cfg, "connect/endpoints") == ["tcp/127.0.0.1:7448"]


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp/0.0.0.0:7447",
        "tcp/192.168.1.2:7447",
        "tcp/[::]:7447",
        "tcp/localhost:7447",
        "udp/127.0.0.1:7447",
        "udp/224.0.0.224:7446",
        "quic/127.0.0.1:7447",
        "tcp/127.0.0.1:7447#iface=eth0",
        "tcp/127.0.0.1",
        "127.0.0.1:7447",
        "tcp/127.0.0.1:99999",
    ],
)
def test_refuses_everything_but_loopback_tcp(endpoint):
    with pytest.raises(EndpointError):
        validate_endpoint(endpoint)
    with pytest.raises(EndpointError):
        session_config(listen=[endpoint])
    with pytest.raises(EndpointError):
        session_config(listen=[], connect=[endpoint])
    with pytest.raises(EndpointError):
        session_config(listen=[], router=endpoint)


def test_remote_needs_explicit_opt_in_and_never_multicast():
    insecure = ZenohSecurity(insecure=True)  # plain tcp off the host (tls: test_zenoh_security)
    with pytest.raises(EndpointError, match="--insecure"):
        validate_endpoint("tcp/192.168.1.2:7447", allow_remote=True)
    assert validate_endpoint("tcp/192.168.1.2:7447", allow_remote=True, security=insecure)
    assert validate_endpoint("tcp/0.0.0.0:7447", allow_remote=True, security=insecure)
    cfg = session_config(SessionMode.ROUTER, listen=["tcp/0.0.0.0:7447"], allow_remote=True,
                         security=insecure)  # fmt: skip
    assert is_multicast_disabled(cfg)
    for bad in ("tcp/224.0.0.224:7446", "tcp/255.255.255.255:7447", "udp/192.168.1.2:7447"):
        with pytest.raises(EndpointError):
            validate_endpoint(bad, allow_remote=True, security=insecure)


def test_loopback_sessions_talk_and_7447_is_shared_by_fallback():
    port = free_tcp_port()
    ep = loopback_endpoint(port)
    got = []
    first = open_process_session(listen=ep)
    try:
        second = open_process_session(listen=ep)  # port taken: joins the first one
        try:
            client = open_session(mode=SessionMode.CLIENT, connect=[ep])
            try:
                sub = client.declare_subscriber("quadsil/**", lambda s: got.append(str(s.key_expr)))
                pubs = [
                    first.declare_publisher("quadsil/v0/x"),
                    second.declare_publisher("quadsil/v1/x"),
                ]
                wait_until(
                    lambda: all(p.matching_status.matching for p in pubs), 5.0, "matching"
                )
                for p in pubs:
                    p.put(b"{}")
                wait_until(lambda: len(set(got)) == 2, 5.0, "both samples")
                sub.undeclare()
            finally:
                client.close()
        finally:
            second.close()
    finally:
        first.close()
    assert set(got) == {"quadsil/v0/x", "quadsil/v1/x"}

