"""Zenoh telemetry from the real commands.

* ``quadsil fly circle`` (vehicle, embedded autopilot and offboard node as the command starts
  them) publishes every topic of ``quadsil/v<i>/**``; a subscriber in the test process (not
  the publishers') receives each at its configured rate (+-5 %), with strictly increasing
  simulated time and no gaps (on a high-rate topic, sent with congestion control DROP, each
  gap whole periods of its schedule and at most 1 % of its samples lost), and the events of
  the flight.
* ``quadsil up --vehicles 4 --missions zenoh`` and one script
  (missions/scripts/zenoh_circles.py) flying four circles concurrently, one autopilot killed
  mid-mission: three complete, the script's line for the fourth says failed and why.
* A mission with a start time flown by ``quadsil up --speed 5`` on a quiet machine and by
  ``quadsil up --speed 200`` with both cores kept busy: the same tracking indices, bit for bit
  (the autopilot waits for the mission service's answer to every state sample), and each
  status reports the factor asked for and the (lower) one achieved. The quiet run is flown
  through a Zenoh router over mutual TLS by an operator's certificate, after an observer's
  start, stop and reference were refused there and left the vehicle idle, disarmed and down.

Both join a peer session of the test listening on a free loopback port
(``--zenoh-connect``), so that no other Zenoh mesh on the machine (7447) is involved.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading

import numpy as np
import pytest
from autopilot_harness import free_instance, process_argv
from load_harness import busy_cores
from tls_harness import HAVE_OPENSSL, answers, tls_router
from up_harness import instances_free, running_up, wait_mission_server_idle
from zenoh_harness import started, wait_until

from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.session import (
    free_tcp_port,
    loopback_endpoint,
    open_session,
)

pytestmark = [pytest.mark.e2e]

#: Mission seconds: 250 samples of each 50 Hz mission topic, enough for a +-5 % rate check
#: (one sample too few or too many is 0.4 %; one gap fails the gap check).
MISSION_S = 5.0
#: One simulation step (250 Hz): the jitter the rate limiter allows (docs/telemetry.md).
STEP_S = 0.004
#: The topics of the mission only (the offboard node publishes them while it flies it).
MISSION_TOPICS = {ts.Topic.REFERENCE, ts.Topic.SETPOINT, ts.Topic.TRACKING}


class Recorder:
    """A subscriber on ``key`` in the test's own session: (key, payload bytes) as they come
    (decoded afterwards, so the callback keeps up at any speed)."""

    def __init__(self, session, key: str) -> None:
        self.raw: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on)

    def _on(self, sample) -> None:
        item = (str(sample.key_expr), sample.payload.to_bytes())
        with self._lock:
            self.raw.append(item)

    def close(self) -> dict[str, list[dict]]:
        self._sub.undeclare()
        by_topic: dict[str, list[dict]] = {}
        with self._lock:
            for key, payload in self.raw:
                by_topic.setdefault(key.split("/", 2)[2], []).append(json.loads(payload))
        return by_topic


#: ``--telemetry-rate`` for the vehicle's truth, the autopilot's status, the node's tracking.
RATE_OVERRIDES = {"truth": 125.0, "status": 5.0, "tracking": 25.0}


def _fly(tmp_path, instance: int, endpoint: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "quadsil", "fly", "circle", "--duration", f"{MISSION_S:g}",
           "--speed", "max", "--instance", str(instance), "--no-plot",
           "--out", str(tmp_path / f"run-{instance}"), "--json", str(tmp_path / "fly.json"),
           "--zenoh-connect", endpoint]  # fmt: skip
    for topic, hz in RATE_OVERRIDES.items():  # one topic of each publishing process
        cmd += ["--telemetry-rate", f"{topic}={hz:g}"]
    with started(cmd, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                 stderr=subprocess.PIPE, text=True) as p:  # fmt: skip
        out, err = p.communicate(timeout=180)
    return subprocess.CompletedProcess(cmd, p.returncode, out, err)


def test_fly_circle_publishes_every_topic_at_its_rate(tmp_path):
    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    try:
        for attempt in range(2):
            instance = free_instance(6 + attempt)
            name = ts.vehicle_name(instance)
            rec = Recorder(session, f"quadsil/{name}/**")
            try:
                proc = _fly(tmp_path, instance, endpoint)
            finally:
                got = rec.close()
            # another run on the machine may take a port between the check and the bind
            said = proc.stderr + proc.stdout
            if proc.returncode == 0 or not ("in use" in said or "process exited" in said):
                break
    finally:
        session.close()
    assert proc.returncode == 0, f"{proc.stdout}\n{proc.stderr}"
    summary = json.loads((tmp_path / "fly.json").read_text())
    assert summary["status"] == "completed" and summary["sim_s"] == pytest.approx(MISSION_S)
    rates = {t.value: hz for t, hz in ts.DEFAULT_RATES_HZ.items()} | RATE_OVERRIDES
    assert set(got) == {*rates, "events"}, sorted(got)
    for topic, hz in rates.items():
        msgs = got[topic]
        for m in msgs:
            ts.check_schema(m)
        t = np.array([m["t"] for m in msgs])
        dt = np.diff(t)
        rate = (len(t) - 1) / (t[-1] - t[0])
        print(f"{topic}: {len(t)} messages over {t[-1] - t[0]:.2f} s simulated, {rate:.3f} Hz "
              f"(configured {hz:g}), gaps {dt.min() * 1e3:.1f}..{dt.max() * 1e3:.1f} ms")
        assert np.all(dt > 0), f"{topic}: simulated time not strictly increasing"
        if ts.Topic(topic) in ts.HIGH_RATE_TOPICS:
            # congestion control DROP: a link congested for a moment (a loaded machine) loses
            # samples by design (docs/telemetry.md); those that come are on the schedule, and
            # few are lost
            periods = np.rint(dt * hz)
            assert np.all(periods >= 1) and np.all(np.abs(dt - periods / hz) <= STEP_S + 1e-6), \
                f"{topic}: off schedule"
            lost = int(np.sum(periods - 1))
            assert lost <= max(2, 0.01 * len(t)), f"{topic}: {lost} samples lost"
        else:
            assert dt.max() <= 1.0 / hz + STEP_S + 1e-6, f"{topic}: a gap of {dt.max():.3f} s"
        assert rate == pytest.approx(hz, rel=0.05), f"{topic}: {rate:.2f} Hz, want {hz:g}"
        if ts.Topic(topic) in MISSION_TOPICS:  # the whole mission, 5 s
            assert t[-1] - t[0] >= MISSION_S - 2.0 / hz, topic
        else:  # the whole flight: 15 s of preflight, the mission, the landing
            assert t[-1] - t[0] >= 15.0 + MISSION_S, topic
    # the payloads are the run's: tracking carries d (the paper's disturbance) and d_hat
    track = got["tracking"][-1]
    assert len(track["d"]) == len(track["d_hat"]) == len(track["channels"]) == 6
    assert np.all(np.isfinite(track["d_hat"]))
    assert got["reference"][-1]["mission"] == "circle"
    assert got["setpoint"][-1]["source"] == "offboard"
    assert got["truth"][-1]["contact"] == "landed"
    events = [(e["kind"], e.get("text", "")) for e in got["events"]]
    for want in (("mode", "OFFBOARD"), ("armed", ""), ("mission", "circle running"),
                 ("disarmed", ""), ("mission", "circle completed")):  # fmt: skip
        assert want in events, events
    te = [e["t"] for e in got["events"]]
    assert te == sorted(te)


N_UP = 4
UP_MISSION_S = 4.0
#: At most 5x: in lockstep with the mission service the machine sets the pace (8 processes and
#: 4 offboard nodes on 2 cores), the flights are the same at any speed.
UP_SPEED = 5.0


def _autopilot_of(children, instance: int):
    """The ``quadsil autopilot --instance <instance>`` child of ``quadsil up``."""
    for c in children:
        cmd = process_argv(c)
        if "autopilot" in cmd and cmd[cmd.index("--instance") + 1] == str(instance):
            return c
    raise AssertionError(f"no autopilot process for instance {instance}")


def test_up_four_vehicles_one_script_one_autopilot_killed(tmp_path):
    """Four circles at once; the autopilot of the last vehicle is killed mid-mission: the
    script's line for it says failed and why, the other three complete, up stays up."""
    from quadsil.bridge.zenoh.client import MissionError, Vehicle
    from quadsil.missions.scripts import zenoh_circles

    # other runs on the machine come and go: wait (bounded) for 4 instances in a row to be free
    wait_until(lambda: any(instances_free(i, N_UP) for i in range(10 - N_UP + 1)), 120.0,
               f"{N_UP} free vehicle instances in a row", period_s=0.5)  # fmt: skip
    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    outcomes: list = []
    try:
        extra = ("--missions", "zenoh", "--zenoh-connect", endpoint)
        with running_up(tmp_path, N_UP, UP_SPEED, extra=extra) as (first, proc, children):
            names = [ts.vehicle_name(i) for i in range(first, first + N_UP)]
            for name in names:  # up's mission servers load their controllers first
                wait_mission_server_idle(session, name, proc)
            flying = threading.Thread(target=lambda: outcomes.extend(zenoh_circles.run_all(
                connect=endpoint, duration_s=UP_MISSION_S, names=names)))  # fmt: skip
            flying.start()
            with Vehicle(names[-1], session=session) as victim:
                wait_until(lambda: victim.status()["state"] == "running", 120.0,
                           f"{names[-1]}'s mission running", period_s=0.1)  # fmt: skip
            _autopilot_of(children, first + N_UP - 1).kill()
            flying.join(180.0)
            assert not flying.is_alive(), "the script did not end"
            assert proc.poll() is None, "quadsil up stopped with one vehicle down"
    finally:
        session.close()
    lines = [zenoh_circles.outcome_line(n, o) for n, o in zip(names, outcomes)]
    print("\n".join(lines))
    for name, outcome, line in zip(names[:-1], outcomes, lines):
        assert isinstance(outcome, dict), line
        assert outcome["state"] == "completed" and outcome["mission"] == "circle", outcome
        assert outcome["mission_t"] >= UP_MISSION_S - 0.01
        assert line.startswith(f"{name}: completed at t = ") and "IAE x " in line, line
    assert isinstance(outcomes[-1], MissionError), outcomes[-1]
    assert lines[-1].startswith(f"{names[-1]}: failed: ") and "\n" not in lines[-1], lines[-1]
    assert outcomes[-1].status is not None and outcomes[-1].status["state"] == "failed"


