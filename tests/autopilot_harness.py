"""Harness for the flight-core tests: the real vehicle process (``quadsil vehicle
--lockstep``) and the real autopilot loop, driven by a scenario that runs inside the
autopilot's step callback, i.e. paced on simulated time, never on wall-clock sleeps.

A scenario is a generator function ``scenario(ap)``; it yields once per autopilot step and
uses :func:`until` / :func:`during` to wait in simulated time. Assertion errors raised in it
end the run and are re-raised in the test. The vehicle is stopped by pid in every case.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import select
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Generator

from worker_instances import allowed

from quadsil.autopilot.process import Autopilot
from quadsil.autopilot.process import free_instance as _free_instance
from quadsil.model.quaternion import qangle_between

Scenario = Callable[[Autopilot], Generator[None, None, None]]


def free_instance(first: int = 3) -> int:
    """A free autopilot instance, preferring ``first`` and above (0 is the interactive one)."""
    for start in (first, 0):
        i = _free_instance(start)
        while i is not None and not allowed(i):  # another worker's (worker_instances)
            i = _free_instance(i + 1) if i < 9 else None
        if i is not None:
            return i
    raise RuntimeError("no free autopilot instance")


def start_vehicle(
    instance: int, seed: int = 1, extra: tuple[str, ...] = (), port: int = 0
) -> subprocess.Popen:
    """``quadsil vehicle --lockstep`` on ``instance``; its manifest goes to a temporary dir.

    ``port`` 0 (default): the kernel gives the vehicle a TCP port of its own, read back from
    its first line into ``p.hil_port``; only the autopilot given that port can fly it. (On the
    instance's port 4560+i, an autopilot of another test run on the same machine that picked
    the same instance could connect first and fly this vehicle: the check that a port is free
    and the vehicle's bind seconds later are not atomic.)"""
    out = tempfile.mkdtemp(prefix="quadsil-test-vehicle-")
    cmd = [sys.executable, "-m", "quadsil", "vehicle", "--lockstep", "--no-log", "--out", out]
    cmd += ["--instance", str(instance), "--seed", str(seed), "--port", str(port), *extra]
    p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True)
    p.quadsil_out_dir = out  # removed by stop_process
    try:
        p.hil_port = _read_port(p, VEHICLE_START_TIMEOUT_S)
    except BaseException:
        stop_process(p)
        raise
    return p


#: Wall time a vehicle process gets to start listening (imports are slow on a loaded machine).
VEHICLE_START_TIMEOUT_S = 60.0


def _read_port(p: subprocess.Popen, timeout_s: float) -> int:
    """The port from the vehicle's first stdout line ("... on 127.0.0.1:PORT (mode) ...")."""
    return int(wait_line(p, r" on 127\.0\.0\.1:(\d+) ", timeout_s, "listening").group(1))


def wait_line(p: subprocess.Popen, pattern: str, timeout_s: float, what: str) -> re.Match:
    """The first match of ``pattern`` in the lines ``p`` (stdout=PIPE, text) prints within
    ``timeout_s``; RuntimeError if it exits or stays silent."""
    deadline = time.monotonic() + timeout_s
    line = ""
    while time.monotonic() < deadline:
        r, _, _ = select.select([p.stdout], [], [], 0.2)
        if r:
            line = p.stdout.readline()
            m = re.search(pattern, line)
            if m:
                return m
            if not line:  # EOF: the process exited
                break
        elif p.poll() is not None:
            break
    raise RuntimeError(f"{p.args[3:5]} not {what} (rc={p.poll()}, said {line!r})")


def process_argv(proc) -> list[str]:
    """A psutil process's command line as a list, also where it is one title string (the
    processes ``quadsil fly`` and ``quadsil up`` fork: quadsil/runtime/forked_command.py)."""
    return " ".join(proc.cmdline()).split()


def stop_process(p: subprocess.Popen) -> None:
    if p.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(p.pid, signal.SIGTERM)
        try:
            p.wait(10)
        except subprocess.TimeoutExpired:
            os.kill(p.pid, signal.SIGKILL)
            p.wait(5)
    if p.stdout is not None:
        p.stdout.close()
    out = getattr(p, "quadsil_out_dir", None)
    if out:
        shutil.rmtree(out, ignore_errors=True)


def sim_s(ap: Autopilot) -> float:
    return ap.core.time_usec * 1e-6


def until(ap: Autopilot, cond: Callable[[], bool], timeout_s: float, what: str = ""):
    """Yield until ``cond()`` holds; fail after ``timeout_s`` of simulated time."""
    t0 = ap.core.time_usec
    while not cond():
        if ap.core.time_usec - t0 > timeout_s * 1e6:
            raise AssertionError(f"timed out after {timeout_s} s (sim) waiting for {what or cond}")
        yield


def during(ap: Autopilot, duration_s: float, check: Callable[[], None] | None = None):
    """Yield for ``duration_s`` of simulated time, calling ``check()`` every step."""
    t0 = ap.core.time_usec
    while ap.core.time_usec - t0 < duration_s * 1e6:
        if check is not None:
            check()
        yield


def run_scenario(
    scenario: Scenario,
    wall_timeout_s: float = 120.0,
    estimator: str = "ekf",
    endpoint: bool = False,
    seed: int = 1,
    params: dict | None = None,
    params_dir=None,
    attitude_controller: str = "px4",
) -> Autopilot:
    """Start a vehicle and an autopilot, run ``scenario`` to its end, stop both."""
    instance = free_instance()
    veh = start_vehicle(instance, seed)
    try:
        ap = Autopilot(
            instance,
            estimator,
            attitude_controller,
            params_dir=params_dir,
            endpoint=endpoint,
            keep_truth=True,
            hil_port=veh.hil_port,
        )
        for k, v in (params or {}).items():
            assert ap.params.set(k, v), k
            ap.core.param_changed(k, v)
        gen = scenario(ap)
        state: dict = {"error": None, "done": False}
        wall_end = time.monotonic() + wall_timeout_s

        def step(a: Autopilot) -> None:
            if state["done"]:
                return
            try:
                next(gen)
            except StopIteration:
                state["done"] = True
                a.stop()
            except BaseException as exc:  # re-raised in the test
                state["error"] = exc
                state["done"] = True
                a.stop()
            if time.monotonic() > wall_end:
                state["error"] = AssertionError(f"wall-clock timeout at t={sim_s(a):.1f} s")
                state["done"] = True
                a.stop()

        ap.on_step = step
        ap.run(keep_going=lambda: veh.poll() is None and time.monotonic() < wall_end + 5)
        if state["error"] is not None:
            raise state["error"]
        assert state["done"], f"the vehicle stopped early (rc={veh.poll()})"
        return ap
    finally:
        stop_process(veh)


# ---------------------------------------------------------------------- truth helpers
def truth_errors(ap: Autopilot) -> tuple[float, float, float]:
    """(position m, velocity m/s, attitude deg) of the estimate against HIL_STATE_QUATERNION."""
    m = ap.truth
    est = ap.core.est
    assert m is not None and est.origin is not None
    ned = est.origin.ned_from_geodetic(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3)
    vel = (m.vx * 0.01, m.vy * 0.01, m.vz * 0.01)
    dp = math.dist(ned, est.pos_ned)
    dv = math.dist(vel, est.vel_ned)
    da = math.degrees(qangle_between(tuple(m.attitude_quaternion), est.q))
    return dp, dv, da


def truth_alt_above_home(ap: Autopilot) -> float:
    m = ap.truth
    return m.alt * 1e-3 - ap.core.home.alt_amsl_m
