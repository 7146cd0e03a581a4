"""The Zenoh mission service follows the vehicle's truth: a crash fails the flight and later
starts are refused as "vehicle not ready" (the offboard node itself only sees the estimate)."""

from __future__ import annotations

import pytest
from zenoh_harness import wait_until

from quadsil.bridge.offboard.offboard_node import NodeConfig
from quadsil.bridge.zenoh import telemetry_schema as ts
from quadsil.bridge.zenoh.offboard import OffboardMissionService
from quadsil.bridge.zenoh.session import (
    free_tcp_port,
    loopback_endpoint,
    open_session,
)


def _truth(t: float, contact: str, reason: str | None) -> bytes:
    truth = ts.Truth(pos_enu_m=(0.0, 0.0, 0.1), vel_enu_m_s=(0.0, 0.0, 0.0),
                     acc_enu_m_s2=(0.0, 0.0, 0.0), q_enu_flu=(1.0, 0.0, 0.0, 0.0),
                     euler_rad=(0.0, 0.0, 0.0), rate_flu_rad_s=(0.0, 0.0, 0.0),
                     contact=contact, crash_reason=reason)  # fmt: skip
    return ts.encode(ts.to_message(t, truth))


def test_crash_in_truth_refuses_new_missions():
    session = open_session(listen=[loopback_endpoint(free_tcp_port())])
    # instance 9's API port is not bound: hold_port False, no flight is started here
    svc = OffboardMissionService(NodeConfig(instance=9), None, hold_port=False)
    try:
        svc.watch_truth(session, "v9")
        key = ts.topic_key("v9", ts.Topic.TRUTH)
        session.put(key, _truth(1.0, "airborne", None))
        session.put(key, b"not json")  # ignored, not a crash
        session.put(key, _truth(2.5, "crashed", "hard_impact"))
        wait_until(lambda: svc._crashed is not None, 5.0, "the crash seen")
        assert svc._crashed == "the vehicle crashed (hard_impact at t = 2.500 s)"
        with pytest.raises(ValueError, match="vehicle not ready: the vehicle crashed"):
            svc.start("circle", {})
        assert svc.status()["state"] == "idle"  # the refused start changed nothing
    finally:
        svc.close()
        session.close()
