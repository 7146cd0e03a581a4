"""TelemetryPublisher: per-topic rates on simulated time, seen by another process."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest
from zenoh_harness import started, subscriber_cmd, wait_until

from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.session import (
    free_tcp_port,
    loopback_endpoint,
    open_session,
)
from quadsil.bridge.zenoh.telemetry import (
    RateLimiter,
    TelemetryPublisher,
    parse_rates,
)

RATES = {
    ts.Topic.TRUTH: 100.0,
    ts.Topic.STATE: 50.0,
    ts.Topic.STATUS: 10.0,
    ts.Topic.REFERENCE: 25.0,
    ts.Topic.SETPOINT: 50.0,
    ts.Topic.TRACKING: 30.0,
    ts.Topic.ACTUATORS: 20.0,
}
STEP_S = 0.004  # 250 Hz, the HIL step
DURATION_S = 10.0


def _payloads(k: int) -> dict:
    x = 0.01 * k
    v3 = (x, -x, 1.0)
    return {
        ts.Topic.TRUTH: ts.Truth(v3, v3, v3, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, x), v3),
        ts.Topic.STATE: ts.State(v3, v3, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, x), v3),
        ts.Topic.STATUS: ts.Status(True, "OFFBOARD", "in_air", False, 12.1, 3.0, 0.9),
        ts.Topic.REFERENCE: ts.ReferencePoint(v3, v3, v3, 0.0, mission="circle"),
        ts.Topic.SETPOINT: ts.Setpoint("offboard", (1.0, 0.0, 0.0, 0.0), 0.5),
        ts.Topic.TRACKING: ts.Tracking(v3, v3, 0.0, d=(0.1, 0.0), d_hat=(0.09, 0.01)),
        ts.Topic.ACTUATORS: ts.Actuators((0.5, 0.5, 0.5, 0.5), True),
    }


@pytest.mark.parametrize("hz", [100.0, 50.0, 30.0, 7.0])
def test_rate_limiter_counts_on_simulated_time(hz):
    lim = RateLimiter(hz)
    n = sum(lim.take(k * STEP_S) for k in range(1, int(100.0 / STEP_S) + 1))
    assert n == pytest.approx(100.0 * hz, abs=1)


def test_rate_limiter_restarts_on_pause_and_time_going_back():
    lim = RateLimiter(10.0)
    assert lim.take(1.0) and not lim.take(1.05) and lim.take(1.1)
    assert lim.take(5.0) and not lim.take(5.05)  # pause: schedule restarts at 5.0
    assert lim.take(0.5) and not lim.take(0.55)  # simulator restarted


def test_bad_rates_are_refused():
    for bad in ({"nope": 1}, {"truth": -1.0}, {"truth": math.nan}, {"events": 5.0}):
        with pytest.raises(ValueError):
            parse_rates(bad)
    assert parse_rates({"truth": 0})[ts.Topic.TRUTH] == 0.0


def test_to_message_is_strict_json_with_schema_and_units():
    msg = ts.to_message(1.5, ts.Tracking((1.0, math.nan, 0.0), d=np.array([0.1, 0.2])))
    assert msg["schema"] == ts.SCHEMA_VERSION == "quadsil.telemetry/1"
    assert msg["t"] == 1.5 and msg["pos_err_enu_m"] == [1.0, None, 0.0]
    assert msg["d"] == [0.1, 0.2] and "d_hat" not in msg  # unknown fields are left out
    assert ts.decode(ts.encode(msg)) == msg
    with pytest.raises(ts.SchemaError):
        ts.decode(b'{"schema": "quadsil.telemetry/2", "t": 0}')
    with pytest.raises(ts.SchemaError):
        ts.decode(b"not json")
    assert ts.check_schema({"schema": "quadsil.telemetry/1.3", "t": 0})


def test_nobody_listening_costs_no_payload():
    port = free_tcp_port()
    session = open_session(listen=[loopback_endpoint(port)])
    try:
        built = []
        with TelemetryPublisher(session, "v0", RATES) as pub:
            for k in range(1, 500):
                pub.publish(ts.Topic.TRUTH, k * STEP_S, lambda: built.append(1) or {})
            assert built == [] and pub.sent[ts.Topic.TRUTH] == 0
            assert not pub.due(ts.Topic.TRUTH, 10.0)
    finally:
        session.close()


@pytest.mark.e2e
@pytest.mark.solo  # no sample lost: the high-rate topics drop under congestion (by design)
def test_subscriber_in_another_process_sees_every_topic_at_its_rate(tmp_path):
    port = free_tcp_port()
    endpoint = loopback_endpoint(port)
    out = tmp_path / "samples.json"
    session = open_session(listen=[endpoint])
    try:
        pub = TelemetryPublisher(session, "v0", RATES)
        with started(subscriber_cmd(endpoint, "quadsil/v0/**", out)) as proc:
            wait_until(
                lambda: all(pub.listened(topic) for topic in ts.Topic) or proc.poll() is not None,
                30.0,
                "the subscriber process",
            )
            assert proc.poll() is None
            n_steps = int(round(DURATION_S / STEP_S))
            wall0 = time.monotonic()
            for k in range(1, n_steps + 1):
                t = k * STEP_S
                payloads = None
                for topic in RATES:
                    if pub.due(topic, t):
                        payloads = payloads or _payloads(k)
                        pub.publish(topic, t, payloads[topic])
                    else:
                        pub.publish(topic, t, dict)  # consumes nothing, advances the clock
                if k % 500 == 0:
                    pub.event(t, "tick", f"step {k}")
                # 10x real time: fast, and well within what one loopback link carries
                lag = wall0 + t / 10.0 - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
            pub.event(n_steps * STEP_S, "end")
            proc.wait(30.0)
            assert proc.returncode == 0
        pub.close()
    finally:
        session.close()
    samples = json.loads(out.read_text())["samples"]
    by_key: dict[str, list[float]] = {}
    for key, t, schema in samples:
        assert schema == ts.SCHEMA_VERSION
        by_key.setdefault(key, []).append(t)
    assert set(by_key) == {ts.topic_key("v0", topic) for topic in ts.Topic}
    for topic, hz in RATES.items():
        times = np.array(by_key[ts.topic_key("v0", topic)])
        assert len(times) == pub.sent[topic], f"{topic.value}: lost samples"
        assert np.all(np.diff(times) > 0), f"{topic.value}: time not increasing"
        rate = (len(times) - 1) / (times[-1] - times[0])
        assert rate == pytest.approx(hz, rel=0.05), f"{topic.value}: {rate:.2f} Hz"
        assert np.diff(times).max() <= 1.0 / hz + STEP_S + 1e-9, f"{topic.value}: gap"
        assert times[0] <= 1.0 / hz + STEP_S and times[-1] >= DURATION_S - 1.0 / hz - STEP_S
    events = by_key[ts.topic_key("v0", ts.Topic.EVENTS)]
    assert len(events) == n_steps // 500 + 1


def test_builders_convert_ned_frd_to_enu_flu():
    from types import SimpleNamespace

    from quadsil.bridge.mavlink.px4_enums import LandedState

    snap = SimpleNamespace(
        q_ned_frd=(1.0, 0.0, 0.0, 0.0),  # level, nose north
        pos_ned_m=(1.0, 2.0, -3.0),
        vel_ned_m_s=(0.5, -0.5, 1.0),
        rate_frd_rad_s=(0.1, 0.2, 0.3),
        lat_deg=47.0, lon_deg=8.0, alt_amsl_m=500.0, alt_rel_m=3.0,
        local_position_valid=True, global_position_valid=True,
        armed=True, custom_mode=6 << 16, landed_state=LandedState.IN_AIR, failsafe=False,
        battery_voltage_v=12.0, battery_current_a=5.0, battery_remaining_pct=80,
        system_status=4, prearm_ok=True, sensors_healthy=True, gps_fix_type=3,
        gps_satellites=10, mission_seq=0, mission_count=0,
    )  # fmt: skip
    st = ts.state_from_snapshot(snap)
    np.testing.assert_allclose(st.pos_enu_m, (2.0, 1.0, 3.0))
    np.testing.assert_allclose(st.vel_enu_m_s, (-0.5, 0.5, -1.0))
    np.testing.assert_allclose(st.rate_flu_rad_s, (0.1, -0.2, -0.3))
    np.testing.assert_allclose(st.euler_rad, (0.0, 0.0, math.pi / 2), atol=1e-12)
    status = ts.to_message(1.0, ts.status_from_snapshot(snap))
    assert status["mode"] == "OFFBOARD" and status["battery_remaining"] == 0.8
    assert status["landed_state"] == "in_air"


def test_offboard_state_from_the_paper_state():
    from types import SimpleNamespace

    from quadsil.bridge import frames
    from quadsil.bridge.zenoh.telemetry_schema import state_from_sample
    from quadsil.model import paper_model as pm

    x = np.zeros(pm.N_STATE)
    x[[pm.S_X, pm.S_Y, pm.S_Z]] = (1.0, 2.0, 3.0)
    x[[pm.S_PHI, pm.S_THETA, pm.S_PSI]] = (0.1, -0.2, 0.3)
    x[[pm.S_PHID, pm.S_THETAD, pm.S_PSID]] = (0.4, 0.5, 0.6)
    q = frames.quat_from_euler_zyx(0.1, -0.2, 0.3)
    st = state_from_sample(SimpleNamespace(x12=x, q_enu_flu=tuple(q)))
    np.testing.assert_allclose(st.pos_enu_m, (1.0, 2.0, 3.0))
    back = frames.euler_rates_zyx(0.1, -0.2, st.rate_flu_rad_s)
    np.testing.assert_allclose(back, (0.4, 0.5, 0.6), atol=1e-12)


#: A subscriber process that reads one sample per 50 ms (a script stuck in its callback).
SLOW_SUBSCRIBER = """
import sys, time, threading, signal
from quadsil.bridge.zenoh.session import SessionMode, open_session
s = open_session(mode=SessionMode.CLIENT, connect=[sys.argv[1]])
done = threading.Event()
signal.signal(signal.SIGTERM, lambda *_: done.set())
sub = s.declare_subscriber("quadsil/**", lambda _sample: time.sleep(0.05))
print("ready", flush=True)
done.wait(60)
sub.undeclare()
s.close()
"""


N_SLOW = 20_000


def test_a_slow_subscriber_never_slows_the_publishing_loop():
    """The step loop only hands messages over: with a subscriber that reads 20 messages a
    second, 40000 samples of truth (a DROP topic) and status (BLOCK) are published
    in about the time they take to build (zenoh's congestion waits, 1 ms per DROP put and up
    to 5 s per BLOCK put, happen in the sender thread), and what did not fit is counted."""
    import subprocess
    import sys

    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    try:
        pub = TelemetryPublisher(session, "v0", {"truth": 250.0, "status": 250.0})
        cmd = [sys.executable, "-c", SLOW_SUBSCRIBER, endpoint]
        with started(cmd, stdout=subprocess.PIPE, text=True) as proc:
            assert proc.stdout.readline().strip() == "ready"
            wait_until(lambda: pub.listened(ts.Topic.TRUTH) and pub.listened(ts.Topic.STATUS),
                       30.0, "the slow subscriber")  # fmt: skip
            payloads = _payloads(1)
            wall0 = time.monotonic()
            for k in range(1, N_SLOW + 1):
                t = k * STEP_S
                pub.publish(ts.Topic.TRUTH, t, payloads[ts.Topic.TRUTH])
                pub.publish(ts.Topic.STATUS, t, payloads[ts.Topic.STATUS])
            wall = time.monotonic() - wall0
            sent, dropped = sum(pub.sent.values()), pub.dropped
            proc.kill()  # by pid; a session closing with a backlog takes seconds
            proc.wait(10)
            pub.close()
    finally:
        session.close()
    print(f"{2 * N_SLOW} samples published in {wall:.2f} s: {sent} handed over, {dropped} dropped")
    assert sent + dropped == 2 * N_SLOW
    assert dropped > 0  # the subscriber cannot have taken them all
    # building and handing over took 1 s here; putting them from this loop took 6 s
    # (zenoh's congestion waits)
    assert wall < 4.0
