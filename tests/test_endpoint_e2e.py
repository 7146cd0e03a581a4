"""End to end: MAVSDK (native and gRPC) and MAVProxy against ``quadsil up`` (the real
embedded autopilot flying the real vehicle) on a free instance, so that the tests can share
a machine.

``up --speed 2`` runs lockstep paced at 2x real time: MAVSDK's own timeouts and setpoint
streams are on the wall clock, so the run must not race far ahead of it. Waits are on
telemetry conditions with bounded timeouts.
"""

from __future__ import annotations

import asyncio
import math
import subprocess
import threading
import time

import pytest
from autopilot_harness import stop_process
from endpoint_harness import Client
from pymavlink.dialects.v20 import common as mavlink2
from test_endpoint_mavproxy import _mavproxy, _Proc
from up_harness import running_up

pytestmark = [pytest.mark.e2e, pytest.mark.slow]
M = mavlink2
SPEED = 2.0


def wait_for(cond, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def sil(tmp_path):
    """``quadsil up`` with one vehicle on a free instance; yields the instance. Started again
    on another instance if a port was taken meanwhile, stopped with SIGTERM (``up`` stops
    what it started), and no process of it may be left behind (up_harness)."""
    with running_up(tmp_path, 1, SPEED, extra=("--seed", "7")) as (i, _up, _children):
        yield i


@pytest.fixture
def mavsdk_system(sil):
    import mavsdk

    cfg = mavsdk.Configuration.create_with_component_type(mavsdk.ComponentType.GROUND_STATION)
    sdk = mavsdk.Mavsdk(cfg)
    try:
        assert sdk.add_any_connection(f"udpin://127.0.0.1:{14540 + sil}") == (
            mavsdk.ConnectionResult.SUCCESS
        )
        system = sdk.first_autopilot(30.0)
        assert system is not None, "MAVSDK saw no autopilot"
        yield sil, system
    finally:
        sdk.destroy()


class Listener:
    """An additional pymavlink client on the API link that keeps everything it hears."""

    def __init__(self, instance: int) -> None:
        self.c = Client(target=("127.0.0.1", 14580 + instance))
        self.msgs: list = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_hb:
                self.c.mav.heartbeat_send(6, 8, 0, 0, 0)
                next_hb = time.monotonic() + 0.5
            self.c._read()
            keep = [m for m in self.c.pending if m.get_type() in ("MISSION_ITEM_REACHED",
                    "MISSION_CURRENT", "STATUSTEXT")]  # fmt: skip
            self.msgs.extend(keep)
            self.c.pending.clear()

    def close(self) -> None:
        self._stop.set()
        self._t.join(5.0)
        self.c.close()


def _hover_checks(tel) -> None:
    """Takeoff ends in Hold at MIS_TAKEOFF_ALT (2.5 m) +- 0.3 m, and stays there."""
    from mavsdk.plugins.telemetry import FlightMode

    wait_for(lambda: tel.in_air(), 20.0, "in air")
    # (the mode before the takeoff is Hold too: MAVSDK may not have seen Takeoff yet)
    wait_for(lambda: tel.flight_mode() == FlightMode.HOLD
             and -tel.odometry().position_body.z_m > 2.3, 30.0, "Hold after takeoff")
    # judge the hover over 3 s of the vehicle's own (simulated) time, whatever the speed
    t_start = tel.odometry().time_usec
    t_last = t_start
    alts = []
    while t_last - t_start < 3_000_000:
        odo = wait_for(lambda prev=t_last: (o := tel.odometry()).time_usec != prev and o, 10.0,
                       "new odometry")  # fmt: skip
        t_last = odo.time_usec
        alts.append(-odo.position_body.z_m)
    assert min(alts) >= 2.2 and max(alts) <= 2.8, f"hover {min(alts):.2f}..{max(alts):.2f} m"


def test_mavsdk_native_full_flight(mavsdk_system):
    from mavsdk import Autopilot
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.offboard import Attitude, Offboard, PositionNedYaw
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    i, system = mavsdk_system
    assert system.autopilot_type() == Autopilot.PX4 and system.get_system_id() == i + 1
    tel, action, off = Telemetry(system), Action(system), Offboard(system)
    wait_for(lambda: (h := tel.health()).is_global_position_ok and h.is_home_position_ok,
             60.0, "global position and home")  # fmt: skip
    pos = tel.position()
    assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-4)
    assert abs(tel.attitude_euler().roll_deg) < 5.0
    assert tel.armed() is False and tel.in_air() is False
    assert tel.flight_mode() in (FlightMode.HOLD, FlightMode.POSCTL, FlightMode.READY)
    assert tel.battery().remaining_percent > 50.0

    action.arm()
    wait_for(lambda: tel.armed(), 5.0, "armed")
    action.takeoff()
    _hover_checks(tel)

    # offboard: attitude + hover thrust for 2 s simulated, then a position 2 m north
    hover = tel.fixedwing_metrics().throttle_percentage  # VFR_HUD throttle, MAVSDK: 0..1
    assert 0.3 < hover < 0.95
    yaw = tel.attitude_euler().yaw_deg
    off.set_attitude(Attitude(0.0, 0.0, yaw, hover))
    off.start()  # right after the first setpoint, as MAVSDK's examples do (PX4 accepts it)
    wait_for(lambda: tel.flight_mode() == FlightMode.OFFBOARD, 5.0, "Offboard")
    t0 = last = tel.odometry().time_usec
    while last - t0 < 2_000_000:  # 2 s of the vehicle's time
        assert 1.0 < tel.position().relative_altitude_m < 4.0, "attitude offboard lost height"
        assert tel.flight_mode() == FlightMode.OFFBOARD
        last = wait_for(lambda prev=last: (t := tel.odometry().time_usec) != prev and t, 10.0,
                        "new odometry")  # fmt: skip
    ned = tel.position_velocity_ned().position
    target = (ned.north_m + 2.0, ned.east_m, -2.5)
    off.set_position_ned(PositionNedYaw(*target, yaw))

    def at_target():
        p = tel.position_velocity_ned().position
        return math.dist((p.north_m, p.east_m, p.down_m), target) < 0.3

    wait_for(at_target, 20.0, "offboard position reached")
    off.stop()
    wait_for(lambda: tel.flight_mode() == FlightMode.HOLD, 5.0, "Hold after offboard")

    action.land()
    wait_for(lambda: not tel.in_air(), 40.0, "landed")
    wait_for(lambda: not tel.armed(), 10.0, "auto-disarm after landing")


