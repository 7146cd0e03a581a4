"""``quadsil autopilot --wait-for-client`` (set by ``quadsil fly``): the simulation's clock does
not start before a client is heard on the API link, so a node slow to start (a first run's
compiles) cannot let the vehicle and the autopilot fly past the mission's planned start.

The real vehicle process in lockstep and the real autopilot loop; the test is the API link's
client over a real UDP socket on loopback."""

from __future__ import annotations

import socket
import threading
import time

import pytest
from autopilot_harness import free_instance, start_vehicle, stop_process
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.process import Autopilot
from quadsil.model.port_layout import api_local_port, api_remote_port

pytestmark = [pytest.mark.e2e]
M = mavlink2


def _heartbeats(sock: socket.socket, n: int, timeout_s: float) -> list:
    """The first ``n`` HEARTBEATs the autopilot sends to ``sock`` (bounded by ``timeout_s``)."""
    parser = M.MAVLink(None, 255, 190)
    parser.robust_parsing = True
    seen: list = []
    deadline = time.monotonic() + timeout_s
    while len(seen) < n and time.monotonic() < deadline:
        sock.settimeout(max(0.01, deadline - time.monotonic()))
        try:
            data = sock.recv(65535)
        except TimeoutError:
            break
        seen += [m for m in (parser.parse_buffer(data) or []) if m.get_type() == "HEARTBEAT"]
    return seen


def test_the_clock_starts_only_once_the_api_client_is_heard():
    instance = free_instance()
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", api_remote_port(instance)))
    vehicle = start_vehicle(instance)
    ap = Autopilot(instance=instance, hil_port=vehicle.hil_port, offboard_lockstep=True,
                   wait_for_client=True)  # fmt: skip
    runner = threading.Thread(target=ap.run, name="autopilot", daemon=True)
    runner.start()
    try:
        # heartbeats come every 0.1 s of wall time while it waits: twenty (two seconds), and
        # still no step
        assert len(_heartbeats(client, 20, 10.0)) == 20
        assert ap.steps == 0 and not ap.hil.connected and ap.core.time_usec == 0
        hb = M.MAVLink(None, 255, 190).heartbeat_encode(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                        0, 0, M.MAV_STATE_ACTIVE)  # fmt: skip
        client.sendto(hb.pack(M.MAVLink(None, 255, 190)), ("127.0.0.1", api_local_port(instance)))
        deadline = time.monotonic() + 30.0
        while ap.steps < 250 and time.monotonic() < deadline and runner.is_alive():
            time.sleep(0.05)
        assert ap.steps >= 250, (ap.steps, ap.hil.connected)  # one simulated second flown
    finally:
        ap.stop()
        runner.join(10)
        stop_process(vehicle)
        client.close()
    assert not runner.is_alive()
