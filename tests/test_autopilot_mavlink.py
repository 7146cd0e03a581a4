"""The autopilot process (``quadsil autopilot``) with the real vehicle, driven by a pymavlink
client on its API link (udp 14540+i): command results in wrong and right states, takeoff,
a NaN setpoint rejected with a STATUSTEXT, landing and auto-disarm. The vehicle runs in
lockstep, the autopilot paced at PACE x real time; the client only reacts to what it
receives."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import time

import pytest
from autopilot_harness import free_instance, start_vehicle, stop_process, wait_line
from endpoint_harness import Client
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.process import port_free
from quadsil.bridge.mavlink.px4_enums import Px4Mode

pytestmark = [pytest.mark.e2e]

ACCEPTED = mavlink2.MAV_RESULT_ACCEPTED
TEMP_REJ = mavlink2.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = mavlink2.MAV_RESULT_DENIED


#: The autopilot holds simulated time to at most this many times real time: the client here
#: reacts on the wall clock (e.g. takeoff must follow arming within COM_DISARM_PRFLT = 10 s
#: of simulated time), so the run must not race ahead of it however loaded the machine is.
PACE = 3.0


@pytest.fixture
def system(tmp_path):
    """A vehicle on a port of its own and ``quadsil autopilot`` on a free instance (UDP ports
    by instance: if another program takes them first, the next free instance is tried)."""
    veh = start_vehicle(free_instance(), seed=2)
    ap = client = None
    try:
        for _attempt in range(5):
            i = free_instance()
            if not port_free(14540 + i, socket.SOCK_DGRAM):
                continue
            ap = subprocess.Popen(
                [sys.executable, "-m", "quadsil", "autopilot", "--instance", str(i),
                 "--params-dir", str(tmp_path), "--hil-port", str(veh.hil_port),
                 "--pace", f"{PACE:g}"],
                stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, text=True,
            )  # fmt: skip
            try:
                wait_line(ap, r"^autopilot \d+: HIL", 60.0, "serving its links")
                client = Client(bind_port=14540 + i)
                break
            except (RuntimeError, OSError):  # its ports were taken meanwhile
                stop_process(ap)
                ap = None
        assert ap is not None and client is not None, "no free instance for the autopilot"
        # Telemetry runs at up to PACE x its rates: give it room, keep only what we wait for.
        client.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 8 << 20)
        yield i, client, ap
    finally:
        if client is not None:
            client.close()
        if ap is not None:
            stop_process(ap)
        stop_process(veh)


def _wait(client: Client, mtype: str, cond=None, timeout: float = 10.0):
    """The next ``mtype`` message (matching ``cond``) received from now on, or None."""
    client.pending.clear()
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        client._read()
        for m in client.pending:
            if m.get_type() == mtype and (cond is None or cond(m)):
                client.pending.clear()
                return m
        client.pending.clear()
    return None


def _command(client: Client, command: int, *params: float, target) -> int | None:
    client.pending.clear()
    client.command_long(command, *params, target=target)
    ack = _wait(client, "COMMAND_ACK", lambda m: m.command == command, timeout=5.0)
    return None if ack is None else ack.result


def _mode_cmd(client: Client, sysid: int, mode: Px4Mode) -> int | None:
    main, sub = (int(mode) >> 16) & 0xFF, (int(mode) >> 24) & 0xFF
    return _command(client, mavlink2.MAV_CMD_DO_SET_MODE, 1, main, sub, target=(sysid, 1))


def test_commands_flight_and_rejected_setpoint_over_mavlink(system):
    i, client, ap = system
    sysid = i + 1
    hb = _wait(client, "HEARTBEAT", lambda m: m.get_srcSystem() == sysid, timeout=30)
    assert hb is not None and hb.autopilot == mavlink2.MAV_AUTOPILOT_PX4
    assert _wait(client, "HOME_POSITION", timeout=60) is not None  # position valid
    tgt = (sysid, 1)
    cmd = mavlink2
    # wrong states
    assert _command(client, cmd.MAV_CMD_MISSION_START, 0, 0, target=tgt) == DENIED
    assert _mode_cmd(client, sysid, Px4Mode.OFFBOARD) == TEMP_REJ
    # arm + take off
    assert _command(client, cmd.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=tgt) == ACCEPTED
    assert _command(client, cmd.MAV_CMD_NAV_TAKEOFF, target=tgt) == ACCEPTED
    hold = _wait(
        client,
        "HEARTBEAT",
        lambda m: m.get_srcSystem() == sysid and m.custom_mode == Px4Mode.AUTO_LOITER
        and m.base_mode & 128,
        timeout=60,
    )  # fmt: skip
    assert hold is not None
    lp = _wait(client, "LOCAL_POSITION_NED", timeout=5)
    assert lp is not None and -2.9 < lp.z < -2.1, lp.z
    # disarming in the air is refused
    assert _command(client, cmd.MAV_CMD_COMPONENT_ARM_DISARM, 0, target=tgt) == TEMP_REJ
    # a NaN position setpoint is rejected with a STATUSTEXT
    client.pending.clear()
    client.mav.set_position_target_local_ned_send(
        0, sysid, 1, mavlink2.MAV_FRAME_LOCAL_NED, 0x0DF8, math.nan, 0.0, -3.0,
        0, 0, 0, 0, 0, 0, 0, 0,
    )  # fmt: skip
    st = _wait(client, "STATUSTEXT", lambda m: "not finite" in m.text, timeout=10)
    assert st is not None
    # land; auto-disarm after landing
    assert _command(client, cmd.MAV_CMD_NAV_LAND, target=tgt) == ACCEPTED
    disarmed = _wait(
        client, "HEARTBEAT", lambda m: m.get_srcSystem() == sysid and not m.base_mode & 128,
        timeout=60,
    )  # fmt: skip
    assert disarmed is not None
    assert ap.poll() is None  # still running
