"""The one place that builds Zenoh session configurations (docs/telemetry.md).

* multicast scouting is always disabled (no discovery traffic leaves the host);
* every endpoint is ``tcp/127.0.0.1:<port>`` unless ``allow_remote=True`` is passed;
* gossip scouting stays on (unicast over existing links), so peers that connected to one
  listener find each other's loopback listeners; peers that publish must therefore listen
  themselves (``tcp/127.0.0.1:0`` picks a free port).

Roles (:class:`SessionMode`): ``peer`` listening on ``tcp/127.0.0.1:7447`` is a quadsil
process's session (:func:`open_process_session` listens on a free port and connects to 7447
when another process holds it, so N processes form one mesh); ``client`` is what scripts use
(:mod:`quadsil.bridge.zenoh.client`, ``quadsil record``), failing fast when nobody is there;
``router`` (``quadsil router``) forwards between sessions (and machines with
``allow_remote``). Sessions must be closed explicitly (``close()`` or ``with``): an
interpreter exiting with open sessions can hang in zenoh's teardown.
"""

from __future__ import annotations

import enum
import ipaddress
import json
import logging
import socket
from collections.abc import Sequence

import zenoh

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
LOOPBACK_HOST = "127.0.0.1"
DEFAULT_ENDPOINT = f"tcp/{LOOPBACK_HOST}:{DEFAULT_PORT}"
#: A loopback listener on a port the system picks (peers that connect elsewhere).
ANY_LOOPBACK_PORT = f"tcp/{LOOPBACK_HOST}:0"


class SessionMode(enum.Enum):
    PEER = "peer"
    CLIENT = "client"
    ROUTER = "router"


class EndpointError(ValueError):
    """An endpoint is malformed or not allowed (the message names it)."""


def parse_endpoint(endpoint: str) -> tuple[str, str, int]:
    """(protocol, host, port) of ``proto/host:port``; EndpointError when malformed.

    Zenoh endpoint metadata and configuration suffixes (``?...``, ``#...``) are refused: they
    can bind interfaces (``#iface=``) behind the caller's back.
    """
    if not isinstance(endpoint, str) or "/" not in endpoint:
        raise EndpointError(f"endpoint {endpoint!r} is not of the form tcp/127.0.0.1:PORT")
    if "?" in endpoint or "#" in endpoint:
        raise EndpointError(f"endpoint {endpoint!r}: metadata/config suffixes are not allowed")
    proto, _, address = endpoint.partition("/")
    host, sep, port_text = address.rpartition(":")
    if not sep or not host:
        raise EndpointError(f"endpoint {endpoint!r} has no host:port")
    if host.startswith("[") and host.endswith("]"):
        host = host[1:-1]
    try:
        port = int(port_text)
    except ValueError:
        raise EndpointError(f"endpoint {endpoint!r}: port {port_text!r} is not a number") from None
    if not 0 <= port <= 65535:
        raise EndpointError(f"endpoint {endpoint!r}: port out of range")
    return proto, host, port


def validate_endpoint(endpoint: str, allow_remote: bool = False) -> str:
    """Return ``endpoint`` if allowed: tcp on 127.0.0.1, or (``allow_remote``) tcp anywhere.

    Multicast and broadcast addresses are refused even with ``allow_remote``; so is every
    transport but tcp (udp/quic/ws links are not part of quadsil's interface).
    """
    proto, host, _port = parse_endpoint(endpoint)
    if proto != "tcp":
        raise EndpointError(f"endpoint {endpoint!r}: only tcp endpoints are allowed")
    if host == LOOPBACK_HOST:
        return endpoint
    if not allow_remote:
        raise EndpointError(
            f"endpoint {endpoint!r} is not on {LOOPBACK_HOST}; pass allow_remote=True "
            "(--allow-remote) to span machines through a router"
        )
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        return endpoint  # a host name: resolved by zenoh, the user opted in
    if addr.is_multicast or (addr.version == 4 and str(addr) == "255.255.255.255"):
        raise EndpointError(f"endpoint {endpoint!r}: multicast/broadcast addresses are refused")
    return endpoint


def session_config(
    mode: SessionMode | str = SessionMode.PEER,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    router: str | None = None,
    allow_remote: bool = False,
    gossip: bool | None = None,
) -> zenoh.Config:
    """A zenoh Config with quadsil's rules (module doc).

    ``listen`` defaults to ``[tcp/127.0.0.1:7447]`` for peers and routers and must be empty
    for clients; ``connect`` defaults to none. ``router`` is a router endpoint added to the
    connect list. ``gossip`` defaults to on for peers and routers, off for clients (a client
    talks to one session only). Raises :class:`EndpointError` for a refused endpoint.
    """
    mode = SessionMode(mode)
    if listen is None:
        listen = [] if mode is SessionMode.CLIENT else [DEFAULT_ENDPOINT]
    listen = [validate_endpoint(e, allow_remote) for e in listen]
    connect = [validate_endpoint(e, allow_remote) for e in (connect or [])]
    if router is not None:
        connect.append(validate_endpoint(router, allow_remote))
    if mode is SessionMode.CLIENT:
        if listen:
            raise EndpointError("a client session does not listen; give connect endpoints")
        if not connect:
            raise EndpointError("a client session needs an endpoint to connect to")
    if gossip is None:
        gossip = mode is not SessionMode.CLIENT
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode.value))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", json.dumps(bool(gossip)))
    return cfg


def is_multicast_disabled(cfg: zenoh.Config) -> bool:
    """True when ``cfg`` has multicast scouting off (what every quadsil config has)."""
    return json.loads(cfg.get_json("scouting/multicast/enabled")) is False


def open_session(**kwargs) -> zenoh.Session:
    """``zenoh.open(session_config(**kwargs))``; the caller closes it."""
    return zenoh.open(session_config(**kwargs))


def open_process_session(
    connect: str | None = None,
    listen: str = DEFAULT_ENDPOINT,
    allow_remote: bool = False,
) -> zenoh.Session:
    """The peer session of a quadsil process (vehicle, autopilot, offboard node).

    With ``connect`` (a router or another process), listen on a free loopback port and
    connect there. Without it, listen on ``listen`` (7447); if another process holds that
    port, listen on a free loopback port and connect to it instead, so N processes on one
    host form one mesh that a client reaches at 7447.
    """
    if connect is not None:
        return open_session(
            listen=[ANY_LOOPBACK_PORT], connect=[connect], allow_remote=allow_remote
        )
    try:
        return open_session(listen=[listen], allow_remote=allow_remote)
    except zenoh.ZError as exc:
        if "in use" not in str(exc):
            raise
        log.info("%s is taken: joining the session that holds it", listen)
        return open_session(
            listen=[ANY_LOOPBACK_PORT], connect=[listen], allow_remote=allow_remote
        )


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (tests, benchmarks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK_HOST, 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int) -> str:
    return f"tcp/{LOOPBACK_HOST}:{int(port)}"
