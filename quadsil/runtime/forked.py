"""A function run in a forked copy of this process while this one goes on.

:class:`Forked` forks at construction; the child runs the function, sends its result (or the
exception it raised) back pickled through a pipe and ends with ``os._exit`` (none of the
parent's clean-up runs twice). :meth:`Forked.result` waits for it. Without ``os.fork``, or
when the child gives no result (e.g. a result that cannot be pickled), the function runs in
this process when the result is asked for, so the answer is the same either way.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import signal
from collections.abc import Callable
from typing import Any


class Forked:
    """``fn(*args)`` running in a forked child (module doc)."""

    def __init__(self, fn: Callable[..., Any], *args: Any) -> None:
        self._fn, self._args = fn, args
        self._pid: int | None = None
        self._read_fd = -1
        if not hasattr(os, "fork"):
            return
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:  # the child
            code = 1
            try:
                os.close(read_fd)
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
        self._pid, self._read_fd = pid, read_fd

    def result(self) -> Any:
        """The function's result (its exception raised here)."""
        if self._pid is None:
            return self._fn(*self._args)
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
        if not data:
            return self._fn(*self._args)
        ok, value = pickle.loads(data)
        if not ok:
            raise value
        return value


__all__ = ["Forked"]