#: Vehicle time of the mission's t = 0 in the repeat test: later than the mission server is
#: idle at either speed (boot at 1x, then the server loads its controller).
REPEAT_START_AT_S = 40.0
#: A factor one vehicle in lockstep does not reach on 2 busy cores (about 8x on idle ones).
UNHOLDABLE_SPEED = 200.0


def _fly_started_at(tmp_path, session, endpoint: str, speed: float | str,
                    through_tls: bool = False) -> dict:
    """One ``quadsil up`` vehicle flies the circle from REPEAT_START_AT_S; ``through_tls``:
    its client comes in over a TLS router (tests/tls_harness.py) as another host's operator
    would, after an observer's commands were refused and changed nothing."""
    from quadsil.bridge.zenoh.client import Vehicle

    tmp_path.mkdir()
    extra = ("--missions", "zenoh", "--zenoh-connect", endpoint)
    with running_up(tmp_path, 1, speed, extra=extra) as (first, proc, _children):
        name = ts.vehicle_name(first)
        wait_mission_server_idle(session, name, proc)
        if not through_tls:
            with Vehicle(name, session=session) as v:
                return v.fly("circle", duration_s=UP_MISSION_S, start_at_s=REPEAT_START_AT_S)
        with tls_router(tmp_path / "pki", endpoint) as (tls, clients):
            _observer_changes_nothing(name, tls, clients["observer"])
            with Vehicle(name, tls, security=clients["operator"]) as v:
                return v.fly("circle", duration_s=UP_MISSION_S, start_at_s=REPEAT_START_AT_S)


