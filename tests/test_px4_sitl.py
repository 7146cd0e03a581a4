"""Real PX4 SITL flies ``quadsil vehicle``: estimator init, arm, takeoff to 2.5 m, hold, land.

Needs a PX4 SITL build named by ``QUADSIL_PX4_BUILD`` (the directory holding ``bin/px4`` and
``etc/``); skips with a message when it is unset (README: "Real PX4 SITL").

The vehicle (``quadsil vehicle --airframe iris --instance 0 --lockstep``) listens on TCP
127.0.0.1:4560, PX4 (airframe 10016 none_iris, stock parameters) connects to it and sends its
API link to 127.0.0.1:14540, where this test binds. Every phase is judged on PX4's own clock
(``time_boot_ms`` of the messages, i.e. the vehicle's simulated time in lockstep) and bounded in
wall time. Results go to ``px4_flight.json`` in the test's temporary directory and to the log.
"""

from __future__ import annotations

import contextlib
import importlib.util
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import psutil
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.analysis.truth_analysis import load_truth
from quadsil.bridge.px4.sitl import (
    PX4_BUILD_ENV,
    Px4Build,
    Px4Sitl,
    Px4SitlConfig,
    Px4SitlError,
    free_instance,
    instance_is_free,
)
from quadsil.model.port_layout import api_remote_port, hil_port

logger = logging.getLogger(__name__)

#: Instance 0 unless another PX4 or vehicle on this shared machine holds its ports.
PREFERRED_INSTANCE = 0
SEED = 7
TAKEOFF_ALT_M = 2.5  # PX4's stock MIS_TAKEOFF_ALT, checked below
HOLD_S = 30.0
HOLD_TOL_M = 0.3
REACHED_TOL_M = 0.05
#: After disarming: PX4 time watched on the ground, and the largest error of PX4's altitude
#: estimate against the vehicle's truth from touchdown on (PX4 must see the landing).
GROUND_S = 5.0
GROUND_ALT_TOL_M = 0.2
#: Wall-clock bound for each phase (lockstep: PX4's clock only moves with the vehicle).
PHASE_WALL_S = 120.0

# PX4 custom_mode (px4_custom_mode.h): main mode in byte 2, sub mode in byte 3.
PX4_MAIN_AUTO = 4
PX4_SUB_AUTO_LOITER = 3
# ESTIMATOR_STATUS flags that mean local and global position are valid.
EST_POS_OK = (
    mavlink2.ESTIMATOR_ATTITUDE
    | mavlink2.ESTIMATOR_VELOCITY_HORIZ
    | mavlink2.ESTIMATOR_VELOCITY_VERT
    | mavlink2.ESTIMATOR_POS_HORIZ_REL
    | mavlink2.ESTIMATOR_POS_HORIZ_ABS
    | mavlink2.ESTIMATOR_POS_VERT_ABS
)


# --------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def px4_build() -> Px4Build:
    if not os.environ.get(PX4_BUILD_ENV, "").strip():
        pytest.skip(
            f"{PX4_BUILD_ENV} is not set: point it at a PX4 SITL build directory (the one "
            "holding bin/px4 and etc/) to fly real PX4; see README 'Real PX4 SITL'"
        )
    # Set but wrong is a failure, not a skip.
    return Px4Build.from_env()


def _stop_pid(proc: subprocess.Popen[bytes], timeout_s: float = 5.0) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10.0)


def _listening(pid: int, port: int) -> bool:
    try:
        conns = psutil.Process(pid).net_connections(kind="tcp")
    except psutil.Error:
        return False
    return any(c.status == psutil.CONN_LISTEN and c.laddr and c.laddr.port == port for c in conns)


@pytest.fixture
def instance(px4_build: Px4Build) -> int:
    i = free_instance(PREFERRED_INSTANCE)
    if i != PREFERRED_INSTANCE:
        logger.info(
            "instance %d is busy on this machine; flying instance %d", PREFERRED_INSTANCE, i
        )
    return i


