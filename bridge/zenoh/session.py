"""The one place that builds Zenoh session configurations (docs/telemetry.md).

* multicast scouting is always disabled (no discovery traffic leaves the host);
* every endpoint is ``tcp/127.0.0.1:<port>`` unless ``allow_remote=True`` is passed; off
  this host it must be ``tls/`` with TLS files (mutual TLS), plain tcp only ``insecure``;
* :class:`~quadsil.bridge.zenoh.security.ZenohSecurity` adds TLS, user/password and the
  role rules of :mod:`quadsil.bridge.zenoh.access`;
* gossip scouting stays on (unicast over existing links), so peers that connected to one
  listener find each other's loopback listeners; peers that publish must therefore listen
  themselves (``tcp/127.0.0.1:0`` picks a free port); a router also connects to the peers
  it hears of (``ROUTER_AUTOCONNECT``), so it reaches every process of a mesh.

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
import re
import socket
from collections.abc import Sequence

import zenoh

from quadsil.bridge.zenoh.access import access_control
from quadsil.bridge.zenoh.security import ZenohSecurity

log = logging.getLogger(__name__)

DEFAULT_PORT = 7447
LOOPBACK_HOST = "127.0.0.1"
DEFAULT_ENDPOINT = f"tcp/{LOOPBACK_HOST}:{DEFAULT_PORT}"
#: Gossip autoconnect of a router (peers keep zenoh's default): the router connects to the
#: peers it hears of from its neighbours, never to another router (those are named).
ROUTER_AUTOCONNECT = json.dumps({"router": ["peer"], "peer": ["router", "peer"]})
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


def validate_endpoint(
    endpoint: str, allow_remote: bool = False, security: ZenohSecurity | None = None
) -> str:
    """Return ``endpoint`` if allowed, else EndpointError with one line naming the fix.

    tcp on 127.0.0.1 always; tls (anywhere) needs ``security`` with TLS files; an address off
    this host needs ``allow_remote`` and tls, or tcp with ``security.insecure`` (warned once).
    Multicast and broadcast addresses are refused even then; so is every other transport.
    """
    proto, host, port = parse_endpoint(endpoint)
    if proto not in ("tcp", "tls"):
        raise EndpointError(f"endpoint {endpoint!r}: only tcp and tls endpoints are allowed")
    if proto == "tls" and (security is None or not security.tls):
        raise EndpointError(f"endpoint {endpoint!r} needs TLS files: {TLS_FIX}")
    if host == LOOPBACK_HOST:
        return endpoint
    if not allow_remote:
        raise EndpointError(
            f"endpoint {endpoint!r} is not on {LOOPBACK_HOST}: to span machines through a "
            "router, allow remote endpoints (--allow-remote; allow_remote=True in Python) "
            "and use tls"
        )
    try:
        addr = ipaddress.ip_address(host)
    except ValueError:
        addr = None  # a host name: resolved by zenoh, the user opted in
    if addr is not None and (
        addr.is_multicast or (addr.version == 4 and str(addr) == "255.255.255.255")
    ):
        raise EndpointError(f"endpoint {endpoint!r}: multicast/broadcast addresses are refused")
    if proto == "tcp":
        if security is None or not security.insecure:
            raise EndpointError(
                f"endpoint {endpoint!r} would leave this host unencrypted: use "
                f"tls/{host}:{port} with {TLS_FIX}, or pass --insecure"
            )
        _warn_insecure(endpoint)
    return endpoint


#: How to give a session its TLS files, in words (error messages).
TLS_FIX = "--zenoh-security FILE.toml or --zenoh-tls-ca/--zenoh-tls-cert/--zenoh-tls-key"
_warned_insecure: list[str] = []


def _warn_insecure(endpoint: str) -> None:
    if not _warned_insecure:
        log.warning("--insecure: %s is plain tcp off this host (anyone on the path can read "
                    "and inject messages)", endpoint)  # fmt: skip
    _warned_insecure.append(endpoint)


def session_config(
    mode: SessionMode | str = SessionMode.PEER,
    listen: Sequence[str] | None = None,
    connect: Sequence[str] | None = None,
    router: str | None = None,
    allow_remote: bool = False,
    gossip: bool | None = None,
    security: ZenohSecurity | None = None,
) -> zenoh.Config:
    """A zenoh Config with quadsil's rules (module doc).

    ``listen`` defaults to ``[tcp/127.0.0.1:7447]`` for peers and routers and must be empty
    for clients; ``connect`` defaults to none. ``router`` is a router endpoint added to the
    connect list. ``gossip`` defaults to on for peers and routers, off for clients (a client
    talks to one session only). ``security`` adds mutual TLS, user/password and access
    control (:func:`security_json`). Raises :class:`EndpointError` for a refused endpoint.
    """
    mode = SessionMode(mode)
    if listen is None:
        listen = [] if mode is SessionMode.CLIENT else [DEFAULT_ENDPOINT]
    listen = [validate_endpoint(e, allow_remote, security) for e in listen]
    connect = [validate_endpoint(e, allow_remote, security) for e in (connect or [])]
    if router is not None:
        connect.append(validate_endpoint(router, allow_remote, security))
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
    if mode is SessionMode.ROUTER and gossip:
        # A router joins every peer of the mesh it connects to (zenoh's routers connect to
        # no gossiped peer by default, and peers route nothing for each other): without it,
        # a router in front of `quadsil up` reaches only the session holding its endpoint.
        cfg.insert_json5("scouting/gossip/autoconnect", ROUTER_AUTOCONNECT)
    if security is not None:
        if security.roles and mode is SessionMode.CLIENT:
            raise EndpointError("roles are for a session others connect to (a router)")
        for key, value in security_json(security).items():
            cfg.insert_json5(key, json.dumps(value))
    return cfg


def security_json(security: ZenohSecurity) -> dict[str, object]:
    """The Zenoh config entries (key -> JSON value) of ``security``.

    TLS: ``transport/link/tls`` with the CA as ``root_ca_certificate``, the certificate and
    key as both ``listen_*`` and ``connect_*``, ``enable_mtls`` and ``verify_name_on_connect``
    on (a peer's certificate must name the address it is reached at). ``transport/auth/usrpwd``
    with ``user``/``password`` and ``dictionary_file``; ``access_control`` from the roles.
    """
    out: dict[str, object] = {}
    if security.tls:
        cert, key = str(security.cert), str(security.key)
        out["transport/link/tls"] = {
            "root_ca_certificate": str(security.ca),
            "listen_certificate": cert, "listen_private_key": key,
            "connect_certificate": cert, "connect_private_key": key,
            "enable_mtls": True, "verify_name_on_connect": True,
        }  # fmt: skip
    usrpwd: dict[str, str] = {}
    if security.user is not None:
        usrpwd.update(user=security.user, password=str(security.password))
    if security.dictionary_file is not None:
        usrpwd["dictionary_file"] = str(security.dictionary_file)
    if usrpwd:
        out["transport/auth/usrpwd"] = usrpwd
    if security.roles:
        out["access_control"] = access_control(security.roles)
    return out


def is_multicast_disabled(cfg: zenoh.Config) -> bool:
    """True when ``cfg`` has multicast scouting off (what every quadsil config has)."""
    return json.loads(cfg.get_json("scouting/multicast/enabled")) is False


#: Sessions this process opened: Zenoh's runtime (its threads and descriptors) lives from the
#: first on, and a forked copy of the process cannot use it (quadsil/runtime/forked_command.py).
_opened: list[int] = [0]


def open_session(**kwargs) -> zenoh.Session:
    """``zenoh.open(session_config(**kwargs))``; the caller closes it."""
    _opened[0] += 1
    return zenoh.open(session_config(**kwargs))


def runtime_started() -> bool:
    """True once this process opened a Zenoh session (its runtime then runs, for good)."""
    return _opened[0] > 0


def open_process_session(
    connect: str | None = None,
    listen: str = DEFAULT_ENDPOINT,
    allow_remote: bool = False,
    security: ZenohSecurity | None = None,
) -> zenoh.Session:
    """The peer session of a quadsil process (vehicle, autopilot, offboard node).

    With ``connect`` (a router or another process), listen on a free loopback port and
    connect there. Without it, listen on ``listen`` (7447); if another process holds that
    port, listen on a free loopback port and connect to it instead, so N processes on one
    host form one mesh that a client reaches at 7447. ``security``: as for session_config.
    """
    kw = {"allow_remote": allow_remote, "security": security}
    if connect is not None:
        return open_session(listen=[ANY_LOOPBACK_PORT], connect=[connect], **kw)
    try:
        return open_session(listen=[listen], **kw)
    except zenoh.ZError as exc:
        if "in use" not in str(exc):
            raise
        log.info("%s is taken: joining the session that holds it", listen)
        return open_session(listen=[ANY_LOOPBACK_PORT], connect=[listen], **kw)


def zenoh_error_text(exc: BaseException) -> str:
    """A Zenoh error in a user's words: without the Rust source location zenoh appends
    (`` at /.../orchestrator.rs:447.``) and with endpoints written as they are typed."""
    text = _RUST_LOCATION.sub("", str(exc))
    return _SINGLE_ENDPOINT.sub(r"\1", text).strip()


#: `` at <path>.rs:<line>.`` at the end of a zenoh error's text.
_RUST_LOCATION = re.compile(r"\s+at\s+\S+\.rs:\d+\.?")
#: zenoh's ``Single(tcp/127.0.0.1:1)`` for one endpoint.
_SINGLE_ENDPOINT = re.compile(r"Single\(([^()]*)\)")


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that was free a moment ago (tests, benchmarks)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK_HOST, 0))
        return int(s.getsockname()[1])


def loopback_endpoint(port: int) -> str:
    return f"tcp/{LOOPBACK_HOST}:{int(port)}"