def test_mavsdk_mission_square_flown_and_reported(mavsdk_system):
    from mavsdk.plugins.action import Action
    from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
    from mavsdk.plugins.telemetry import Telemetry

    i, system = mavsdk_system
    tel, action, mission = Telemetry(system), Action(system), Mission(system)
    listener = Listener(i)
    try:
        wait_for(lambda: (h := tel.health()).is_global_position_ok and h.is_home_position_ok,
                 60.0, "global position and home")  # fmt: skip
        home = tel.home()
        d = 8.0 / 111_111.0  # 8 m in latitude degrees
        dlon = d / math.cos(math.radians(home.latitude_deg))
        corners = [(d, 0.0), (d, dlon), (0.0, dlon), (0.0, 0.0)]
        plan = MissionPlan([
            MissionItem(home.latitude_deg + a, home.longitude_deg + b, 5.0, 3.0, False,
                        math.nan, math.nan, None, 0.0, math.nan, 1.0, math.nan, math.nan, None)
            for a, b in corners
        ])  # fmt: skip
        mission.set_return_to_launch_after_mission(False)
        mission.upload_mission(plan)
        down = mission.download_mission().mission_items
        assert [(round(m.latitude_deg, 6), round(m.longitude_deg, 6), m.relative_altitude_m)
                for m in down] == [
            (round(m.latitude_deg, 6), round(m.longitude_deg, 6), m.relative_altitude_m)
            for m in plan.mission_items
        ]  # fmt: skip
        action.arm()
        mission.start_mission()
        wait_for(lambda: mission.is_mission_finished(), 120.0, "mission finished")
        progress = mission.mission_progress()
        assert progress.current == progress.total == 4
        reached = {m.seq for m in listener.msgs if m.get_type() == "MISSION_ITEM_REACHED"}
        assert reached >= set(range(4)), reached
        # the last corner is home: the vehicle is back within a few metres, at 5 m
        p = tel.position()
        assert abs(p.relative_altitude_m - 5.0) < 0.5
        action.land()
        wait_for(lambda: not tel.armed(), 60.0, "landed and disarmed")
    finally:
        listener.close()