@pytest.fixture
def vehicle(tmp_path: Path, instance: int) -> Iterator[subprocess.Popen[bytes]]:
    if importlib.util.find_spec("quadsil.commands.vehicle") is None:
        pytest.fail("`quadsil vehicle` is not available (quadsil/commands/vehicle.py missing)")
    out = tmp_path / "vehicle"
    cmd = [
        sys.executable, "-m", "quadsil", "vehicle", "--airframe", "iris",
        "--instance", str(instance), "--lockstep", "--seed", str(SEED), "--out", str(out),
    ]  # fmt: skip
    log = open(tmp_path / "vehicle.log", "wb")  # noqa: SIM115 - closed in finally
    proc = subprocess.Popen(
        cmd, stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
        start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 30.0
        while not _listening(proc.pid, hil_port(instance)):
            if proc.poll() is not None:
                pytest.fail(
                    f"quadsil vehicle exited with {proc.returncode}: "
                    f"{(tmp_path / 'vehicle.log').read_text()[-2000:]}"
                )
            if time.monotonic() > deadline:
                pytest.fail(f"quadsil vehicle did not listen on TCP {hil_port(instance)} in 30 s")
            time.sleep(0.05)
        yield proc
    finally:
        _stop_pid(proc)
        log.close()


@pytest.fixture
def px4(
    tmp_path: Path, px4_build: Px4Build, instance: int, vehicle: subprocess.Popen[bytes]
) -> Iterator[Px4Sitl]:
    sitl = Px4Sitl(px4_build, Px4SitlConfig(instance=instance, run_dir=tmp_path))
    try:
        sitl.start()
        yield sitl
    finally:
        sitl.stop()


# --------------------------------------------------------------------------- API link


@dataclass
class VehicleView:
    """What PX4 has told us on its API link, with the PX4 time (ms since boot) of each."""

    t_ms: int = 0
    heartbeats: int = 0
    armed: bool = False
    custom_mode: int = 0
    est_flags: int = 0
    prearm_ok: bool = False
    home: mavlink2.MAVLink_home_position_message | None = None
    gpos: mavlink2.MAVLink_global_position_int_message | None = None
    lpos: mavlink2.MAVLink_local_position_ned_message | None = None
    landed_state: int = 0
    acks: dict[int, int] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)
    texts: list[str] = field(default_factory=list)
    #: (PX4 time s, altitude above home m, local z m, main mode, sub mode, armed, landed state)
    trace: list[tuple[float, float, float, int, int, int, int]] = field(default_factory=list)

    @property
    def main_mode(self) -> int:
        return (self.custom_mode >> 16) & 0xFF

    @property
    def sub_mode(self) -> int:
        return (self.custom_mode >> 24) & 0xFF


