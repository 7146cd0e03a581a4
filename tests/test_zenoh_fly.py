"""End to end over Zenoh: vehicle, embedded autopilot and offboard node (real processes,
lockstep on loopback) with telemetry; missions flown only through the mission queryable, by
the example scripts; bad requests change nothing; a custom trajectory through reference/in.
(Every topic at its rate during the real ``quadsil fly``, and ``quadsil up --vehicles 4``
with four circles at once: tests/test_zenoh_fly_command.py.)"""

from __future__ import annotations

import json

import numpy as np
import pytest
from autopilot_harness import free_instance
from zenoh_sil_harness import PortTakenError, sil_processes

from quadsil.bridge.zenoh.client import (
    MissionError,
    Vehicle,
)
from quadsil.bridge.zenoh.session import (
    free_tcp_port,
    loopback_endpoint,
    open_session,
)

pytestmark = [pytest.mark.e2e, pytest.mark.slow]

MISSION_S = 4.0


@pytest.fixture(scope="module")
def sil(tmp_path_factory):
    """(endpoint, session, vehicle name, instance) with the three SIL processes up."""
    endpoint = loopback_endpoint(free_tcp_port())
    params = tmp_path_factory.mktemp("params")
    session = open_session(listen=[endpoint])
    try:
        for attempt in range(3):
            instance = free_instance(4 + attempt)
            try:
                with sil_processes(session, endpoint, params, [instance]) as names:
                    yield endpoint, session, names[0], instance
                    return
            except PortTakenError:
                if attempt == 2:
                    raise
    finally:
        session.close()


def test_bad_requests_during_a_flight_change_nothing(sil):
    endpoint, session, name, _ = sil
    with Vehicle(name, session=session) as v:
        st = v.start("eight", duration_s=MISSION_S)
        assert st["state"] in ("starting", "running")
        for bad in (
            lambda: v.start("circle"),  # already running
            lambda: v.start("figure-nine"),
            lambda: v.start("eight", duration_s=-1.0),
            lambda: v.start("eight", wingspan=1),
        ):
            with pytest.raises(MissionError):
                bad()
            now = v.status()
            assert now["mission"] == "eight" and now["state"] in ("starting", "running")
        replies = list(session.get(f"quadsil/{name}/mission/start", payload=b"{oops", timeout=5))
        assert replies and replies[0].err is not None
        final = v.wait(timeout_sim_s=120.0)
        assert final["state"] == "completed" and final["mission"] == "eight"


@pytest.mark.parametrize("mission", ["circle", "step", "eight", "square", "spiral"])
def test_example_scripts_fly_to_completion(sil, mission):
    import importlib

    endpoint, _session, name, _ = sil
    script = importlib.import_module(f"quadsil.missions.scripts.zenoh_{mission}")
    final = script.run(vehicle=name, connect=endpoint, duration_s=MISSION_S)
    assert final["state"] == "completed" and final["mission"] == mission


def test_custom_trajectory_only_through_reference_in(sil, tmp_path):
    from quadsil.missions.scripts import zenoh_external

    endpoint, session, name, _ = sil
    refs, errs = [], []

    def on_ref(s):
        m = json.loads(s.payload.to_bytes())
        refs.append(m)

    def on_track(s):
        m = json.loads(s.payload.to_bytes())
        errs.append((m["t"], float(np.linalg.norm(m["pos_err_enu_m"]))))

    subs = [
        session.declare_subscriber(f"quadsil/{name}/reference", on_ref),
        session.declare_subscriber(f"quadsil/{name}/tracking", on_track),
    ]
    try:
        final = zenoh_external.run(vehicle=name, connect=endpoint, duration_s=10.0)
    finally:
        for s in subs:
            s.undeclare()
    assert final["state"] == "completed" and final["mission"] == "external"
    assert final["mission_t"] >= 10.0 - 0.01
    assert refs and all(m["mission"] == "external" for m in refs)
    # the published reference is the streamed trajectory (not a paper mission)
    late = [m for m in refs if m["t"] - refs[0]["t"] > 4.0]
    assert late
    t0 = final["trajectory_t0"]
    # the client answers telemetry late, more so on a loaded machine: allow up to 1.5 s
    shifts = np.linspace(-1.5, 0.1, 161)
    for m in late[::10]:
        want = [zenoh_external.saddle(m["t"] - t0 + dt)["pos_enu_m"] for dt in shifts]
        d = np.linalg.norm(np.subtract(want, m["pos_enu_m"]), axis=1).min()
        assert d < 0.03, (m["t"], m["pos_enu_m"])
    # and it is flown: 0.023 m max over the last 3 s with the node's default (SIL) gains; the
    # paper's Table 18 gains, the default before, limit-cycled at 1.6-2.2 m
    t_end = errs[-1][0]
    late_err = [e for t, e in errs if t > t_end - 3.0]
    print(f"external: tracking error over the last 3 s max {max(late_err):.3f} m")
    assert max(late_err) < 0.2
