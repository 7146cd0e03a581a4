"""``quadsil vehicle`` as a process: serves the HIL port, logs its run, stops on SIGTERM."""

from __future__ import annotations

import contextlib
import json
import os
import select
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from autopilot_harness import wait_line
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.hil_peer import (
    HilPeer,
    constant_policy,
)


def _start(args: list[str], tmp_path) -> tuple[subprocess.Popen, int]:
    """The vehicle on a port the kernel gives it (``--port 0``, read from its first line):
    a port found free here could be taken by another program before the vehicle binds it."""
    cmd = [sys.executable, "-m", "quadsil", "vehicle", "--port", "0", "--out",
           str(tmp_path / "run"), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        port = int(wait_line(proc, r" on 127\.0\.0\.1:(\d+) ", 60.0, "listening").group(1))
    except BaseException:
        _stop(proc)
        raise
    return proc, port


def _wait_sensor(peer: HilPeer, time_usec: int, timeout_s: float = 20.0) -> None:
    """Until the HIL_SENSOR for ``time_usec`` arrives (the step before it was taken)."""
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if select.select([peer.sock], [], [], 0.1)[0]:
            for m in mav.parse_buffer(peer.sock.recv(65536)) or []:
                if m.get_type() == "HIL_SENSOR" and m.time_usec >= time_usec:
                    return
    raise AssertionError(f"no HIL_SENSOR for t={time_usec} us")


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.kill()
    proc.wait(timeout=10)


def test_vehicle_command_serves_and_logs(tmp_path):
    proc, port = _start(["--airframe", "iris", "--seed", "3", "--max-steps", "500"], tmp_path)
    try:
        peer = HilPeer(port, constant_policy([0.5] * 4, True))
        peer.connect(timeout_s=20)
        res = peer.run(max_answers=10**9, timeout_s=20)  # until the vehicle closes the link
        peer.close()
        out, err = proc.communicate(timeout=20)
    finally:
        _stop(proc)
    assert proc.returncode == 0, err
    assert res.answers == 500
    assert "max_steps after 500 steps" in out
    run = tmp_path / "run"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["airframe"]["name"] == "iris" and manifest["seed"] == 3
    assert manifest["mode"] == "lockstep" and manifest["instance"] == 0
    assert manifest["stats"]["steps"] == 500 and manifest["versions"]["pymavlink"]
    steps = np.load(run / "steps_00000.npz")
    cols = list(steps["columns"])
    data = steps["data"]
    assert data.shape == (500, len(cols))
    assert np.all(np.diff(data[:, cols.index("time_usec")]) == 4000)
    assert data[-1, cols.index("cmd0")] == pytest.approx(0.5) and data[-1, cols.index("armed")] == 1
    assert np.load(run / "gps_00000.npz")["data"].shape[0] == 20
    assert np.load(run / "baro_00000.npz")["data"].shape[0] == 100


def test_vehicle_command_stops_cleanly_on_sigterm(tmp_path):
    proc, port = _start(["--airframe", "mambo"], tmp_path)
    try:
        peer = HilPeer(port)
        peer.connect(timeout_s=20)
        assert peer.run(max_answers=200, timeout_s=20).answers == 200
        manifest = tmp_path / "run" / "manifest.json"
        assert manifest.exists()  # written before the vehicle listens
        _wait_sensor(peer, 201 * 4000)  # the 200th answer was taken: 200 steps, 201 rows
        os.kill(proc.pid, signal.SIGTERM)
        out, err = proc.communicate(timeout=20)
        peer.close()
    finally:
        _stop(proc)
    assert proc.returncode == 0, err
    m = json.loads(manifest.read_text())
    assert m["airframe"]["name"] == "mambo" and "ended_utc" in m
    assert m["stats"]["steps"] == 200  # the 201st sensor is still waiting for its answer
    assert np.load(tmp_path / "run" / "steps_00000.npz")["data"].shape[0] == 201


def test_vehicle_killed_keeps_its_log_up_to_the_last_checkpoint(tmp_path):
    """SIGKILL leaves no chance to flush: what was stepped up to the last once-a-second
    checkpoint of the chunk being filled must be on disk (runtime/vehicle_run.py RunRecorder).
    The pause is the input: it puts more than CHECKPOINT_S of wall time before step 500,
    the next step the recorder looks at the clock."""
    proc, port = _start(["--airframe", "iris"], tmp_path)
    try:
        peer = HilPeer(port)
        peer.connect(timeout_s=20)
        assert peer.run(max_answers=250, timeout_s=20).answers == 250
        time.sleep(1.1)
        assert peer.run(max_answers=350, timeout_s=20).answers == 350
        _wait_sensor(peer, 601 * 4000)  # 600 steps taken
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=20)
        peer.close()
    finally:
        _stop(proc)
    chunks = sorted((tmp_path / "run").glob("steps_*.npz"))
    assert [c.name for c in chunks] == ["steps_00000.npz"]
    steps = np.load(chunks[0])
    t = steps["data"][:, list(steps["columns"]).index("time_usec")]
    assert 500 <= len(t) < 600  # the checkpoint at step 500, not the steps after it
    assert t[0] <= 4000 and np.all(np.diff(t) == 4000)  # the first steps on, none missing


