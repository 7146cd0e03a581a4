"""A ``quadsil <command>`` process forked from this one, with what it has imported.

A new interpreter spends most of its start-up on NumPy, numba, numba's registries and the
project's modules (figures: bench/README.md). ``quadsil fly``, which has imported all of that
already, forks its vehicle and autopilot instead of starting them anew (:func:`fork_waiting`),
and ``quadsil up`` its vehicles and autopilots (:func:`fork_commands`; a swarm host starts
anew).
:class:`ForkedCommand` forks at construction, before this process opens sockets or starts
threads; the child closes every inherited file descriptor, then waits for its command line
(:meth:`ForkedCommand.start`) and runs it as ``python -m quadsil`` would (the package's
``__main__``, its output to the log file or this process's, stdin from /dev/null, the
parent's signal handlers, logging set-up and exit handlers dropped), and ends with
``os._exit``. It is a
process of its own, stopped by its pid like the others; the methods of
:class:`subprocess.Popen` the commands use (``pid``, ``poll``, ``wait``, ``returncode``) work
the same, and ps shows the command line Popen would have started (setproctitle). Where
``os.fork`` is missing, or a Zenoh session is open, :func:`start_command` starts the command
with :class:`subprocess.Popen`.
"""

from __future__ import annotations

import atexit
import contextlib
import gc
import importlib
import importlib.util
import logging
import os
import pickle
import runpy
import signal
import subprocess
import sys
import time
import traceback
from pathlib import Path

#: Exit code of a child whose command line never came (this process gave up on it).
NOT_STARTED = 0