def test_mavsdk_grpc_flight(sil, tmp_path):
    from pathlib import Path

    import mavsdk_grpc
    from mavsdk_grpc import System
    from mavsdk_grpc.offboard import Attitude, PositionNedYaw
    from test_endpoint_mavsdk import _free_tcp_port

    server = Path(mavsdk_grpc.__file__).parent / "bin" / "mavsdk_server"
    port = _free_tcp_port()
    proc = subprocess.Popen(
        [str(server), "-p", str(port), f"udpin://127.0.0.1:{14540 + sil}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path,
    )  # fmt: skip

    async def first(aiter, cond=lambda _x: True):
        async for x in aiter:
            if cond(x):
                return x

    async def scenario():
        drone = System(mavsdk_server_address="127.0.0.1", port=port)
        await drone.connect()
        async with asyncio.timeout(60.0):
            await first(drone.core.connection_state(), lambda s: s.is_connected)
            await first(drone.telemetry.health(),
                        lambda h: h.is_global_position_ok and h.is_home_position_ok)  # fmt: skip
            info = await drone.info.get_version()
            assert info.flight_sw_major == 1
            pos = await first(drone.telemetry.position())
            assert pos.latitude_deg == pytest.approx(47.397742, abs=1e-4)
            assert (await first(drone.telemetry.battery())).remaining_percent > 50.0
            assert (await first(drone.telemetry.armed())) is False
            await drone.action.arm()
            await first(drone.telemetry.armed(), bool)
            await drone.action.takeoff()
            await first(drone.telemetry.in_air(), bool)
            await first(drone.telemetry.flight_mode(), lambda m: m.name == "HOLD")
            # hold: 3 s of the vehicle's own (simulated) time within 2.5 +- 0.3 m
            alts, t_first = [], None
            async for odo in drone.telemetry.odometry():
                t_first = odo.time_usec if t_first is None else t_first
                alts.append(-odo.position_body.z_m)
                if odo.time_usec - t_first > 3_000_000:
                    break
            assert min(alts) >= 2.2 and max(alts) <= 2.8, (min(alts), max(alts))
            # offboard with attitude setpoints: 5 deg roll at about hover thrust
            await drone.offboard.set_attitude(Attitude(5.0, 0.0, 0.0, 0.705))
            await drone.offboard.start()
            await first(drone.telemetry.flight_mode(), lambda m: m.name == "OFFBOARD")
            await first(drone.telemetry.attitude_euler(), lambda a: abs(a.roll_deg - 5.0) < 1.5)
            # then with position setpoints
            ned = (await first(drone.telemetry.position_velocity_ned())).position
            target = (ned.north_m, ned.east_m + 2.0, -2.5)
            await drone.offboard.set_position_ned(PositionNedYaw(*target, 0.0))
            await first(
                drone.telemetry.position_velocity_ned(),
                lambda pv: math.dist((pv.position.north_m, pv.position.east_m,
                                      pv.position.down_m), target) < 0.3,
            )  # fmt: skip
            await drone.offboard.stop()
            await drone.action.land()
            await first(drone.telemetry.in_air(), lambda a: not a)
            await first(drone.telemetry.armed(), lambda a: not a)

    try:
        asyncio.run(scenario())
    finally:
        stop_process(proc)


@pytest.mark.xdist_group("udp-14550")  # binds the GCS port: one such test at a time
def test_mavproxy_on_the_real_autopilot(sil, tmp_path):
    mp = _Proc(
        [_mavproxy(), "--master=udpin:127.0.0.1:14550", "--no-state",
         f"--target-system={sil + 1}", "--default-modules=param,mode,cmdlong"],
        cwd=tmp_path,
    )  # fmt: skip
    try:
        mp.wait_for(rf"Detected vehicle {sil + 1}:1", 30.0)
        count = int(mp.wait_for(r"Received (\d+) parameters", 30.0).group(1))
        assert count >= 40
        mp.send("param set MPC_XY_CRUISE 7.5")
        # read back: the echo updates MAVProxy's cache; ask until it shows the new value
        deadline = time.monotonic() + 10.0
        while True:
            mark = len(mp.lines)
            mp.send("param show MPC_XY_CRUISE")
            m = mp.wait_for(r"MPC_XY_CRUISE\s+([0-9.]+)", 5.0, start=mark)
            if float(m.group(1)) == pytest.approx(7.5):
                break
            assert time.monotonic() < deadline, "MPC_XY_CRUISE never read back as 7.5"
            time.sleep(0.2)
        # position: once the estimator has converged GLOBAL_POSITION_INT flows
        deadline = time.monotonic() + 60.0
        while True:
            mark = len(mp.lines)
            mp.send("status GLOBAL_POSITION_INT")
            try:
                m = mp.wait_for(r"GLOBAL_POSITION_INT \{.*lat : (-?\d+), lon : (-?\d+)", 1.0,
                                start=mark)  # fmt: skip
                break
            except AssertionError:
                assert time.monotonic() < deadline, "no GLOBAL_POSITION_INT in MAVProxy"
        assert abs(int(m.group(1)) - 473977420) < 2000 and abs(int(m.group(2)) - 85455940) < 3000
        # mode change Hold -> Position (needs the position estimate)
        mark = len(mp.lines)
        mp.send("long DO_SET_MODE 1 3 0")
        mp.wait_for(r"DO_SET_MODE: ACCEPTED", 10.0, start=mark)
        mp.wait_for(r"Mode POSCTL|POSCTL>", 10.0, start=mark)
    finally:
        mp.stop()


@pytest.mark.faults
def test_fuzz_both_ports_while_hovering(sil):
    """10,000 random and mutated frames at each UDP port while the real vehicle hovers: the
    autopilot keeps flying and answering."""
    from test_endpoint_fuzz import fuzz_frames

    i = sil
    sysid, tgt = i + 1, (i + 1, 1)
    c = Client(bind_port=14540 + i)  # the API link's default remote: answers come here
    fuzzers = [Client(target=("127.0.0.1", port + i)) for port in (18570, 14580)]
    try:
        assert c.recv("HOME_POSITION", timeout=60.0) is not None, "no home (estimator)"
        c.command_long(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=tgt)
        assert c.ack(M.MAV_CMD_COMPONENT_ARM_DISARM).result == M.MAV_RESULT_ACCEPTED
        c.command_long(M.MAV_CMD_NAV_TAKEOFF, target=tgt)
        assert c.ack(M.MAV_CMD_NAV_TAKEOFF).result == M.MAV_RESULT_ACCEPTED
        hold = c.recv("HEARTBEAT", lambda m: m.get_srcSystem() == sysid and m.base_mode & 128
                      and m.custom_mode == 0x03040000, timeout=60.0)  # fmt: skip
        assert hold is not None, "no Hold after takeoff"
        frames = fuzz_frames(seed=11, n=10_000)
        for k in range(0, len(frames), 200):
            for f in fuzzers:
                for data in frames[k : k + 200]:
                    f.send_raw(data)
            c.mav.heartbeat_send(6, 8, 0, 0, 0)
            time.sleep(0.01)  # a paced flood: ~20,000 frames/s per port
        c.pending.clear()
        # still flying at the takeoff height, armed, and answering
        lp = c.recv("LOCAL_POSITION_NED", timeout=5.0)
        assert lp is not None and -2.9 < lp.z < -2.1, lp
        hb = c.recv("HEARTBEAT", lambda m: m.get_srcSystem() == sysid, timeout=5.0)
        assert hb is not None and hb.base_mode & 128
        c.mav.param_request_read_send(*tgt, b"MIS_TAKEOFF_ALT", -1)
        assert c.recv("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT", 5.0) is not None
        c.command_long(M.MAV_CMD_NAV_LAND, target=tgt)
        assert c.ack(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        disarmed = c.recv("HEARTBEAT", lambda m: m.get_srcSystem() == sysid
                          and not m.base_mode & 128, timeout=60.0)  # fmt: skip
        assert disarmed is not None
    finally:
        c.close()
        for f in fuzzers:
            f.close()