def test_vehicle_lockstep_pace_holds_the_wall_clock(tmp_path):
    """``--lockstep --pace N`` (what ``quadsil fly --autopilot px4`` runs, PX4 pacing nothing
    itself): the vehicle still waits for every answer and never runs faster than N x real
    time, however fast the answers come. 500 steps of 4 ms at 5x take at least 0.4 s."""
    proc, port = _start(["--airframe", "iris", "--lockstep", "--pace", "5", "--max-steps",
                         "501"], tmp_path)
    try:
        peer = HilPeer(port, constant_policy([0.0] * 4, False))
        peer.connect(timeout_s=20)
        assert peer.run(max_answers=1, timeout_s=20).answers == 1  # paced from here on
        t0 = time.monotonic()
        assert peer.run(max_answers=500, timeout_s=20).answers == 500
        elapsed = time.monotonic() - t0
        peer.close()
        out, err = proc.communicate(timeout=20)
    finally:
        _stop(proc)
    assert proc.returncode == 0, err
    assert elapsed >= 500 * 0.004 / 5 * 0.98, elapsed
    assert "0 stalls" in out


def test_vehicle_command_rejects_bad_values(tmp_path):
    for args in (["--home", "91,0,0"], ["--disturbance", "q=const:1"], ["--instance", "-1"],
                 ["--pace", "0"]):
        r = subprocess.run([sys.executable, "-m", "quadsil", "vehicle", "--out",
                            str(tmp_path / "x"), *args], capture_output=True, text=True,
                           timeout=60)
        assert r.returncode == 2 and r.stderr.startswith("quadsil: error:"), (args, r.stderr)


def test_stops_while_a_diverged_run_writes_its_logs_wait_for_them(tmp_path):
    """A vehicle whose state diverged ends its run and writes its logs and manifest; a SIGTERM
    that comes meanwhile (``quadsil fly`` stops everything as soon as it sees the crash) waits
    for that write. Here SIGTERMs come every 0.2 ms from the divergence on."""
    import threading

    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "quadsil", "vehicle", "--port", "0", "--out", str(run),
           "--airframe", "iris", "--lockstep", "--inject-nan-at", "1.0"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        port = int(wait_line(proc, r" on 127\.0\.0\.1:(\d+) ", 60.0, "listening").group(1))
        peer = HilPeer(port, constant_policy([0.5] * 4, True))
        peer.connect(timeout_s=20)
        flying = threading.Thread(target=peer.run, kwargs={"max_answers": 10**9,
                                                           "timeout_s": 30}, daemon=True)
        flying.start()
        # FaultWatch's line: the run has ended as diverged (a stop before it ends it as stopped)
        wait_line(proc, r"diverged .*the run stops", 60.0, "diverged")
        deadline = time.monotonic() + 30.0
        while proc.poll() is None and time.monotonic() < deadline:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGTERM)
            time.sleep(0.0002)
        proc.wait(timeout=20)
        flying.join(20)
        peer.close()
    finally:
        _stop(proc)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == "diverged" and manifest["ended_utc"], manifest["ended"]
    assert manifest["final"]["time_s"] == pytest.approx(1.0, abs=0.01)
    assert not [f.name for f in run.iterdir() if f.name.endswith(".tmp")]
    steps = np.load(run / "steps_00000.npz")
    assert len(steps["data"]) >= 240  # every step up to the divergence at 1 s
