"""``quadsil fly``: the offboard node's pieces, and whole flights through real processes.

The e2e tests start ``quadsil fly`` (which starts ``quadsil vehicle`` and ``quadsil autopilot``)
on a free instance, wait on conditions with bounded timeouts, and check that every port is
released afterwards (nothing left running).
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from autopilot_harness import process_argv
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2
from worker_instances import allowed

from quadsil.bridge import frames
from quadsil.bridge.offboard.logs import log_columns
from quadsil.bridge.offboard.odometry import state_from_odometry
from quadsil.commands.fly import parse_speed, shifted_spec
from quadsil.control.flight_setpoint import flight_options
from quadsil.model.paper_model import S_PHI, S_PSI, S_THETA, S_X, S_XD, S_Y, S_YD, S_Z, S_ZD
from quadsil.runtime.errors import UsageError
from quadsil.vehicle.airframes.iris import IRIS
from quadsil.vehicle.thrust_model import ThrustModel

# ----------------------------------------------------------------------------- pieces


def test_thrust_model_iris():
    tm = ThrustModel.from_airframe(IRIS)
    # hover: m g / 4 = k w^2, w = 100 + 1000 u (PX4's Gazebo iris: u ~ 0.71)
    w = math.sqrt(IRIS.mass_kg * IRIS.gravity_m_s2 / 4 / 5.84e-6)
    assert tm.hover == pytest.approx((w - 100.0) / 1000.0, rel=1e-9)
    assert 0.70 < tm.hover < 0.71
    for t in (0.0, 0.1, 0.5, tm.hover, 0.9, 1.0):
        assert tm.normalised(tm.thrust_n(t)) == pytest.approx(t, abs=1e-12)
    assert tm.normalised(-3.0) == 0.0 and tm.normalised(math.nan) == 0.0
    assert tm.normalised(1e6) == 1.0
    opts = flight_options(None, *tm.limits_n())
    assert opts.thrust_max_n == pytest.approx(tm.thrust_n(1.0))
    assert opts.thrust_min_n == pytest.approx(tm.thrust_n(0.0))
    assert opts.tilt_max_rad == pytest.approx(math.radians(45.0))


def test_state_from_odometry_converts_frames():
    roll, pitch, yaw = 0.2, -0.1, 1.0  # NED/FRD
    q = frames.quat_from_euler_zyx(roll, pitch, yaw)
    vel_ned = (1.0, 2.0, -0.5)
    vb = frames.vector_ned_to_frd(tuple(q), vel_ned)
    msg = mavlink2.MAVLink_odometry_message(
        123_000, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, 3.0, 4.0, -5.0,
        list(q), *vb, 0.0, 0.0, 0.0, [0.0] * 21, [0.0] * 21, 0, 0, 100,
    )  # fmt: skip
    s = state_from_odometry(msg)
    assert s is not None and s.time_usec == 123_000
    x = s.x12
    np.testing.assert_allclose([x[S_X], x[S_Y], x[S_Z]], [4.0, 3.0, 5.0], atol=1e-6)
    np.testing.assert_allclose([x[S_XD], x[S_YD], x[S_ZD]], [2.0, 1.0, 0.5], atol=1e-6)
    np.testing.assert_allclose([x[S_PHI], x[S_THETA], x[S_PSI]],
                               frames.euler_ned_frd_to_enu_flu(roll, pitch, yaw), atol=1e-6)
    bad = mavlink2.MAVLink_odometry_message(
        1, 1, 12, math.nan, 0.0, 0.0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        [0.0] * 21, [0.0] * 21, 0, 0, 100,
    )  # fmt: skip
    assert state_from_odometry(bad) is None


def test_shifted_spec_moves_the_disturbance_to_vehicle_time():
    from quadsil.vehicle.disturbances import parse_disturbance_spec

    for text in ("paper", "x=harmonic:0.3:5:0.1,z=step:-0.5@8,yaw=const:0.2", "none"):
        mission = parse_disturbance_spec(text)
        vehicle = parse_disturbance_spec(shifted_spec(text, 15.0))
        for t in np.linspace(0.0, 20.0, 203):
            np.testing.assert_allclose(vehicle.at(t + 15.0), mission.at(t), atol=1e-12)


def test_parse_speed():
    assert parse_speed("max") is None
    assert parse_speed("realtime") == 0.0
    assert parse_speed("2.5") == 2.5
    for bad in ("0", "-1", "fast", "nan"):
        with pytest.raises(UsageError):
            parse_speed(bad)


# ----------------------------------------------------------------------------- processes


def _udp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _tcp_free(port: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def _instance_free(i: int) -> bool:
    return allowed(i) and (_tcp_free(4560 + i) and _udp_free(18570 + i) and _udp_free(14580 + i)
            and _udp_free(14540 + i))


def _free_instance() -> int:
    for i in (7, 8, 9, 6, 3, 4, 2, 1):
        if _instance_free(i):
            return i
    pytest.skip("no free vehicle instance (ports 4566-4569 / 1457x / 1458x / 1454x busy)")


def _wait_ports_released(i: int, timeout_s: float = 15.0) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if _instance_free(i):
            return
        time.sleep(0.1)
    raise AssertionError(f"instance {i}'s ports still in use after quadsil fly exited")


def _start_fly(tmp_path: Path, instance: int, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "quadsil", "fly", *args, "--instance", str(instance),
           "--out", str(tmp_path / "run"), "--json", str(tmp_path / "fly.json"), "--no-plot"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            stdin=subprocess.DEVNULL)


def _finish(proc: subprocess.Popen, timeout_s: float) -> tuple[str, str]:
    try:
        return proc.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)  # quadsil fly stops its processes on SIGTERM
        try:
            out, err = proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        raise AssertionError(
            f"quadsil fly did not finish in {timeout_s} s:\n{out}\n{err}"
        ) from None


def _stop_fly(proc: subprocess.Popen) -> None:
    """Stop a ``quadsil fly`` still running: SIGTERM (it stops its processes), then SIGKILL."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.communicate(timeout=20)
    if proc.poll() is None:
        proc.kill()
        proc.communicate()


