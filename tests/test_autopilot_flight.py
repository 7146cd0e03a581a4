"""End-to-end flights of the embedded autopilot against the real vehicle process (lockstep):
estimator accuracy at hover, takeoff/hold/land/auto-disarm, offboard setpoints, offboard loss
failsafe. Everything is paced on simulated time (see autopilot_harness)."""

from __future__ import annotations

import math

import pytest
from autopilot_harness import (
    during,
    run_scenario,
    truth_alt_above_home,
    truth_errors,
    until,
)

from quadsil.bridge.mavlink.px4_enums import (
    MavResult,
    Px4Mode,
)
from quadsil.model.quaternion import qfrom_euler

pytestmark = [pytest.mark.e2e]

ACCEPTED = MavResult.ACCEPTED


def _takeoff(ap):
    c = ap.core
    yield from until(ap, lambda: c.est.local_valid and c.home.valid, 30, "position valid")
    assert c.arm(True, False) == (ACCEPTED, "")
    assert c.takeoff(None)[0] == ACCEPTED
    yield from until(ap, lambda: c.commander.mode == Px4Mode.AUTO_LOITER, 20, "takeoff done")


def test_estimator_accuracy_at_hover():
    stats = {"p": [], "v": [], "a": []}

    def scenario(ap):
        yield from _takeoff(ap)
        yield from during(ap, 5.0)  # settle

        def sample():
            dp, dv, da = truth_errors(ap)
            stats["p"].append(dp)
            stats["v"].append(dv)
            stats["a"].append(da)

        yield from during(ap, 20.0, sample)

    run_scenario(scenario)
    n = len(stats["p"])
    assert n > 4000
    rms = {k: math.sqrt(sum(x * x for x in v) / n) for k, v in stats.items()}
    worst = {k: max(v) for k, v in stats.items()}
    print(f"hover estimate errors: rms {rms}, max {worst}")
    assert worst["a"] < 1.0, worst
    assert worst["p"] < 0.5, worst
    assert worst["v"] < 0.2, worst


def _views_agree(ap) -> None:
    """The 50 Hz streams packed from the core's stream_view() are the bytes packed from its
    whole snapshot (autopilot/mavlink/endpoint.py sends the cheaper view's), and its
    mission_view() says what the snapshot says of the mode and the mission."""
    from quadsil.autopilot.mavlink.streams import VIEW_STREAMS, StreamBuilder

    builder = StreamBuilder(uid_base=1, unix_epoch_start_usec=0)
    snap, view = ap.core.snapshot(), ap.core.stream_view()
    for msg_id in VIEW_STREAMS:
        pack = builder.packer(msg_id)
        assert pack(view) == pack(snap), msg_id
    mission = ap.core.mission_view()
    for name in mission._fields:
        assert getattr(mission, name) == getattr(snap, name), name


def _checking_views(scenario):
    def checked(ap):
        for _ in scenario(ap):
            _views_agree(ap)
            yield

    return checked


def test_takeoff_hold_land_auto_disarm():
    """Take-off to 2.5 m, a 15 s hold, a landing and the auto-disarm after COM_DISARM_LAND;
    on every step of it the 50 Hz streams packed from the core's stream view equal those
    packed from its snapshot (on the ground before home, taking off, holding, landing)."""
    rec = {"alt": [], "texts": []}

    def scenario(ap):
        c = ap.core
        yield from _takeoff(ap)
        assert abs(truth_alt_above_home(ap) - 2.5) < 0.3
        yield from during(ap, 15.0, lambda: rec["alt"].append(truth_alt_above_home(ap)))
        assert c.arm(False, False)[0] == MavResult.TEMPORARILY_REJECTED  # in the air
        assert c.land()[0] == ACCEPTED
        yield from until(ap, lambda: c.commander.landed, 15, "landing detected")
        t_landed = c.time_usec
        assert c.commander.armed
        yield from until(ap, lambda: not c.commander.armed, 5, "auto-disarm")
        assert 1.5e6 < c.time_usec - t_landed < 2.6e6  # COM_DISARM_LAND 2 s
        rec["texts"] = [t for _, t in c.pop_statustext()]

    run_scenario(_checking_views(scenario))
    assert min(rec["alt"]) > 2.2 and max(rec["alt"]) < 2.8, (min(rec["alt"]), max(rec["alt"]))
    assert "Disarmed by landing" in rec["texts"]


