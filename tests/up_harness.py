"""``quadsil up`` for the end-to-end tests: on free instances, waited for until every vehicle
listens and every autopilot has bound its links, started again on other instances if a
port was taken meanwhile (checking that a port is free and the child binding it seconds
later are not atomic: another test run on the machine may take it in between), stopped by
pid, and no process of it left behind."""

from __future__ import annotations

import contextlib
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import psutil
from autopilot_harness import stop_process
from worker_instances import allowed
from zenoh_harness import wait_until

from quadsil.autopilot.process import port_free

#: Wall time ``quadsil up`` gets to have every process serving (imports on a loaded machine).
START_TIMEOUT_S = 90.0
ATTEMPTS = 4


def instances_free(first: int, n: int) -> bool:
    """HIL (TCP 4560+i), GCS, API and API-client (UDP 18570+i, 14580+i, 14540+i) free, and
    every instance this test process's (worker_instances)."""
    return all(
        allowed(i) and port_free(4560 + i, socket.SOCK_STREAM)
        and all(port_free(base + i, socket.SOCK_DGRAM) for base in (18570, 14580, 14540))
        for i in range(first, first + n)
    )


def _bound(procs: list[psutil.Process]) -> set[tuple[str, int]]:
    out = set()
    for p in procs:
        with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied):
            for c in p.net_connections(kind="inet"):
                if c.laddr:
                    out.add(("tcp" if c.type == socket.SOCK_STREAM else "udp", c.laddr.port))
    return out


def _serving(first: int, n: int) -> set[tuple[str, int]]:
    want = {("tcp", 4560 + i) for i in range(first, first + n)}
    return want | {("udp", base + i) for i in range(first, first + n) for base in (18570, 14580)}


def start_up(tmp_path, first: int, n: int = 1, speed: float | str | None = 2.0,
             extra: tuple[str, ...] = (), processes: int | None = None,
             ) -> tuple[subprocess.Popen | None, list]:
    """``quadsil up`` on instances ``first`` .. (``speed`` None: real time); (process,
    children) once its ``processes`` children (default two per vehicle) run, every vehicle
    listens and every autopilot has bound its links, else (None, []) with it stopped."""
    speed_args = [] if speed is None else [
        "--speed", speed if isinstance(speed, str) else f"{speed:g}"]
    proc = subprocess.Popen(
        [sys.executable, "-m", "quadsil", "up", "--vehicles", str(n),
         "--first-instance", str(first), *speed_args,
         "--params-dir", str(tmp_path / f"params-{first}"), *extra],
        cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
    )  # fmt: skip
    want = _serving(first, n)
    children: list[psutil.Process] = []
    deadline = time.monotonic() + START_TIMEOUT_S
    while proc.poll() is None and time.monotonic() < deadline:
        with contextlib.suppress(psutil.NoSuchProcess):
            children = psutil.Process(proc.pid).children()
        if len(children) == (processes or 2 * n) and want <= _bound(children):
            return proc, children
        time.sleep(0.1)
    # a child exited (a port was taken after our check) or it never came up
    stop_process(proc)
    _reap(children)
    return None, []


@contextlib.contextmanager
def running_up(
    tmp_path, n: int = 1, speed: float | str | None = 2.0, extra: tuple[str, ...] = (),
    candidates: tuple[int, ...] = (6, 7, 8, 9, 3, 4, 5, 2, 1, 0), processes: int | None = None,
) -> Iterator[tuple[int, subprocess.Popen, list[psutil.Process]]]:
    """Yields (first instance, the ``up`` process, its children) once all serve
    (:func:`start_up`)."""
    proc = None
    children: list[psutil.Process] = []
    try:
        for _attempt in range(ATTEMPTS):
            first = next((i for i in candidates if i + n <= 10 and instances_free(i, n)), None)
            if first is None:
                raise RuntimeError("no free instances for quadsil up")
            proc, children = start_up(tmp_path, first, n, speed, extra, processes)
            if proc is not None:
                break
        assert proc is not None, f"quadsil up did not come up in {ATTEMPTS} attempts"
        yield first, proc, children
        assert proc.poll() is None, "quadsil up (or one of its processes) died during the test"
    finally:
        if proc is not None:
            stop_process(proc)
        alive = _reap(children)
        assert not alive, f"quadsil up left processes behind: {alive}"


def wait_sim_time(i: int, min_s: float = 0.2, timeout_s: float = 60.0) -> float:
    """Simulated seconds once instance ``i``'s autopilot reports at least ``min_s`` (its
    ``time_boot_ms`` on the API-client link, UDP 14540+i, which nothing else binds here)."""
    from pymavlink import mavutil

    link = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + i}", source_system=250)
    try:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            msg = link.recv_match(type=["ATTITUDE", "SYSTEM_TIME"], blocking=True, timeout=1.0)
            if msg is not None and msg.time_boot_ms >= 1000 * min_s:
                return msg.time_boot_ms / 1000.0
        raise AssertionError(f"instance {i}: no simulated time >= {min_s} s in {timeout_s} s")
    finally:
        link.close()


def _reap(children: list[psutil.Process]) -> list[psutil.Process]:
    """Wait for ``children`` to exit; kill (by pid) and return those that stayed."""
    _, alive = psutil.wait_procs(children, timeout=10.0)
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    return alive


def wait_mission_server_idle(session, name: str, proc: subprocess.Popen,
                             timeout_s: float = 90.0) -> None:
    """Until ``up``'s mission server of vehicle ``name`` answers ``idle`` (it loads its
    controller first); fails at once if ``up`` exits."""
    from quadsil.bridge.zenoh.client import NoServerError, Vehicle

    with Vehicle(name, session=session) as v:

        def idle() -> bool:
            assert proc.poll() is None, "quadsil up exited"
            try:
                return v.status()["state"] == "idle"
            except NoServerError:
                return False

        wait_until(idle, timeout_s, f"{name}'s mission server", period_s=0.2)
