"""Helpers for the Zenoh tests, and (run as a script) a subscriber in another process.

    python tests/zenoh_harness.py --connect tcp/127.0.0.1:PORT --key 'quadsil/v0/**' --out F

The subscriber records (key, t) of every message until an ``events`` message of kind "end"
arrives (or 60 s pass), then writes ``{"samples": [[key, t], ...]}`` to F and exits 0.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

HARNESS = Path(__file__).resolve()
REPO = HARNESS.parents[1]


def wait_until(cond: Callable[[], bool], timeout_s: float, what: str, period_s=0.02) -> None:
    """Poll ``cond`` until true; AssertionError naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        time.sleep(period_s)


def stop_process(p: subprocess.Popen, timeout_s: float = 10.0) -> None:
    """SIGTERM by pid, wait, SIGKILL if it stays."""
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGTERM)
    try:
        p.wait(timeout_s)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGKILL)
        p.wait(5.0)


@contextlib.contextmanager
def private_mesh() -> Iterator[tuple[str, object]]:
    """A Zenoh session listening on a free loopback port, held by the test: (its endpoint,
    the session). Processes given ``--zenoh-connect`` that endpoint publish into it and not
    into the machine's shared 7447 mesh, whose holder (another run) may exit mid-test."""
    from quadsil.bridge.zenoh.session import free_tcp_port, loopback_endpoint, open_session

    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    try:
        yield endpoint, session
    finally:
        session.close()


@contextlib.contextmanager
def started(cmd: list[str], **kwargs) -> Iterator[subprocess.Popen]:
    """A subprocess stopped by pid on exit, whatever happens."""
    env = dict(os.environ)
    env.setdefault("PYTHONUNBUFFERED", "1")
    p = subprocess.Popen(cmd, cwd=kwargs.pop("cwd", REPO), env=env, **kwargs)
    try:
        yield p
    finally:
        stop_process(p)


def subscriber_cmd(connect: str, key: str, out: Path) -> list[str]:
    return [sys.executable, str(HARNESS), "--connect", connect, "--key", key, "--out", str(out)]


def main() -> int:
    from quadsil.bridge.zenoh.session import (
        SessionMode,
        open_session,
    )

    ap = argparse.ArgumentParser()
    ap.add_argument("--connect", required=True)
    ap.add_argument("--key", required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--timeout", type=float, default=60.0)
    args = ap.parse_args()
    done = threading.Event()
    samples: list[tuple[str, float, str]] = []
    lock = threading.Lock()
    signal.signal(signal.SIGTERM, lambda *_: done.set())

    def on_sample(s) -> None:
        key = str(s.key_expr)
        try:
            msg = json.loads(s.payload.to_bytes())
        except ValueError:
            return
        with lock:
            samples.append((key, msg.get("t"), msg.get("schema")))
        if key.endswith("/events") and msg.get("kind") == "end":
            done.set()

    session = open_session(mode=SessionMode.CLIENT, connect=[args.connect])
    try:
        sub = session.declare_subscriber(args.key, on_sample)
        done.wait(args.timeout)
        sub.undeclare()
    finally:
        session.close()
    with lock:
        args.out.write_text(json.dumps({"samples": samples}))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(REPO))
    raise SystemExit(main())
