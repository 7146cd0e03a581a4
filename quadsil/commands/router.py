"""``quadsil router``: a Zenoh session in router mode (``zenohd`` is not needed).

    quadsil router [--listen tcp/127.0.0.1:7447] [--connect ENDPOINT ...] [--allow-remote]

It forwards data, queries and declarations between the sessions connected to it and, with
``--connect``, to other routers — how sessions on two machines meet (docs/telemetry.md,
"Two machines"). Multicast scouting stays off; endpoints other than tcp/127.0.0.1 need
``--allow-remote``. Runs until SIGINT/SIGTERM.
"""

from __future__ import annotations

import argparse
import signal
import threading

from quadsil.runtime.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadsil.bridge.zenoh.session import DEFAULT_ENDPOINT

    p = sub.add_parser("router", help="run a Zenoh router (sessions on several machines)")
    p.add_argument(
        "--listen", action="append", default=None, help=f"endpoint (default {DEFAULT_ENDPOINT})"
    )
    p.add_argument("--connect", action="append", default=None, help="router endpoint to reach")
    p.add_argument(
        "--allow-remote",
        action="store_true",
        help="allow endpoints not on 127.0.0.1 (to reach other machines)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from quadsil.bridge.zenoh.session import (
        DEFAULT_ENDPOINT,
        EndpointError,
        SessionMode,
        open_session,
    )

    listen = args.listen or [DEFAULT_ENDPOINT]
    connect = args.connect or []
    try:
        session = open_session(
            mode=SessionMode.ROUTER,
            listen=listen,
            connect=connect,
            allow_remote=args.allow_remote,
        )
    except EndpointError as exc:
        raise UsageError(str(exc)) from None
    except zenoh.ZError as exc:
        raise UsageError(f"cannot start the router on {', '.join(listen)}: {exc}") from None
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"quadsil router {session.zid()}: listening on {', '.join(listen)}", flush=True)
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