class ForkedCommand:
    """One forked child waiting for its ``quadsil`` command line (module doc)."""

    def __init__(self) -> None:
        self.pid = -1
        self.returncode: int | None = None
        self.args: list[str] = []
        self._gate = -1  # write end of the pipe the command line comes through
        for stream in (sys.stdout, sys.stderr):  # nothing buffered here is written twice
            with contextlib.suppress(Exception):
                stream.flush()
        read_fd, write_fd = os.pipe()
        pid = os.fork()
        if pid == 0:
            _child(read_fd)  # never returns
        os.close(read_fd)
        self.pid, self._gate = pid, write_fd

    def start(self, argv: list[str], log_path: Path | None) -> None:
        """Run ``quadsil <argv>`` in the child, stdout and stderr to ``log_path`` (None:
        this process's)."""
        self.args = list(argv)
        data = pickle.dumps((list(argv), None if log_path is None else str(log_path)))
        fd, self._gate = self._gate, -1
        try:
            os.write(fd, len(data).to_bytes(4, "little") + data)
        except OSError:  # the child is gone already: poll() tells
            pass
        finally:
            os.close(fd)

    def cancel(self) -> None:
        """End a child whose command line was not sent (it exits with ``NOT_STARTED``; one
        that does not within 10 s is killed)."""
        if self._gate >= 0:
            os.close(self._gate)
            self._gate = -1
            try:
                self.wait(10.0)
            except subprocess.TimeoutExpired:
                self.kill()
                self.wait()

    def poll(self) -> int | None:
        if self.returncode is None:
            try:
                pid, status = os.waitpid(self.pid, os.WNOHANG)
            except ChildProcessError:  # reaped elsewhere
                self.returncode = -1
                return self.returncode
            if pid == self.pid:
                self.returncode = os.waitstatus_to_exitcode(status)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        """The exit code; :class:`subprocess.TimeoutExpired` after ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        delay = 0.0005
        while self.poll() is None:
            if deadline is not None and time.monotonic() >= deadline:
                raise subprocess.TimeoutExpired(self.args, timeout)
            time.sleep(delay)
            delay = min(delay * 2, 0.02)
        return self.returncode

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


def start_command(cmd: list[str], log_path: Path | None, forked: ForkedCommand | None):
    """``cmd`` (``[python, -m, quadsil, ...]``) started with its output to ``log_path`` (None:
    to this process's stdout and stderr), stdin from /dev/null: in ``forked`` when given,
    else with :class:`subprocess.Popen` (a log file is then opened here and returned to be
    closed by the caller). Returns (process, open file or None)."""
    if forked is not None:
        forked.start(cmd[3:], log_path)
        return forked, None
    if log_path is None:
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL), None
    fh = open(log_path, "w")  # noqa: SIM115 - the caller closes it
    return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh,
                            stderr=subprocess.STDOUT), fh


def fork_commands(cmds: list[tuple[str, list[str]]]) -> dict[str, ForkedCommand]:
    """A waiting child for each named ``python -m quadsil`` command of ``cmds`` (others, e.g.
    a swarm host's module, start anew), its command's module imported and its kernels loaded
    here first (:func:`fork_waiting`) so that every child has them; none where
    :func:`can_fork` says no."""
    wanted = {name: cmd for name, cmd in cmds
              if cmd[:3] == [sys.executable, "-m", "quadsil"]}  # fmt: skip
    if not wanted or not can_fork():
        return {}
    commands = []
    for cmd in wanted.values():
        command = next((a for a in cmd[3:] if not a.startswith("-")), None)
        if command is not None and importlib.util.find_spec(f"quadsil.commands.{command}"):
            commands.append(command)
    return fork_waiting(list(wanted), commands)


def fork_waiting(names: list[str], commands: list[str] | None = None) -> dict[str, ForkedCommand]:
    """A waiting child per name; first the compiled kernels of the quadsil ``commands`` the
    children will run loaded here (each command module's ``load_kernels``, where it has one),
    so that every child has them loaded, then this process's objects frozen out of its
    collections (they would otherwise copy every page the children share); none where
    :func:`can_fork` says no."""
    if not can_fork():
        return {}
    for command in dict.fromkeys(commands or []):
        load = getattr(importlib.import_module(f"quadsil.commands.{command}"), "load_kernels",
                       None)  # fmt: skip
        if load is not None:
            load()
    gc.freeze()
    return {name: ForkedCommand() for name in names}


def can_fork() -> bool:
    """True where :class:`ForkedCommand` works: POSIX, and no Zenoh runtime in this process
    yet (its threads would be missing in the copy, its descriptors closed)."""
    session = sys.modules.get("quadsil.bridge.zenoh.session")
    return hasattr(os, "fork") and not (session is not None and session.runtime_started())


def _child(read_fd: int) -> None:
    """The child's life: the command line, then the command, then ``os._exit``."""
    code = 1
    try:
        gc.freeze()  # the parent's objects: never collected here (nor their pages copied)
        for sig in (signal.SIGINT, signal.SIGTERM):  # the command installs its own
            signal.signal(sig, signal.SIG_DFL)
        _close_inherited(keep=read_fd)
        message = _read_message(read_fd)
        os.close(read_fd)
        if message is None:  # the parent gave up on this child
            os._exit(NOT_STARTED)
        argv, log_path = message
        _set_title(argv)
        _redirect(log_path)
        atexit._clear()  # the parent's exit handlers are not this process's
        root = logging.getLogger()
        for handler in list(root.handlers):  # cli.main configures logging as a new process
            root.removeHandler(handler)
        sys.argv = [sys.argv[0], *argv]
        try:  # what `python -m quadsil` runs (its modules are loaded here already)
            runpy.run_module("quadsil", run_name="__main__")
            code = 0
        except SystemExit as exc:  # its exit code (cli.entry's, or argparse's)
            code = 0 if exc.code is None else (exc.code if isinstance(exc.code, int) else 1)
        atexit._run_exitfuncs()
        logging.shutdown()
    except BaseException:  # noqa: BLE001 - the child must end here, saying why
        with contextlib.suppress(Exception):
            traceback.print_exc()
    finally:
        for stream in (sys.stdout, sys.stderr):
            with contextlib.suppress(Exception):
                stream.flush()
        os._exit(code)


def _set_title(argv: list[str]) -> None:
    """The command line ps and /proc/PID/cmdline show: the one ``subprocess.Popen`` would
    have started (``python -m quadsil <argv>``)."""
    try:
        from setproctitle import setproctitle  # noqa: PLC0415
    except ImportError:  # a dependency; without it the process shows its parent's line
        return
    setproctitle(" ".join([sys.executable, "-m", "quadsil", *argv]))


def _close_inherited(keep: int) -> None:
    """Close every descriptor above stderr but ``keep``: the parent's sockets, pipes and
    files stay the parent's (a pipe's end held here would hide its closing)."""
    try:
        fds = [int(n) for n in os.listdir("/proc/self/fd")]
    except OSError:
        fds = list(range(3, 1024))
    for fd in fds:
        if fd > 2 and fd != keep:
            with contextlib.suppress(OSError):
                os.close(fd)


def _read_message(fd: int) -> tuple[list[str], str | None] | None:
    head = _read_exactly(fd, 4)
    if head is None:
        return None
    body = _read_exactly(fd, int.from_bytes(head, "little"))
    return None if body is None else pickle.loads(body)


def _read_exactly(fd: int, n: int) -> bytes | None:
    data = b""
    while len(data) < n:
        chunk = os.read(fd, n - len(data))
        if not chunk:
            return None
        data += chunk
    return data


def _redirect(log_path: str | None) -> None:
    """stdout and stderr to ``log_path`` (created anew; None: kept), stdin from /dev/null, and
    Python's streams anew on them as a new interpreter opens them (the inherited ones may
    write to a descriptor closed here: a test runner's capture file)."""
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    os.close(null)
    if log_path is not None:
        log = os.open(log_path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        os.dup2(log, 1)
        os.dup2(log, 2)
        os.close(log)
    encoding = sys.getfilesystemencoding()
    sys.stdin = sys.__stdin__ = open(0, encoding=encoding, closefd=False)  # noqa: SIM115
    sys.stdout = sys.__stdout__ = open(1, "w", encoding=encoding, closefd=False)  # noqa: SIM115
    sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, encoding=encoding,  # noqa: SIM115
                                       errors="backslashreplace", closefd=False)
