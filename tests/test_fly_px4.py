"""``quadsil fly <mission> --autopilot px4``: the paper's controller through real PX4 SITL.

Needs a PX4 SITL build named by ``QUADSIL_PX4_BUILD`` (the directory holding ``bin/px4`` and
``etc/``); skips with a message when it is unset (README: "Real PX4 SITL").

``quadsil fly`` starts ``quadsil vehicle`` and PX4 (airframe 10016 none_iris, stock
parameters), the offboard node streams SET_ATTITUDE_TARGET to PX4's API link (UDP
127.0.0.1:14540+i), PX4's own attitude and rate loops and control allocation fly the vehicle.
The vehicle waits for PX4 and for the node, a lockstep participant
(docs/lockstep-participants.md), every step.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil
from worker_instances import px4_instance

from quadsil.bridge.px4.sitl import (
    PX4_BUILD_ENV,
    Px4Build,
    instance_is_free,
)

pytestmark = [pytest.mark.px4, pytest.mark.e2e]

DURATION_S = 6.0
SPEED = "2"
WALL_TIMEOUT_S = 240.0
PX4_MAIN_OFFBOARD = 6


@pytest.fixture(scope="module")
def px4_build() -> Px4Build:
    if not os.environ.get(PX4_BUILD_ENV, "").strip():
        pytest.skip(
            f"{PX4_BUILD_ENV} is not set: point it at a PX4 SITL build directory (the one "
            "holding bin/px4 and etc/) to fly quadsil fly against real PX4; see README "
            "'Real PX4 SITL'"
        )
    return Px4Build.from_env()  # set but wrong is a failure, not a skip


def _run_fly(tmp_path: Path, instance: int, *args: str, out: str = "run") -> tuple[int, str, str]:
    cmd = [sys.executable, "-m", "quadsil", "fly", *args, "--autopilot", "px4",
           "--instance", str(instance), "--out", out,  # relative: PX4 runs in its own dir
           "--json", str(tmp_path / f"{out}.json"), "--no-plot", "--no-zenoh"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL, cwd=tmp_path)
    try:
        out, err = proc.communicate(timeout=WALL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)  # quadsil fly stops PX4 and the vehicle on SIGTERM
        try:
            out, err = proc.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        raise AssertionError(
            f"quadsil fly did not finish in {WALL_TIMEOUT_S} s:\n{out}\n{err}"
        ) from None
    return proc.returncode, out, err


def _wait_instance_free(instance: int, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not instance_is_free(instance):
        assert time.monotonic() < deadline, f"instance {instance} still busy after quadsil fly"
        time.sleep(0.1)


def test_fly_circle_with_px4_attitude_control(px4_build: Px4Build, tmp_path: Path) -> None:
    i = px4_instance()
    rc, out, err = _run_fly(tmp_path, i, "circle", "--gains", "sil",
                            "--duration", f"{DURATION_S:g}", "--speed", SPEED)
    run = tmp_path / "run"
    px4_log = (run / f"px4-{i}.log").read_text(errors="replace")
    assert rc == 0, f"{out}\n{err}\nPX4:\n{px4_log[-3000:]}"
    _wait_instance_free(i)  # PX4's lock and ports, the vehicle's and the node's released

    summary = json.loads((tmp_path / "run.json").read_text())
    assert summary["status"] == "completed"
    assert summary["sim_s"] == pytest.approx(DURATION_S, abs=0.02)
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == "completed"
    assert manifest["config"]["autopilot"] == "px4"
    # PX4's own account: armed by our command, landed and disarmed itself
    # the airframe's hover thrust, as a PX4 airframe file sets it (none_iris leaves 0.5)
    assert re.search(r"MPC_THR_HOVER: curr: 0\.5000 -> new: 0\.70\d\d", px4_log), px4_log[:3000]
    assert "Armed by external command" in px4_log
    assert "Disarmed by landing" in px4_log

    data = np.genfromtxt(run / "timeseries.csv", delimiter=",", names=True)
    mission = data[data["phase"] == 2]
    # EKF2 publishes odometry at 125 Hz here (EKF2_PREDICT_US 10 ms on a 4 ms IMU), ODOMETRY
    # was asked for at 250 Hz; every sample is new
    assert DURATION_S * 100 <= len(mission) <= DURATION_S * 250 + 2
    assert np.all(np.diff(mission["time_usec"]) > 0)
    assert np.all((mission["sp_thrust_norm"] >= 0) & (mission["sp_thrust_norm"] <= 1))
    # a sane tracking bound: after the climb the circle is followed within decimetres
    late = mission[mission["t_s"] > 3.0]
    assert np.max(np.abs(late["err_z"])) < 0.4
    assert np.max(np.hypot(late["err_x"], late["err_y"])) < 0.8
    tilt = np.arccos(np.cos(mission["state_phi"]) * np.cos(mission["state_theta"]))
    assert np.max(tilt) < np.radians(45.0)
    for axis in ("x", "y", "z"):
        assert summary["sil"][axis]["iae"] < 4.0 * summary["offline"][axis]["iae"], (axis, out)

    # the API link: attitude + thrust setpoints out, PX4 in OFFBOARD and armed
    tlog = mavutil.mavlink_connection(str(run / "link.tlog"), dialect="common")
    masks, offboard_armed, targets = set(), False, 0
    while (m := tlog.recv_match()) is not None:
        kind = m.get_type()
        if kind == "SET_ATTITUDE_TARGET":
            masks.add(m.type_mask)
            targets += 1
        elif kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            main_mode = (m.custom_mode >> 16) & 0xFF
            armed = bool(m.base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED)
            offboard_armed |= armed and main_mode == PX4_MAIN_OFFBOARD
    tlog.close()
    assert masks == {7}
    assert targets >= len(mission)
    assert offboard_armed


#: Run-to-run scatter of PX4 in full lockstep with the vehicle's quiet boot (bench/README.md,
#: PX4 SITL): every event reaches PX4 at a fixed simulated time and the runs are identical
#: until liftoff, where PX4's own work queues part them; three 20 s circles then agreed within
#: 1.4 % on every axis. Each axis is compared, with a margin for the shorter flight.
SCATTER = (0.05, 0.05, 0.05)
ESTIMATOR_PERIOD_US = 8000  # EKF2 at 125 Hz on the 4 ms IMU


def test_fly_px4_same_indices_and_latency_at_any_speed(px4_build: Px4Build,
                                                      tmp_path: Path) -> None:
    """The node is a lockstep participant: at --speed 1, 4 and max the same seed gives the same
    indices within PX4's scatter, and every setpoint is in PX4's vehicle_attitude_setpoint
    within one estimator period of its sample (PX4's own ulog)."""
    pytest.importorskip("pyulog", reason="pip install pyulog to read PX4's ulog")
    from quadsil.benchmarks.px4_lockstep import setpoint_latency_us

    i = px4_instance()
    iae = {}
    for speed in ("max", "4", "1"):
        out = f"run-{speed}"
        rc, stdout, err = _run_fly(tmp_path, i, "circle", "--duration", "8", "--speed", speed,
                                   "--param", "SDLOG_PROFILE=17", out=out)
        assert rc == 0, f"{stdout}\n{err}"
        _wait_instance_free(i)
        run = tmp_path / out
        summary = json.loads((tmp_path / f"{out}.json").read_text())
        assert summary["status"] == "completed"
        iae[speed] = [summary["sil"][a]["iae"] for a in ("x", "y", "z")]
        gate = json.loads((run / "vehicle" / "manifest.json").read_text())["lockstep_participants"]
        assert gate["joins"] == 1 and gate["misses"] == 0 and gate["holds"] > 1000, gate
        (ulog,) = run.glob("px4-*/log/*/*.ulg")
        latency = setpoint_latency_us(ulog, run / "timeseries.csv")
        assert len(latency) > 900  # 8 s at 125 Hz, nearly all matched
        assert np.percentile(latency, 99) <= ESTIMATOR_PERIOD_US, (speed, np.unique(latency))
    for speed in ("4", "1"):
        for a, b, scatter in zip(iae[speed], iae["max"], SCATTER, strict=True):
            assert abs(a - b) <= scatter * min(a, b), (speed, iae)