def _mission_rows(csv_path: Path) -> int:
    with contextlib.suppress(OSError):
        with open(csv_path) as fh:
            lines = fh.read().splitlines()[1:]
        phase = log_columns().index("phase")
        return sum(1 for ln in lines if ln.count(",") >= phase and ln.split(",")[phase] == "2")
    return 0


@pytest.mark.e2e
def test_fly_circle_short_completes(tmp_path):
    i = _free_instance()
    # lockstep at most 5x: the flight is the same at any speed (test_fly_max_speed_is_repeatable)
    proc = _start_fly(tmp_path, i, "circle", "--duration", "4", "--speed", "5")
    out, err = _finish(proc, 180)
    assert proc.returncode == 0, f"{out}\n{err}"
    _wait_ports_released(i)
    summary = json.loads((tmp_path / "fly.json").read_text())
    assert summary["mission"] == "circle" and summary["controller"] == "rfbl"
    assert summary["status"] == "completed"
    assert summary["sim_s"] == pytest.approx(4.0, abs=0.01)
    assert summary["wall_s"] > 0
    for axis in ("x", "y", "z", "yaw"):
        assert math.isfinite(summary["sil"][axis]["iae"])
        assert math.isfinite(summary["offline"][axis]["iae"])
    assert "IAE SIL" in out and "run directory" in out
    run = tmp_path / "run"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == "completed"
    assert json.loads((run / "indices.json").read_text())["sil"] == summary["sil"]
    # the time series: one row per new state sample (250 Hz asked for; the embedded autopilot
    # in offboard lockstep serves the API link on every 250 Hz step), altitude reached and held
    data = np.genfromtxt(run / "timeseries.csv", delimiter=",", names=True)
    mission = data[data["phase"] == 2]
    assert 4 * 100 <= len(mission) <= 4 * 250 + 2
    assert np.all(np.diff(mission["time_usec"]) > 0)
    assert np.max(np.diff(mission["time_usec"])) <= 10_000
    late = mission[mission["t_s"] > 2.0]
    assert np.max(np.abs(late["err_z"])) < 0.25
    assert np.all((mission["sp_thrust_norm"] >= 0) & (mission["sp_thrust_norm"] <= 1))
    assert 0.5 < float(np.mean(late["sp_thrust_norm"])) < 0.95  # near hover (0.705)
    assert np.all(np.isfinite(mission["dhat_z"]))
    # the vehicle's disturbance is the paper's 0.1 sin(2t) in mission time (shifted spec)
    np.testing.assert_allclose(mission["d_z"], 0.1 * np.sin(2.0 * mission["t_s"]), atol=1e-6)
    # the .tlog of the API link: state in, attitude setpoints (type_mask 7) out
    tlog = mavutil.mavlink_connection(str(run / "link.tlog"), dialect="common")
    counts: dict[str, int] = {}
    masks = set()
    while True:
        m = tlog.recv_match()
        if m is None:
            break
        counts[m.get_type()] = counts.get(m.get_type(), 0) + 1
        if m.get_type() == "SET_ATTITUDE_TARGET":
            masks.add(m.type_mask)
    tlog.close()
    assert counts.get("ODOMETRY", 0) >= len(mission)
    assert counts.get("SET_ATTITUDE_TARGET", 0) >= len(mission)
    assert masks == {7}
    assert counts.get("COMMAND_ACK", 0) >= 3  # stream rate, OFFBOARD, arm, land
    # the files of this fresh run against docs/formats.md: every column and key named there
    from test_formats_doc import _header, same, table

    same(table("fly"), _header(run / "timeseries.csv"), "fly timeseries.csv")
    for path, name in ((run / "manifest.json", "manifest"), (tmp_path / "fly.json", "fly-indices"),
                       (run / "vehicle" / "manifest.json", "vehicle-manifest")):
        keys = set(json.loads(path.read_text()))
        assert not keys - set(table(name)), f"{path.name}: undocumented {keys - set(table(name))}"