class ApiLink:
    """The PX4 API link as a MAVSDK-like client sees it: bind 127.0.0.1:14540+i, reply to PX4."""

    def __init__(self, instance: int, px4: Px4Sitl) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", api_remote_port(instance)))
        self.sock.settimeout(0.1)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.peer: tuple[str, int] | None = None
        self.view = VehicleView()
        self.px4 = px4
        self.target_system = instance + 1
        self.on_message: Callable[[mavlink2.MAVLink_message], None] | None = None

    def close(self) -> None:
        self.sock.close()

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        assert self.peer is not None, "PX4 has not talked yet"
        self.sock.sendto(msg.pack(self.mav), self.peer)

    def command(self, cmd: int, *params: float) -> None:
        p = list(params) + [0.0] * (7 - len(params))
        self.view.acks.pop(cmd, None)
        self.send(mavlink2.MAVLink_command_long_message(self.target_system, 1, cmd, 0, *p))

    def _handle(self, m: mavlink2.MAVLink_message) -> None:
        v = self.view
        kind = m.get_type()
        if m.get_srcSystem() != self.target_system:
            return
        if hasattr(m, "time_boot_ms"):
            v.t_ms = max(v.t_ms, m.time_boot_ms)
        if kind == "HEARTBEAT" and m.get_srcComponent() == 1:
            v.heartbeats += 1
            v.armed = bool(m.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            v.custom_mode = m.custom_mode
        elif kind == "SYS_STATUS":
            v.prearm_ok = bool(
                m.onboard_control_sensors_health & mavlink2.MAV_SYS_STATUS_PREARM_CHECK
            )
        elif kind == "ESTIMATOR_STATUS":
            v.est_flags = m.flags
        elif kind == "HOME_POSITION":
            v.home = m
        elif kind == "GLOBAL_POSITION_INT":
            v.gpos = m
            v.trace.append(
                (
                    m.time_boot_ms / 1e3,
                    m.relative_alt / 1e3,
                    v.lpos.z if v.lpos else math.nan,
                    v.main_mode,
                    v.sub_mode,
                    int(v.armed),
                    v.landed_state,
                )
            )
        elif kind == "LOCAL_POSITION_NED":
            v.lpos = m
        elif kind == "EXTENDED_SYS_STATE":
            v.landed_state = m.landed_state
        elif kind == "COMMAND_ACK":
            v.acks[m.command] = m.result
        elif kind == "PARAM_VALUE":
            v.params[m.param_id.rstrip("\x00")] = m.param_value
        elif kind == "STATUSTEXT":
            v.texts.append(m.text)
            logger.info("PX4 says: %s", m.text)
        if self.on_message is not None:
            self.on_message(m)

    def pump(self) -> None:
        """Receive and handle what has arrived (up to 0.1 s wait)."""
        try:
            data, addr = self.sock.recvfrom(65535)
        except TimeoutError:
            return
        self.peer = addr
        for m in self.mav.parse_buffer(data) or []:
            if m.get_type() != "BAD_DATA":
                self._handle(m)

    def wait(
        self,
        what: str,
        cond: Callable[[VehicleView], bool],
        sim_timeout_s: float,
        wall_timeout_s: float = PHASE_WALL_S,
        resend: Callable[[], None] | None = None,
    ) -> float:
        """Pump until ``cond`` holds; bounded in PX4 time and wall time. Returns PX4 time (s)."""
        t0_ms = self.view.t_ms
        wall_deadline = time.monotonic() + wall_timeout_s
        last_send_ms = -(10**9)
        while not cond(self.view):
            if (
                resend is not None
                and self.peer is not None
                and self.view.t_ms - last_send_ms > 1000
            ):
                resend()
                last_send_ms = self.view.t_ms
            self.pump()
            if not self.px4.running():
                pytest.fail(f"PX4 died while waiting for {what}:\n{self.px4.log_tail()}")
            if (self.view.t_ms - t0_ms) / 1e3 > sim_timeout_s:
                pytest.fail(
                    f"no {what} within {sim_timeout_s} s of PX4 time; "
                    f"PX4 said {self.view.texts[-5:]}\n{self.px4.log_tail()}"
                )
            if time.monotonic() > wall_deadline:
                pytest.fail(
                    f"no {what} within {wall_timeout_s} s wall (PX4 time "
                    f"{self.view.t_ms / 1e3:.1f} s; lockstep stalled?)\n{self.px4.log_tail()}"
                )
        return self.view.t_ms / 1e3


def _acked(cmd: int) -> Callable[[VehicleView], bool]:
    return lambda v: v.acks.get(cmd) == mavlink2.MAV_RESULT_ACCEPTED


def _rel_alt_m(v: VehicleView) -> float:
    return v.gpos.relative_alt / 1000.0 if v.gpos is not None else math.nan


# --------------------------------------------------------------------------- the flight


@pytest.mark.px4
@pytest.mark.e2e
@pytest.mark.slow
def test_px4_takeoff_hold_land(
    px4: Px4Sitl, vehicle: subprocess.Popen[bytes], tmp_path: Path
) -> None:
    wall0 = time.monotonic()
    link = ApiLink(px4.config.instance, px4)
    results: dict[str, object] = {}
    try:
        v = link.view
        link.wait("PX4 heartbeat", lambda v: v.heartbeats > 0, 60.0)

        # 1. Estimator: local and global position valid, home set.
        t_init = link.wait(
            "estimator init (local+global position, home)",
            lambda v: (
                (v.est_flags & EST_POS_OK) == EST_POS_OK
                and v.gpos is not None
                and v.home is not None
                and v.lpos is not None
            ),
            sim_timeout_s=90.0,
            resend=lambda: link.command(
                mavlink2.MAV_CMD_REQUEST_MESSAGE, mavlink2.MAVLINK_MSG_ID_HOME_POSITION
            ),
        )
        results["estimator_init_px4_s"] = t_init
        results["estimator_init_wall_s"] = time.monotonic() - wall0
        results["ready_to_arm_px4_s"] = link.wait(
            "preflight checks passing (SYS_STATUS prearm bit)", lambda v: v.prearm_ok, 30.0
        )

        # 2. Stock takeoff altitude.
        link.wait(
            "MIS_TAKEOFF_ALT", lambda v: "MIS_TAKEOFF_ALT" in v.params, 10.0,
            resend=lambda: link.send(mavlink2.MAVLink_param_request_read_message(
                link.target_system, 1, b"MIS_TAKEOFF_ALT", -1)),
        )  # fmt: skip
        assert v.params["MIS_TAKEOFF_ALT"] == pytest.approx(TAKEOFF_ALT_M)

        # 3. Arm, 4. take off (NaN altitude: PX4 uses MIS_TAKEOFF_ALT above home).
        t_flight0 = v.t_ms / 1e3
        wall_flight0 = time.monotonic()
        link.wait(
            "arming",
            lambda v: v.armed,
            10.0,
            resend=lambda: link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0),
        )
        nan = math.nan
        link.wait(
            "takeoff accepted",
            _acked(mavlink2.MAV_CMD_NAV_TAKEOFF),
            10.0,
            resend=lambda: link.command(
                mavlink2.MAV_CMD_NAV_TAKEOFF, nan, 0.0, 0.0, nan, nan, nan, nan
            ),
        )
        # PX4 ends its takeoff slightly low and creeps up in Hold:
        # the climb is done when Hold has brought it to within REACHED_TOL_M of the target.
        t_climb = link.wait(
            "climb to 2.5 m in Hold",
            lambda v: (
                v.main_mode == PX4_MAIN_AUTO
                and v.sub_mode == PX4_SUB_AUTO_LOITER
                and abs(_rel_alt_m(v) - TAKEOFF_ALT_M) < REACHED_TOL_M
            ),
            sim_timeout_s=40.0,
        )
        results["climb_px4_s"] = t_climb - t_flight0

        # 5. Hold 30 s of PX4 time: altitude above home and horizontal drift from the start.
        assert v.lpos is not None
        x0, y0 = v.lpos.x, v.lpos.y
        t_hold0 = v.t_ms
        worst = {"alt": 0.0, "horiz": 0.0}

        def track(m: mavlink2.MAVLink_message) -> None:
            if m.get_type() == "GLOBAL_POSITION_INT":
                worst["alt"] = max(worst["alt"], abs(m.relative_alt / 1000.0 - TAKEOFF_ALT_M))
            elif m.get_type() == "LOCAL_POSITION_NED":
                worst["horiz"] = max(worst["horiz"], math.hypot(m.x - x0, m.y - y0))

        link.on_message = track
        link.wait(
            "30 s hold", lambda v: v.t_ms - t_hold0 >= HOLD_S * 1e3, sim_timeout_s=HOLD_S + 5.0
        )
        link.on_message = None
        results["hold_px4_s"] = [t_hold0 / 1e3, v.t_ms / 1e3]
        results["hold_max_alt_err_m"] = worst["alt"]
        results["hold_max_horiz_drift_m"] = worst["horiz"]
        assert v.armed, "PX4 disarmed during the hold"

        # 6. Land and disarm (COM_DISARM_LAND).
        link.wait(
            "land accepted",
            _acked(mavlink2.MAV_CMD_NAV_LAND),
            10.0,
            resend=lambda: link.command(
                mavlink2.MAV_CMD_NAV_LAND, 0.0, 0.0, 0.0, nan, nan, nan, nan
            ),
        )
        t_landed = link.wait(
            "landed and disarmed",
            lambda v: not v.armed and v.landed_state == mavlink2.MAV_LANDED_STATE_ON_GROUND,
            sim_timeout_s=40.0,
        )
        wall_flight = time.monotonic() - wall_flight0
        results["flight_px4_s"] = t_landed - t_flight0
        results["flight_wall_s"] = wall_flight
        results["real_time_factor"] = (t_landed - t_flight0) / wall_flight
        results["final_rel_alt_m"] = _rel_alt_m(v)
        results["landing_min_rel_alt_m"] = min(
            row[1] for row in v.trace if row[0] >= results["hold_px4_s"][1]
        )
        # 7. Stay on the ground: PX4's altitude estimate must not drift after the touchdown.
        results["ground_px4_s"] = [t_landed, link.wait(
            f"{GROUND_S:.0f} s on the ground", lambda v: v.t_ms / 1e3 - t_landed >= GROUND_S,
            sim_timeout_s=GROUND_S + 5.0,
        )]  # fmt: skip
    finally:
        link.close()
        results["total_wall_s"] = time.monotonic() - wall0
        (tmp_path / "px4_flight.json").write_text(json.dumps(results, indent=2))
        with open(tmp_path / "px4_trace.csv", "w") as f:
            f.write("t_px4_s,rel_alt_m,local_z_ned_m,main_mode,sub_mode,armed,landed_state\n")
            f.writelines(",".join(str(x) for x in row) + "\n" for row in link.view.trace)
        logger.info("PX4 flight results: %s", json.dumps(results))

    # PX4's view (its estimate on the API link).
    assert results["hold_max_alt_err_m"] <= HOLD_TOL_M, results
    assert results["hold_max_horiz_drift_m"] <= HOLD_TOL_M, results

    # The vehicle's truth over the same window (its clock is PX4's clock in lockstep).
    _stop_pid(vehicle)  # flushes its run directory
    truth = _truth_summary(tmp_path / "vehicle", *results["hold_px4_s"], trace=link.view.trace)
    results.update(truth)
    (tmp_path / "px4_flight.json").write_text(json.dumps(results, indent=2))
    logger.info("vehicle truth: %s", json.dumps(truth))
    assert truth["truth_hold_max_alt_err_m"] <= HOLD_TOL_M, results
    assert truth["truth_hold_max_horiz_drift_m"] <= HOLD_TOL_M, results
    assert truth["truth_final_contact"] == "landed", results
    assert abs(truth["truth_final_alt_m"]) < 0.05, results
    assert truth["ground_max_rel_alt_err_m"] <= GROUND_ALT_TOL_M, results


