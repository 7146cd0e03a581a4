"""``quadsil router``: a Zenoh session in router mode (``zenohd`` is not needed).

    quadsil router [--zenoh-listen tcp/127.0.0.1:7447] [--zenoh-connect ENDPOINT ...]
                   [--allow-remote]
                   [--zenoh-security FILE.toml] [--zenoh-tls-ca/-cert/-key FILE] [--insecure]

It forwards data, queries and declarations between the sessions connected to it and, with
``--zenoh-connect``, to other routers — how sessions on two machines meet (docs/telemetry.md,
"Two machines"). Multicast scouting stays off; endpoints other than tcp/127.0.0.1 need
``--allow-remote`` and tls/ with TLS files (plain tcp only with ``--insecure``); the security
file's roles become its access control. Every endpoint is checked before anything binds.
Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import threading

from quadsil.runtime.errors import UsageError
from quadsil.runtime.zenoh_options import (
    add_renamed_option,
    add_zenoh_security_arguments,
    zenoh_security,
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadsil.bridge.zenoh.session import DEFAULT_ENDPOINT

    p = sub.add_parser("router", help="run a Zenoh router (sessions on several machines)")
    p.add_argument("--zenoh-listen", action="append", default=None, metavar="ENDPOINT",
                   help=f"endpoint to listen on (repeatable; default {DEFAULT_ENDPOINT})")
    p.add_argument("--zenoh-connect", action="append", default=None, metavar="ENDPOINT",
                   help="router or session endpoint to reach (repeatable; default none)")
    add_renamed_option(p, "--listen", "--zenoh-listen")
    add_renamed_option(p, "--connect", "--zenoh-connect")
    p.add_argument(
        "--check", action="store_true", help="validate the options and exit (binds nothing)"
    )
    add_zenoh_security_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from quadsil.bridge.zenoh.session import (
        DEFAULT_ENDPOINT,
        EndpointError,
        SessionMode,
        session_config,
        zenoh_error_text,
    )

    listen = args.zenoh_listen or [DEFAULT_ENDPOINT]
    connect = args.zenoh_connect or []
    security = zenoh_security(args)
    try:
        cfg = session_config(mode=SessionMode.ROUTER, listen=listen, connect=connect,
                             allow_remote=args.allow_remote, security=security)  # fmt: skip
    except (EndpointError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    summary = _summary(security)
    if args.check:
        print(f"quadsil router: would listen on {', '.join(listen)} ({summary})", flush=True)
        return 0
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise UsageError(f"cannot start the router on {', '.join(listen)}: "
                         f"{zenoh_error_text(exc)}") from None
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"quadsil router {session.zid()}: listening on {', '.join(listen)} ({summary})",
              flush=True)  # fmt: skip
        for endpoint in connect:
            print(f"  connecting to {endpoint}", flush=True)
        while not stop.wait(0.2):
            pass
    finally:
        session.close()
        for s, h in old.items():
            signal.signal(s, h)
    print("quadsil router: stopped", flush=True)
    return 0


def _summary(security) -> str:
    """What protects the router's links, in words (its first line)."""
    if security is None:
        return "no TLS: loopback only"
    parts = ["mutual TLS" if security.tls else "no TLS"]
    if security.dictionary_file is not None:
        parts.append("user/password")
    if security.roles:
        parts.append("roles " + ", ".join(sorted(security.roles)) + ", default deny")
    if security.insecure:
        parts.append("INSECURE plain tcp allowed")
    return "; ".join(parts)