@pytest.mark.e2e
def test_fly_max_speed_is_repeatable(tmp_path):
    """Repeatability: with the offboard lockstep the same seed flies the same flight at any
    lockstep speed: two runs at --speed max and one paced at --speed 5 give the same indices
    to 1e-9 (bit for bit in practice), ODOMETRY at 250 Hz. This needs the node to handle one
    message at a time (bridge/offboard/offboard_node.py ``_pump``) and the autopilot to apply each
    answer at the step after its sample, whatever the timing (autopilot/mavlink/offboard.py
    ``OffboardLockstep``). The second run names the built-in by its class through the
    controller interface (``quadsil.control.builtin:Rfbl``): the same flight, bit for bit; the
    fourth pins the processes to CPUs for the mission (``--pin-cpus``): the same flight too."""
    i = _free_instance()
    runs = []
    pin = len(os.sched_getaffinity(0)) >= 2 if hasattr(os, "sched_getaffinity") else False
    cases = [("max", "rfbl", ()), ("max", "quadsil.control.builtin:Rfbl", ()), ("5", "rfbl", ())]
    cases += [("max", "rfbl", ("--pin-cpus",))] if pin else []
    for k, (speed, controller, more) in enumerate(cases):
        d = tmp_path / f"r{k}"
        proc = _start_fly(d, i, "circle", "--duration", "4", "--speed", speed, "--seed", "3",
                          "--controller", controller, *more)
        out, err = _finish(proc, 180)
        assert proc.returncode == 0, f"{out}\n{err}"
        _wait_ports_released(i)
        runs.append(json.loads((d / "fly.json").read_text()))
        log = (d / "run" / "autopilot.log").read_text()
        assert "missed its answer" not in log, log
        # the autopilot held its steps for the node, and says so in the run's manifest
        manifest = json.loads((d / "run" / "manifest.json").read_text())
        pinned = manifest["config"]["pin_cpus"]
        assert (pinned is not None) == bool(more), pinned
        if more:  # the vehicle and the autopilot on one CPU, the node on another
            assert pinned["vehicle_autopilot"] != pinned["node"], pinned
        held = manifest["lockstep_participants"]
        (client,) = held["participants"].values()
        assert client["name"] == "offboard client" and client["period_us"] == 4000, held
        assert held["joins"] == 1 and held["misses"] == 0 and client["holds"] > 0, held
    a = runs[0]
    assert runs[1]["sil"] == a["sil"] and runs[1]["offline"] == a["offline"] is not None
    for k, b in enumerate(runs[1:], 1):
        for axis in ("x", "y", "z", "yaw"):
            for name in ("iae", "ise", "itae", "rms", "max"):
                assert b["sil"][axis][name] == pytest.approx(a["sil"][axis][name], rel=1e-9,
                                                             abs=1e-12), (k, axis, name)
    data = np.genfromtxt(tmp_path / "r0" / "run" / "timeseries.csv", delimiter=",", names=True)
    mission = data[data["phase"] == 2]
    assert np.all(np.diff(mission["time_usec"]) == 4000)


