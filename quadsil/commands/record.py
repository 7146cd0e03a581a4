"""``quadsil record``: every ``quadsil/**`` message into one JSON-lines file per vehicle/topic.

    quadsil record [--zenoh-connect tcp/127.0.0.1:7447] [--out DIR] [--duration S]
                   [--key quadsil/**]
                   [--allow-remote --zenoh-security FILE.toml]   (tls/ off this host)

A client session to ``--zenoh-connect`` subscribes to the key expression; each message is written as
one line of ``DIR/<vehicle>/<topic>.jsonl`` (a topic with several chunks, e.g. ``reference/in``,
becomes ``reference.in.jsonl``), as received (payloads that are not JSON objects are wrapped
as ``{"key", "raw"}``), and flushed at once, so the files can be read while it runs. It stops
on SIGINT/SIGTERM or after ``--duration`` wall seconds and prints how many messages it wrote
per file.
"""

from __future__ import annotations

import argparse
import json
import queue
import signal
import sys
import time
from pathlib import Path
from typing import IO

from quadsil.runtime.errors import UsageError
from quadsil.runtime.zenoh_options import (
    add_renamed_option,
    add_zenoh_security_arguments,
    zenoh_security,
)

DEFAULT_KEY = "quadsil/**"


def add_parser(sub: argparse._SubParsersAction) -> None:
    from quadsil.bridge.zenoh.session import DEFAULT_ENDPOINT

    p = sub.add_parser("record", help="record Zenoh telemetry to JSON-lines files")
    p.add_argument("--zenoh-connect", default=DEFAULT_ENDPOINT, metavar="ENDPOINT",
                   help=f"the quadsil session to record (default {DEFAULT_ENDPOINT})")
    add_renamed_option(p, "--connect", "--zenoh-connect")
    p.add_argument("--out", type=Path, default=Path("recording"), metavar="DIR",
                   help="output directory (default ./recording)")
    p.add_argument("--duration", type=float, default=None, help="wall seconds (default: until ^C)")
    p.add_argument("--key", default=DEFAULT_KEY, help="key expression to record")
    add_zenoh_security_arguments(p)
    p.set_defaults(func=run)


def file_for(out: Path, key: str) -> Path:
    """Where a message on ``key`` goes (``out/<vehicle>/<topic>.jsonl``)."""
    from quadsil.bridge.zenoh.telemetry_schema import split_key

    parts = split_key(key)
    if parts is None:
        return out / "_other" / (key.replace("/", ".") + ".jsonl")
    vehicle, topic = parts
    return out / vehicle / (topic.replace("/", ".") + ".jsonl")


def _line(key: str, data: bytes) -> str:
    try:
        obj = json.loads(data)
        if isinstance(obj, dict):
            return json.dumps(obj, separators=(",", ":"))
    except (ValueError, UnicodeDecodeError):
        pass
    return json.dumps({"key": key, "raw": data.decode("utf-8", errors="replace")})


def run(args: argparse.Namespace) -> int:
    import zenoh

    from quadsil.bridge.zenoh.session import (
        EndpointError,
        SessionMode,
        open_session,
        zenoh_error_text,
    )

    if args.duration is not None and not args.duration > 0:
        raise UsageError("--duration must be positive")
    try:
        zenoh.KeyExpr(args.key)
    except zenoh.ZError as exc:
        raise UsageError(f"--key {args.key!r} is not a key expression: "
                         f"{zenoh_error_text(exc)}") from None
    security = zenoh_security(args)
    stop = {"flag": False}

    def _on_signal(_signum, _frame) -> None:
        stop["flag"] = True

    old = {s: signal.signal(s, _on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    inbox: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    files: dict[Path, IO[str]] = {}
    counts: dict[Path, int] = {}
    try:
        try:
            session = open_session(mode=SessionMode.CLIENT, connect=[args.zenoh_connect],
                                   allow_remote=args.allow_remote, security=security)  # fmt: skip
        except EndpointError as exc:
            raise UsageError(str(exc)) from None
        except zenoh.ZError as exc:
            raise UsageError(f"cannot connect to {args.zenoh_connect} ({zenoh_error_text(exc)}): "
                             "is quadsil up, fly or a router running there?") from None
        try:
            sub = session.declare_subscriber(
                args.key, lambda s: inbox.put((str(s.key_expr), s.payload.to_bytes()))
            )
            print(f"quadsil record: {args.key} from {args.zenoh_connect} into {args.out}",
                  flush=True)
            deadline = None if args.duration is None else time.monotonic() + args.duration
            while not stop["flag"] and (deadline is None or time.monotonic() < deadline):
                try:
                    key, data = inbox.get(timeout=0.1)
                except queue.Empty:
                    continue
                _write(files, counts, args.out, key, data)
            sub.undeclare()
            while True:  # what arrived before the subscriber went
                try:
                    key, data = inbox.get_nowait()
                except queue.Empty:
                    break
                _write(files, counts, args.out, key, data)
        finally:
            session.close()
    finally:
        for fh in files.values():
            fh.close()
        for s, h in old.items():
            signal.signal(s, h)
    total = sum(counts.values())
    print(f"quadsil record: {total} messages in {len(counts)} files", flush=True)
    for path, n in sorted(counts.items()):
        sys.stdout.write(f"  {path}: {n}\n")
    return 0


def _write(files: dict, counts: dict, out: Path, key: str, data: bytes) -> None:
    path = file_for(out, key)
    fh = files.get(path)
    if fh is None:
        path.parent.mkdir(parents=True, exist_ok=True)
        fh = files[path] = open(path, "a", encoding="utf-8")  # noqa: SIM115 (kept open)
        counts[path] = 0
    fh.write(_line(key, data) + "\n")
    fh.flush()
    counts[path] += 1
