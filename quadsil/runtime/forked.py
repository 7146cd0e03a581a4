"""A function run in a forked copy of this process while this one goes on.

:class:`Forked` forks at construction; the child runs the function, sends its result (or the
exception it raised) back pickled through a pipe and ends with ``os._exit`` (none of the
parent's clean-up runs twice). :meth:`Forked.result` waits for it; :meth:`Forked.cancel`
stops it by pid. ``gated=True``: the child is forked now (before this process starts threads)
but runs the function only once :meth:`Forked.go` (or ``result``) says so; it ends without
running it if this process closes the gate first (cancelled, or gone). ``background=True``: the
child ignores SIGINT (a terminal's Ctrl-C is this process's to handle, and it cancels the
child). ``idle=True``: the child runs only on CPU time nothing else wants (Linux SCHED_IDLE;
an unprivileged process cannot raise it back, so where it must not starve
:func:`first_result` races it against a copy at normal priority). Without ``os.fork``, or
when the child gives no result (e.g. a result that cannot be pickled), the function runs in
this process when the result is asked for, so the answer is the same either way.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import select
import signal
from collections.abc import Callable
from typing import Any


def _run_when_idle() -> None:
    """This process on the CPU only when nothing else wants it: Linux's SCHED_IDLE (any other
    task that wakes takes the CPU at once), else the lowest nice level."""
    try:
        os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    except (AttributeError, OSError):
        with contextlib.suppress(OSError):
            os.nice(19)


class Forked:
    """``fn(*args)`` running in a forked child (module doc)."""

    def __init__(self, fn: Callable[..., Any], *args: Any, background: bool = False,
                 gated: bool = False, idle: bool = False) -> None:
        self._fn, self._args = fn, args
        self._pid: int | None = None
        self._read_fd = -1
        self._gate_fd = -1  # the write end of the gate; closed once the child may run
        if not hasattr(os, "fork"):
            return
        read_fd, write_fd = os.pipe()
        gate_read, gate_write = os.pipe() if gated else (-1, -1)
        pid = os.fork()
        if pid == 0:  # the child
            code = 1
            try:
                os.close(read_fd)
                if background:
                    signal.signal(signal.SIGINT, signal.SIG_IGN)
                if idle:
                    _run_when_idle()
                if gated:
                    os.close(gate_write)
                    if os.read(gate_read, 1) != b"g":  # the gate closed unopened
                        os._exit(code)
                try:
                    outcome = (True, fn(*args))
                except Exception as exc:  # the parent raises it
                    outcome = (False, exc)
                payload = pickle.dumps(outcome)  # if it cannot be pickled: no result
                with os.fdopen(write_fd, "wb") as fh:
                    fh.write(payload)
                code = 0
            finally:
                os._exit(code)
        os.close(write_fd)
        if gated:
            os.close(gate_read)
        self._pid, self._read_fd, self._gate_fd = pid, read_fd, gate_write

    def go(self) -> None:
        """Let a gated child run the function (no-op once said, or without a gate)."""
        fd, self._gate_fd = self._gate_fd, -1
        if fd >= 0:
            with contextlib.suppress(OSError):  # a child already gone: result() tells
                os.write(fd, b"g")
            os.close(fd)

    def cancel(self) -> None:
        """Stop the child by pid (its result no longer wanted); reaped, nothing computed
        here. A no-op once the result is in."""
        pid, self._pid = self._pid, None
        if self._gate_fd >= 0:
            os.close(self._gate_fd)
            self._gate_fd = -1
        if pid is None:
            return
        os.close(self._read_fd)
        with contextlib.suppress(ProcessLookupError):
            os.kill(pid, signal.SIGKILL)
        os.waitpid(pid, 0)

    def done(self) -> bool:
        """True once the child has ended or begun to send its result (it never blocks)."""
        if self._pid is None:
            return False
        return bool(select.select([self._read_fd], [], [], 0.0)[0])

    def result(self) -> Any:
        """The function's result (its exception raised here)."""
        if self._pid is None:
            return self._fn(*self._args)
        self.go()
        data = self._collect()
        if not data:
            return self._fn(*self._args)
        return _unpickled(data)

    def _collect(self) -> bytes:
        """The child's pickled outcome (b"" if it ended without one), the child reaped."""
        pid, self._pid = self._pid, None
        data = b""
        try:
            with os.fdopen(self._read_fd, "rb") as fh:
                data = fh.read()
        finally:
            if not data:  # interrupted, or the child ended without a result: stop it by pid
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)
            os.waitpid(pid, 0)
        return data


def _unpickled(data: bytes) -> Any:
    ok, value = pickle.loads(data)
    if not ok:
        raise value
    return value


def first_result(runs: list[Forked]) -> Any:
    """The result of whichever of ``runs`` (children of the same function and arguments)
    sends one first; the others cancelled. Gated ones are let go; if none gives a result, the
    function runs here (as :meth:`Forked.result`)."""
    live = [r for r in runs if r._pid is not None]
    for r in live:
        r.go()
    try:
        while live:
            ready = select.select([r._read_fd for r in live], [], [])[0]
            for r in [r for r in live if r._read_fd in ready]:
                live.remove(r)
                data = r._collect()
                if data:
                    return _unpickled(data)
    finally:
        for r in live:
            r.cancel()
    return runs[0]._fn(*runs[0]._args)


__all__ = ["Forked", "first_result"]