def test_offboard_position_attitude_and_loss_failsafe():
    rec: dict = {}

    def scenario(ap):
        c = ap.core
        yield from _takeoff(ap)
        home = c.home.pos_ned
        target = (home[0] + 3.0, home[1] - 2.0, home[2] - 3.5)
        # OFFBOARD needs a setpoint stream first
        assert c.set_mode(Px4Mode.OFFBOARD)[0] == MavResult.TEMPORARILY_REJECTED
        last = [0]

        def stream_position():
            if c.time_usec - last[0] >= 50_000:  # 20 Hz, as MAVSDK
                last[0] = c.time_usec
                ok, why = c.offboard_position(
                    c.time_usec, target, (None,) * 3, (None,) * 3, 0.0, None
                )
                assert ok, why

        yield from during(ap, 0.3, stream_position)
        assert c.set_mode(Px4Mode.OFFBOARD) == (ACCEPTED, "")
        yield from during(ap, 10.0, stream_position)
        err = math.dist(c.est.pos_ned, target)
        rec["pos_err"] = err
        assert err < 0.3, err

        # attitude + thrust: level with 10 deg of roll, thrust from the hover estimate plus a
        # small altitude loop done by the "client"
        q_sp = tuple(qfrom_euler(math.radians(10.0), 0.0, 0.0))
        z0 = c.est.pos_ned[2]

        def stream_attitude():
            if c.time_usec - last[0] >= 50_000:
                last[0] = c.time_usec
                h = c.posctl.hover_thrust
                thr = h / math.cos(math.radians(10.0)) + 0.05 * (c.est.pos_ned[2] - z0)
                thr -= 0.05 * c.est.vel_ned[2]
                ok, why = c.offboard_attitude(c.time_usec, q_sp, (None, None, None), thr)
                assert ok, why

        yield from during(ap, 3.0, stream_attitude)
        roll = math.degrees(c.est.roll)
        rec["roll"] = roll
        assert abs(roll - 10.0) < 2.0, roll
        assert c.est.vel_ned[1] > 0.5  # rolling right accelerates east
        # body rates + thrust (type_mask 128): level roll/pitch rates, yaw at 0.5 rad/s
        yaw0 = c.est.yaw

        def stream_rates():
            if c.time_usec - last[0] >= 50_000:
                last[0] = c.time_usec
                ok, why = c.offboard_attitude(
                    c.time_usec, None, (-0.5 * c.est.roll, -0.5 * c.est.pitch, 0.5),
                    c.posctl.hover_thrust,
                )  # fmt: skip
                assert ok, why

        yield from during(ap, 2.0, stream_rates)
        turned = math.remainder(c.est.yaw - yaw0, 2 * math.pi)
        rec["yaw_turn"] = turned
        assert 0.8 < turned < 1.1, turned  # about 2 s x 0.5 rad/s, after the spin-up
        # setpoints stop: Hold within COM_OF_LOSS_T (1 s), later land, STATUSTEXT says why
        t_stop = c.time_usec
        yield from until(ap, lambda: c.commander.mode == Px4Mode.AUTO_LOITER, 1.1, "hold")
        rec["hold_after_s"] = (c.time_usec - t_stop) * 1e-6
        yield from until(ap, lambda: c.commander.mode == Px4Mode.AUTO_LAND, 10, "failsafe land")
        yield from until(ap, lambda: not c.commander.armed, 30, "landed and disarmed")
        rec["texts"] = [t for _, t in c.pop_statustext()]

    run_scenario(scenario)
    assert rec["hold_after_s"] <= 1.1
    assert any("offboard signal lost" in t for t in rec["texts"]), rec["texts"]
    assert any("landing" in t.lower() for t in rec["texts"]), rec["texts"]


def test_square_mission_every_item_reached_then_return():
    """A five-item square mission and the return; on every step the core's views (streams,
    mission) agree with its snapshot."""
    from quadsil.autopilot.flight.core_api import MissionItem
    from quadsil.bridge.frames import ned_to_enu

    rec: dict = {}

    def item(seq, cmd, lat=0.0, lon=0.0, alt=0.0, p2=0.0, frame=6):
        return MissionItem(seq, frame, cmd, int(seq == 0), 1, 0.0, p2, 0.0, math.nan,
                           int(round(lat * 1e7)), int(round(lon * 1e7)), alt)  # fmt: skip

    def scenario(ap):
        c = ap.core
        yield from until(ap, lambda: c.est.local_valid and c.home.valid, 30, "position valid")
        o = c.est.origin
        items = [item(0, 22, alt=5.0)]
        for k, (n, e) in enumerate(((8.0, 0.0), (8.0, 8.0), (0.0, 8.0), (0.0, 0.0)), start=1):
            lat, lon, _ = o.geodetic_from_enu(ned_to_enu((n, e, 0.0)))
            items.append(item(k, 16, lat, lon, 5.0, p2=1.0))
        items.append(item(5, 20, frame=2))
        c.set_mission(items)
        assert c.mission_start(-1)[0] == ACCEPTED  # arms and starts
        assert c.commander.armed and c.commander.mode == Px4Mode.AUTO_MISSION
        corners = []
        last = [-1]

        def watch():
            if c.nav.reached and c.nav.reached[-1] != last[0]:
                last[0] = c.nav.reached[-1]
                corners.append((last[0], c.est.pos_ned, c.est.yaw))

        yield from until(ap, lambda: watch() or not c.commander.armed, 120, "mission end")
        rec["reached"] = list(c.nav.reached)
        rec["corners"] = corners
        rec["final"] = c.est.pos_ned
        rec["pop"] = c.pop_mission_reached()

    run_scenario(_checking_views(scenario),
                 params={"RTL_RETURN_ALT": 5.0, "RTL_DESCEND_ALT": 5.0})  # fmt: skip
    assert rec["reached"] == [0, 1, 2, 3, 4, 5]
    assert rec["pop"] == [0, 1, 2, 3, 4, 5]
    expect = {1: (8, 0), 2: (8, 8), 3: (0, 8), 4: (0, 0)}
    heading = {1: 0.0, 2: math.pi / 2, 3: math.pi, 4: -math.pi / 2}  # towards each corner
    for seq, pos, yaw in rec["corners"]:
        if seq in expect:
            assert math.dist(pos[:2], expect[seq]) < 1.5, (seq, pos)
            # the heading when the acceptance radius is entered, still turning towards the
            # leg (MPC_YAWRAUTO_MAX): 0.30 rad at corner 4 with the ideal state (--estimator
            # truth), so the bound leaves 0.05 rad for the estimate
            assert abs(math.remainder(yaw - heading[seq], 2 * math.pi)) < 0.35, (seq, yaw)
    assert math.hypot(*rec["final"][:2]) < 1.0  # returned home and landed