def _truth_summary(
    run_dir: Path, t0_s: float, t1_s: float, trace: list[tuple[float, ...]]
) -> dict[str, object]:
    """Hold error and final state from the vehicle's logged truth (``steps_*.npz``, ENU), and
    the error of PX4's altitude above home (``trace``) from the touchdown after the hold on."""
    t_usec, truth = load_truth(run_dir)  # raises when nothing was logged
    t = t_usec * 1e-6
    e, n = truth["px"], truth["py"]
    u = truth["pz"] - truth["pz"][0]
    win = (t >= t0_s) & (t <= t1_s)
    assert win.sum() > 0.9 * (t1_s - t0_s) * 250, "truth log does not cover the hold"
    contact = int(truth["contact"][-1])
    landed = np.flatnonzero((t > t1_s) & (truth["contact"] == 1))
    assert landed.size, "the truth log shows no touchdown after the hold"
    t_touch = float(t[landed[0]])
    est = np.array([(row[0], row[1]) for row in trace if row[0] >= t_touch])
    assert len(est) > 10, "too few altitude estimates after the touchdown"
    err = est[:, 1] - np.interp(est[:, 0], t, u)
    return {
        "truth_touchdown_px4_s": t_touch,
        "ground_max_rel_alt_err_m": float(np.abs(err).max()),
        "ground_rel_alt_err_at_end_m": float(err[-1]),
        "truth_hold_max_alt_err_m": float(np.abs(u[win] - TAKEOFF_ALT_M).max()),
        "truth_hold_max_horiz_drift_m": float(
            np.hypot(e[win] - e[win][0], n[win] - n[win][0]).max()
        ),
        "truth_final_alt_m": float(u[-1]),
        "truth_final_contact": {0: "airborne", 1: "landed", 2: "crashed"}.get(contact, contact),
    }