@pytest.mark.e2e
def test_fly_autopilot_dies_stops_everything(tmp_path):
    psutil = pytest.importorskip("psutil")
    i = _free_instance()
    proc = _start_fly(tmp_path, i, "circle", "--duration", "60", "--speed", "5")
    children: list = []
    try:
        csv_path = tmp_path / "run" / "timeseries.csv"
        deadline = time.monotonic() + 120
        while _mission_rows(csv_path) < 100:  # flushed every 250 rows: wait for the 1st flush
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the mission did not start"
            time.sleep(0.2)
        children = psutil.Process(proc.pid).children(recursive=True)
        autopilots = [c for c in children if process_argv(c)[3:4] == ["autopilot"]]
        assert len(autopilots) == 1
        os.kill(autopilots[0].pid, signal.SIGKILL)
        out, err = _finish(proc, 60)
    finally:
        _stop_fly(proc)
        for c in children:  # never leave a vehicle or autopilot behind, whatever happened
            with contextlib.suppress(psutil.NoSuchProcess):
                if c.is_running() and c.status() != psutil.STATUS_ZOMBIE:
                    c.kill()
    assert proc.returncode == 1
    last = err.strip().splitlines()[-1]
    assert last.startswith("quadsil: fly failed:") and "autopilot" in last, err
    _wait_ports_released(i)
    for c in children:
        assert not c.is_running() or c.status() == psutil.STATUS_ZOMBIE
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["ended"] not in ("completed", "running")
    assert (tmp_path / "run" / "indices.json").exists()


@pytest.mark.e2e
def test_fly_px4_without_build_fails_cleanly(tmp_path, monkeypatch):
    i = _free_instance()
    env = {k: v for k, v in os.environ.items() if k != "QUADSIL_PX4_BUILD"}
    cmd = [sys.executable, "-m", "quadsil", "fly", "step", "--autopilot", "px4", "--instance",
           str(i), "--out", str(tmp_path / "run"), "--no-plot"]
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=120,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 1
    last = res.stderr.strip().splitlines()[-1]
    assert last.startswith("quadsil: fly failed:") and "PX4" in last
    _wait_ports_released(i)
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert manifest["ended"] == "failed"


@pytest.mark.e2e
def test_fly_pdfl_matches_offline(tmp_path):
    """The SIL chain (frames, thrust map, estimator, inner loop, link) costs little for a
    controller whose outer loop is slow enough for the autopilot's attitude loop: PD feedback
    linearisation flies the circle within 1.5x of its offline IAE on every position axis
    (measured here: 0.97-1.01). RFBL's super-twisting terms are not (see the report)."""
    i = _free_instance()
    proc = _start_fly(tmp_path, i, "circle", "--controller", "pdfl", "--gains", "paper",
                      "--duration", "6", "--speed", "5")
    out, err = _finish(proc, 180)
    assert proc.returncode == 0, f"{out}\n{err}"
    _wait_ports_released(i)
    summary = json.loads((tmp_path / "fly.json").read_text())
    for axis in ("x", "y", "z"):
        ratio = summary["sil"][axis]["iae"] / summary["offline"][axis]["iae"]
        assert 1 / 1.5 < ratio < 1.5, (axis, ratio, out)


# ----------------------------------------------------------------------------- failures, rfbl


def test_parse_params_checks_the_embedded_table():
    from quadsil.runtime.fly_processes import parse_params

    assert parse_params(["COM_ARMABLE=0", "mpc_xy_vel_max=5.5"], "embedded", 0) == {
        "COM_ARMABLE": 0, "MPC_XY_VEL_MAX": 5.5}
    assert parse_params(["EKF2_PREDICT_US=4000"], "px4", 0) == {"EKF2_PREDICT_US": 4000}
    for bad in (["COM_ARMABLE"], ["COM_ARMABLE=x"], ["=1"], ["NO_SUCH_PARAM=1"],
                ["COM_ARMABLE=7"]):
        with pytest.raises(UsageError):
            parse_params(bad, "embedded", 0)


def test_rfbl_attitude_observer_uses_the_applied_torque():
    """With no authority (all motors at 0, e.g. zero collective thrust, airmode off) a large
    attitude error must not wind up the NHDO's d_hat or the super-twisting integral."""
    from types import SimpleNamespace

    from quadsil.autopilot.flight.rfbl_attitude import RfblAttitude

    r = RfblAttitude("iris")
    est = SimpleNamespace(q=(1.0, 0.0, 0.0, 0.0), rate_frd=(0.0, 0.0, 0.0))
    q_sp = tuple(frames.quat_from_euler_zyx(0.0, math.radians(45.0), 0.0))  # NED/FRD
    for _ in range(250):  # 1 s at 250 Hz, the state does not move
        cmd = r.torque(est, q_sp, (0.0, 0.0, 0.0), 0.004, False)
        r.applied((0.0, 0.0, 0.0, 0.0))
    assert max(abs(v) for v in cmd) > 0.5  # it asks for a large torque all along
    assert np.max(np.abs(r.dhat)) < 0.1  # nothing moved, no torque given: no disturbance
    assert np.max(np.abs(r.cs)) <= 0.004 + 1e-12  # held from the first report on (1 step)
    # with authority the torque is given and the loop runs as before
    r.reset()
    cmd = r.torque(est, q_sp, (0.0, 0.0, 0.0), 0.004, False)
    r.applied((0.7, 0.7, 0.7, 0.7))  # hover, no torque: the pitch command fell short
    assert r._saturated[1]


