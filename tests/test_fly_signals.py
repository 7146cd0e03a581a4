"""No data loss: ``quadsil fly`` (a real subprocess) stopped by SIGINT or
SIGTERM mid-flight, or losing its autopilot to SIGKILL mid-flight, leaves a run directory with
a valid manifest that says how the run ended, and every state sample up to the fault; an
interrupted ``quadsil sim``, ``paper``, ``compare`` or ``montecarlo`` records the signal.

"Every sample up to the fault": the mission rows of ``timeseries.csv`` are whole rows, one per
250 Hz step without a gap from t = 0, and they end at the last ODOMETRY the node received (the
.tlog of the API link, written beside it) and, with the autopilot killed, where the vehicle's
clock stopped; the last frame of the .tlog was received within a fraction of a second (wall)
of the fault.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from autopilot_harness import process_argv
from pymavlink import mavutil
from test_fly import (
    _finish,
    _instance_free,
    _mission_rows,
    _start_fly,
    _stop_fly,
    _wait_ports_released,
)

from quadsil.bridge.offboard.logs import log_columns

pytestmark = pytest.mark.e2e

#: Wall seconds the run may take to notice the fault, log it and stop receiving.
FAULT_WALL_S = 0.5


def _csv_rows(csv_path: Path) -> np.ndarray:
    """All rows of the time series; asserts that every line is a whole row."""
    lines = csv_path.read_text().splitlines()
    cols = log_columns()
    assert lines[0].split(",") == list(cols)
    width = len(cols)
    for k, ln in enumerate(lines[1:], start=2):
        assert ln.count(",") == width - 1, f"line {k} of {csv_path} is not a whole row: {ln!r}"
    return np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])


def _tlog_odometry(tlog_path: Path) -> tuple[list[int], float]:
    """time_usec of every ODOMETRY in the .tlog, and the Unix time of its last frame."""
    tlog = mavutil.mavlink_connection(str(tlog_path), dialect="common")
    times, last_stamp = [], 0.0
    try:
        while True:
            m = tlog.recv_match()
            if m is None:
                break
            last_stamp = max(last_stamp, getattr(m, "_timestamp", 0.0))
            if m.get_type() == "ODOMETRY":
                times.append(int(m.time_usec))
    finally:
        tlog.close()
    return times, last_stamp


def fly_into_mission(tmp_path: Path, args: tuple[str, ...], rows: int, start=_start_fly,
                     avoid: tuple[int, ...] = (), attempts: int = 4,
                     ) -> tuple[int, subprocess.Popen]:
    """``start(tmp_path, instance, *args)`` on a free instance (not one of ``avoid``),
    ``rows`` samples into the mission; started again on another instance if it ended before
    (a port it needed taken meanwhile: the check that an instance is free and the binds
    seconds later are not atomic, and another test run on the machine may take a port in
    between or fly an autopilot on the same instance). A run that never reaches the mission
    still fails, after ``attempts`` tries."""
    csv_path = tmp_path / "run" / "timeseries.csv"
    said = ""
    avoid_set = set(avoid)
    for _ in range(attempts):
        i = next((k for k in (7, 8, 9, 6, 5, 4, 3, 2, 1) if k not in avoid_set
                  and _instance_free(k)),
                 None)
        if i is None:
            pytest.skip("no free vehicle instance")
        avoid_set.add(i)
        proc = start(tmp_path, i, *args)
        deadline = time.monotonic() + 120
        while rows > 0 and _mission_rows(csv_path) < rows and proc.poll() is None:
            assert time.monotonic() < deadline, "the mission did not start"
            time.sleep(0.05)
        if proc.poll() is None:
            return i, proc
        said = str(proc.communicate()) + "".join(
            f.read_text(errors="replace") for f in (tmp_path / "run").glob("*.log"))
    raise AssertionError(f"quadsil fly ended before the mission: {said}")


def _fly_to_mid_mission(tmp_path: Path, rows: int = 250) -> tuple[int, subprocess.Popen]:
    """``quadsil fly circle`` (20 s mission, --speed max) running ``rows`` samples into the
    mission; the time series is checked to be whole rows while it grows."""
    i, proc = fly_into_mission(tmp_path, ("circle", "--duration", "20", "--speed", "max"),
                               rows)
    csv_path = tmp_path / "run" / "timeseries.csv"
    text = csv_path.read_text()
    assert text.endswith("\n"), "the time series is flushed in whole rows"
    return i, proc


def _check_samples(run: Path, fault_wall: float) -> np.ndarray:
    """Every mission sample up to the fault is in the time series (module doc)."""
    data = _csv_rows(run / "timeseries.csv")
    cols = log_columns()
    phase, t_us = data[:, cols.index("phase")], data[:, cols.index("time_usec")]
    mission = t_us[phase == 2].astype(np.int64)
    assert len(mission) >= 250
    assert np.all(np.diff(mission) == 4000), "a gap in the mission samples"
    odometry, last_stamp = _tlog_odometry(run / "link.tlog")
    flown = [t for t in odometry if t >= mission[0]]
    assert set(mission) <= set(flown)
    # the last sample received is in the time series (or was arriving as the signal came)
    assert max(flown) - mission[-1] <= 4000, (max(flown), mission[-1])
    assert fault_wall - 1.0 < last_stamp < fault_wall + FAULT_WALL_S, (last_stamp, fault_wall)
    return mission


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["sigint", "sigterm"])
def test_fly_signal_mid_flight_keeps_every_sample(tmp_path, signum):
    i, proc = _fly_to_mid_mission(tmp_path)
    try:
        fault_wall = time.time()
        proc.send_signal(signum)
        out, err = _finish(proc, 60)
    finally:
        _stop_fly(proc)
    assert proc.returncode == 128 + signum, f"{out}\n{err}"
    name = signal.Signals(signum).name
    assert f"quadsil: fly stopped by {name}" in err, err
    _wait_ports_released(i)
    run = tmp_path / "run"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == name.lower()
    assert manifest["reason"] == f"stopped by {name}"
    assert not (run / ".manifest-reserve").exists()
    mission = _check_samples(run, fault_wall)
    # stopped mid-mission, well before its 20 s
    assert 1.0 <= (mission[-1] - mission[0]) * 1e-6 < 19.0
    summary = json.loads((tmp_path / "fly.json").read_text())
    assert summary["ended"] == name.lower()
    # every manifest ended, with a reason and a time; the vehicle's final state is carried up
    vehicle = json.loads((run / "vehicle" / "manifest.json").read_text())
    assert vehicle["ended"] == "stopped" and vehicle["ended_utc"], vehicle
    assert vehicle["reason"].startswith("stopped by SIG"), vehicle["reason"]
    assert manifest["vehicle_final"] == vehicle["final"] and vehicle["final"]["time_s"] > 15
    assert not [f for f in run.rglob("*") if f.name.endswith(".tmp")]
    if signum == signal.SIGINT:  # Ctrl-C, then the same command again at once: it starts
        again = tmp_path / "again"
        again.mkdir()
        second = _start_fly(again, i, "circle", "--duration", "1", "--speed", "max")
        try:
            out, err = _finish(second, 120)
        finally:
            _stop_fly(second)
        assert second.returncode == 0, f"{out}\n{err}"
        assert json.loads((again / "run" / "manifest.json").read_text())["ended"] == "completed"


def test_fly_autopilot_sigkill_mid_flight_keeps_every_sample(tmp_path):
    psutil = pytest.importorskip("psutil")
    i, proc = _fly_to_mid_mission(tmp_path)
    children: list = []
    try:
        children = psutil.Process(proc.pid).children(recursive=True)
        autopilots = [c for c in children if process_argv(c)[3:4] == ["autopilot"]]
        assert len(autopilots) == 1
        fault_wall = time.time()
        os.kill(autopilots[0].pid, signal.SIGKILL)
        out, err = _finish(proc, 60)
    finally:
        _stop_fly(proc)
        for c in children:  # never leave a vehicle or autopilot behind
            with contextlib.suppress(psutil.NoSuchProcess):
                if c.is_running() and c.status() != psutil.STATUS_ZOMBIE:
                    c.kill()
    assert proc.returncode == 1, f"{out}\n{err}"
    _wait_ports_released(i)
    run = tmp_path / "run"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == "autopilot lost", manifest
    assert "autopilot" in manifest["reason"]
    mission = _check_samples(run, fault_wall)
    # the vehicle's clock stopped with the autopilot: the last sample is within a few steps
    vehicle_s = json.loads((run / "vehicle" / "manifest.json").read_text())["final"]["time_s"]
    assert 0.0 <= vehicle_s - mission[-1] * 1e-6 < 0.05, (vehicle_s, mission[-1])


@pytest.mark.parametrize("argv, signum", [
    # a 600 s spiral keeps the compiled kernel busy for seconds (one call: the signal takes
    # effect when it returns)
    (["sim", "spiral", "--duration", "600"], signal.SIGINT),
    (["paper"], signal.SIGTERM),
    (["compare", "--controllers", "rfbl,ismc", "--workers", "1"], signal.SIGTERM),
    (["montecarlo", "circle", "-n", "100000", "--workers", "1"], signal.SIGTERM),
], ids=["sim-sigint", "paper-sigterm", "compare-sigterm", "montecarlo-sigterm"])
def test_offline_commands_record_a_signal(tmp_path, argv, signum):
    """An offline command stopped by a signal: its manifest ends with the signal, a reason
    and a time, one line says so, the exit code is 128 + the signal (the handler is in place
    before the run directory exists, so no signal falls between)."""
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "quadsil", *argv, "--out", str(out)],
                            stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while not (out / "manifest.json").exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "no manifest"
            time.sleep(0.02)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        _stop_fly(proc)
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + signum, err
    assert err.strip().splitlines()[-1].startswith(f"quadsil: {argv[0]} stopped by {name}"), err
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["ended"] == name.lower() and manifest["ended_utc"], manifest
    assert manifest["reason"].startswith(f"stopped by {name}")
    if argv[0] == "sim":
        assert not (out / "timeseries.csv").exists()  # written atomically, or not at all