def test_px4_build_env_errors(tmp_path: Path) -> None:
    """The launcher names the variable and what is wrong (runs without PX4)."""
    with pytest.raises(Px4SitlError, match=PX4_BUILD_ENV):
        Px4Build.from_env({})
    with pytest.raises(Px4SitlError, match="bin/px4"):
        Px4Build.from_env({PX4_BUILD_ENV: str(tmp_path)})


def test_px4_environment_stays_local_and_stock(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Inherited variables that would redirect PX4 or change its parameters are removed."""
    monkeypatch.setenv("PX4_SIM_HOST_ADDR", "192.0.2.1")
    monkeypatch.setenv("PX4_SIM_HOSTNAME", "elsewhere")
    monkeypatch.setenv("PX4_PARAM_MPC_XY_VEL_MAX", "20")
    monkeypatch.setenv("PX4_SIM_SPEED_FACTOR", "5")
    sitl = Px4Sitl(Px4Build(tmp_path), Px4SitlConfig(instance=3, params={"COM_DISARM_LAND": 4}))
    env = sitl.environment()
    assert "PX4_SIM_HOST_ADDR" not in env and "PX4_SIM_HOSTNAME" not in env
    assert "PX4_PARAM_MPC_XY_VEL_MAX" not in env and "PX4_SIM_SPEED_FACTOR" not in env
    assert env["PX4_SYS_AUTOSTART"] == "10016" and env["PX4_SIM_MODEL"] == "none_iris"
    assert env["PX4_PARAM_COM_DISARM_LAND"] == "4"
    sitl.workdir = tmp_path / "w"
    cmd = sitl.command()
    assert cmd[1:5] == ["-d", "-i", "3", "-w"] and cmd[-1] == str(tmp_path / "etc")
    assert (hil_port(3), api_remote_port(3)) == (4563, 14543)


@pytest.mark.px4
@pytest.mark.e2e
def test_px4_one_server_per_instance_and_stop_without_vehicle(
    px4_build: Px4Build, instance: int, tmp_path: Path
) -> None:
    """A second PX4 on a busy instance is refused; a PX4 still waiting for its vehicle stops."""
    first = Px4Sitl(px4_build, Px4SitlConfig(instance=instance, run_dir=tmp_path / "a"))
    try:
        first.start()
        first.wait_for("Waiting for simulator to accept connection", timeout_s=30.0)
        second = Px4Sitl(px4_build, Px4SitlConfig(instance=instance, run_dir=tmp_path / "b"))
        with pytest.raises(Px4SitlError, match="already running|in use"):
            second.start()
        assert second.process is None
    finally:
        first.stop(term_timeout_s=2.0)  # blocked in its startup script: SIGKILL path
    assert not first.running()
    deadline = time.monotonic() + 10.0
    while not instance_is_free(instance):
        assert time.monotonic() < deadline, f"instance {instance} still busy after PX4 stopped"
        time.sleep(0.05)


def test_px4_config_airframe_hover_and_absolute_run_dir(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """PX4 gets the airframe's hover thrust as MPC_THR_HOVER (a caller's value wins), and a
    relative run directory becomes absolute (PX4 resolves ``-w`` inside itself)."""
    from quadsil.bridge.px4.sitl import airframe_params
    from quadsil.vehicle.flight_vehicle import flight_airframe

    hover = airframe_params("iris")["MPC_THR_HOVER"]
    assert hover == pytest.approx(flight_airframe("iris").hover_command(), abs=1e-4)
    assert hover == pytest.approx(0.705, abs=0.001)
    monkeypatch.chdir(tmp_path)
    cfg = Px4SitlConfig(run_dir=Path("run-step"))
    assert cfg.run_dir == tmp_path / "run-step" and cfg.run_dir.is_absolute()