def _observer_changes_nothing(name: str, tls: str, observer) -> None:
    """An observer gets telemetry and status; its start, stop and reference are refused at
    the router, and the vehicle stays idle, disarmed, in the same mode and on the ground."""
    from quadsil.bridge.zenoh.client import NoServerError, Vehicle

    with Vehicle(name, tls, security=observer, timeout_s=3.0) as obs:
        wait_until(lambda: answers(obs), 20.0, "the mission service through the TLS router",
                   period_s=0.2)  # the router finds up's sessions by gossip
        assert obs.status()["state"] == "idle"
        mode = next(obs.telemetry(ts.Topic.STATUS, timeout_s=10.0, limit=1))["mode"]
        for request in (lambda: obs.start("circle", start_at_s=REPEAT_START_AT_S), obs.stop):
            with pytest.raises(NoServerError, match="access control"):
                request()
        obs.send_reference({"t": 1.0, "pos_enu_m": [0.0, 0.0, 5.0]})
        status = next(obs.telemetry(ts.Topic.STATUS, timeout_s=10.0, limit=1))
        truth = next(obs.telemetry(ts.Topic.TRUTH, timeout_s=10.0, limit=1))
        assert not status["armed"] and status["landed_state"] == "on_ground", status
        assert status["mode"] == mode, (status, mode)
        assert abs(truth["pos_enu_m"][2]) < 0.05, truth
        assert obs.status()["state"] == "idle"


def test_up_missions_repeat_at_any_speed_and_load(tmp_path):
    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    try:
        # the quiet run's client comes in over TLS, as an operator on another host would
        quiet = _fly_started_at(tmp_path / "quiet", session, endpoint, 5.0, HAVE_OPENSSL)
        with busy_cores(2):  # asked for more than a busy machine can hold
            busy = _fly_started_at(tmp_path / "busy", session, endpoint, UNHOLDABLE_SPEED)
    finally:
        session.close()
    for final in (quiet, busy):
        print(f"{final['state']} at t = {final['t']:.3f} s: {final['indices']}")
        assert final["state"] == "completed", final
    assert busy["indices"] == quiet["indices"]
    # at most the factor asked for; slower where the machine cannot hold it, and said so
    assert quiet["speed"] == 5.0 and 0.0 < quiet["real_time_factor"] <= 5.0 * 1.15, quiet
    assert busy["speed"] == UNHOLDABLE_SPEED, busy
    assert 0.0 < busy["real_time_factor"] < UNHOLDABLE_SPEED / 2, busy
    assert busy["mission_t"] == quiet["mission_t"] == pytest.approx(UP_MISSION_S)
    # ("t" is when the status was asked for, not part of the flight)
    assert min(busy["t"], quiet["t"]) >= REPEAT_START_AT_S + UP_MISSION_S