def _expect_failure(tmp_path: Path, proc: subprocess.Popen, timeout_s: float, words: tuple):
    out, err = _finish(proc, timeout_s)
    assert proc.returncode == 1, f"{out}\n{err}"
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("quadsil:")]
    assert len(lines) == 1, err  # one line says what happened
    assert all(w in lines[0] for w in words), lines[0]
    manifest = json.loads((tmp_path / "run" / "manifest.json").read_text())
    assert (tmp_path / "run" / "indices.json").exists()
    return manifest, out, err


@pytest.mark.e2e
def test_fly_rfbl_inner_loop_completes(tmp_path):
    """``--attitude-controller rfbl`` (the autopilot's RFBL+NHDO inner loop) flies the first
    seconds of the circle, where the climb saturates the rotors (it tilted past 80 deg at
    t = 1 s before the observer saw the applied torque)."""
    i = _free_instance()
    proc = _start_fly(tmp_path, i, "circle", "--attitude-controller", "rfbl",
                      "--gains", "paper", "--duration", "3")  # Table 18: the case that flipped
    out, err = _finish(proc, 180)
    assert proc.returncode == 0, f"{out}\n{err}"
    _wait_ports_released(i)
    summary = json.loads((tmp_path / "fly.json").read_text())
    assert summary["status"] == "completed"
    assert summary["sim_s"] == pytest.approx(3.0, abs=0.01)
    data = np.genfromtxt(tmp_path / "run" / "timeseries.csv", delimiter=",", names=True)
    mission = data[data["phase"] == 2]
    tilt = np.arccos(np.cos(mission["state_phi"]) * np.cos(mission["state_theta"]))
    assert np.max(tilt) < math.radians(60.0)
    assert summary["sil"]["z"]["max"] < 1.5


@pytest.mark.e2e
def test_fly_vehicle_crash_stops_everything(tmp_path):
    """A disturbance far beyond the rotors (60 m/s^2 down from t = 1.5 s) drives the vehicle
    into the ground: quadsil fly stops at the vehicle's crash report, says so in one line,
    exits 1 and writes the run directory up to the crash."""
    i = _free_instance()
    proc = _start_fly(tmp_path, i, "circle", "--duration", "4",
                      "--disturbance", "z=step:-60@1.5")
    manifest, out, err = _expect_failure(tmp_path, proc, 180, ("vehicle crashed", "hard_impact"))
    _wait_ports_released(i)
    assert manifest["ended"] == "crashed"
    assert manifest["vehicle_final"]["contact"] == "crashed"
    data = np.genfromtxt(tmp_path / "run" / "timeseries.csv", delimiter=",", names=True)
    mission = data[data["phase"] == 2]
    # the vehicle holds the lockstep at the crash (--hold-on-crash): the flight's last sample
    # is the crash's, whatever the wall time quadsil fly took to read the crash report
    crash_s = float(re.search(r"at t = ([0-9.]+) s vehicle time", out + err).group(1))
    crash_mission_s = crash_s - float(manifest["config"]["mission_start_autopilot_s"])
    assert 1.5 < crash_mission_s < 3.0, crash_mission_s
    assert crash_mission_s - 0.02 <= mission["t_s"][-1] <= crash_mission_s + 1e-6


@pytest.mark.e2e
def test_fly_arming_denied_stops_everything(tmp_path):
    """COM_ARMABLE = 0 (PX4's "safety configuration", armPermissionCheck): the pre-arm check
    fails, the mission cannot start; one line names the reason, exit 1, run directory."""
    i = _free_instance()
    proc = _start_fly(tmp_path, i, "circle", "--duration", "2", "--param", "COM_ARMABLE=0",
                      "--ready-timeout", "3")
    manifest, _, _ = _expect_failure(tmp_path, proc, 120, ("pre-arm", "COM_ARMABLE"))
    _wait_ports_released(i)
    assert manifest["ended"] == "not_ready"
    assert manifest["config"]["autopilot_params"] == {"COM_ARMABLE": 0}
    assert (tmp_path / "run" / "timeseries.csv").exists()
    tlog = mavutil.mavlink_connection(str(tmp_path / "run" / "link.tlog"), dialect="common")
    armed = False
    while (m := tlog.recv_match(type="HEARTBEAT")) is not None:
        armed |= bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
    tlog.close()
    assert not armed