def test_rfbl_inner_loop_takes_off_and_holds():
    rec = {"alt": [], "tilt": []}

    def scenario(ap):
        c = ap.core
        assert c.rfbl is not None
        yield from _takeoff(ap)
        yield from during(ap, 3.0)

        def sample():
            rec["alt"].append(truth_alt_above_home(ap))
            rec["tilt"].append(math.degrees(math.hypot(c.est.roll, c.est.pitch)))

        yield from during(ap, 10.0, sample)

    run_scenario(scenario, attitude_controller="rfbl")
    assert min(rec["alt"]) > 2.2 and max(rec["alt"]) < 2.8, (min(rec["alt"]), max(rec["alt"]))
    assert max(rec["tilt"]) < 3.0


def test_low_battery_returns_and_lands():
    rec: dict = {}

    def scenario(ap):
        c = ap.core
        yield from _takeoff(ap)
        assert c.reposition(math.nan, math.nan, c.est.alt_amsl_m)[0] == ACCEPTED
        c.nav.target = (c.home.pos_ned[0] + 4.0, c.home.pos_ned[1], c.nav.target[2])
        yield from until(ap, lambda: c.commander.mode == Px4Mode.AUTO_RTL, 40, "battery RTL")
        rec["soc"] = c.battery.soc
        rec["dist"] = math.dist(c.est.pos_ned[:2], c.home.pos_ned[:2])
        yield from until(ap, lambda: not c.commander.armed, 40, "landed at home")
        rec["final"] = math.dist(c.est.pos_ned[:2], c.home.pos_ned[:2])
        rec["texts"] = [t for _, t in c.pop_statustext()]

    # drains to 6 %: below BAT_CRIT_THR (7 %), above BAT_EMERGEN_THR (5 %, which lands)
    params = {"SIM_BAT_DRAIN": 30.0, "SIM_BAT_MIN_PCT": 6.0, "COM_LOW_BAT_ACT": 3,
              "RTL_RETURN_ALT": 3.0, "RTL_DESCEND_ALT": 3.0}  # fmt: skip
    run_scenario(scenario, params=params)
    assert rec["soc"] < 0.07 and rec["dist"] > 3.0
    assert rec["final"] < 1.0
    assert any("Low battery" in t for t in rec["texts"]), rec["texts"]
    assert any("battery critical, returning" in t for t in rec["texts"]), rec["texts"]


def test_simulator_restart_starts_over():
    """The vehicle process dies mid-flight and a new one starts on the same port: the
    autopilot reconnects, sees the clock go back, and starts over (disarmed, new estimate)."""
    import threading
    import time

    from autopilot_harness import free_instance, start_vehicle, stop_process

    from quadsil.autopilot.process import Autopilot

    def wait(cond, timeout_s: float) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not cond():
            time.sleep(0.01)
        return bool(cond())

    i = free_instance()
    veh = start_vehicle(i)
    port = veh.hil_port
    ap = Autopilot(i, endpoint=False, hil_port=port)
    th = threading.Thread(target=ap.run, daemon=True)
    th.start()
    try:
        c = ap.core
        assert wait(lambda: c.est.local_valid and c.home.valid, 60)
        assert c.arm(True, False)[0] == ACCEPTED and c.takeoff(None)[0] == ACCEPTED
        assert wait(lambda: c.commander.mode == Px4Mode.AUTO_LOITER and not c.commander.landed, 60)
        stop_process(veh)
        veh = start_vehicle(i, seed=5, port=port)  # the port just freed, for this autopilot
        assert wait(lambda: c.time_usec < 5_000_000 and c.sensor_count > 0, 30)
        assert not c.commander.armed and not c.home.valid
        assert wait(lambda: c.est.local_valid and c.home.valid, 60)
        assert c.arm(True, False)[0] == ACCEPTED and c.takeoff(None)[0] == ACCEPTED
        assert wait(lambda: c.commander.mode == Px4Mode.AUTO_LOITER and not c.commander.landed, 60)
        assert any("restarted" in t for _, t in c.pop_statustext())
    finally:
        ap.stop()
        th.join(10)
        stop_process(veh)
    assert not th.is_alive()
