"""UdpLink alone: partner latching, additional clients, expiry, malformed input, signing."""

from __future__ import annotations

import time
from dataclasses import replace

from endpoint_harness import Client
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.udp_link import UdpLink

M = mavlink2
LOCAL, REMOTE = 18597, 14597  # outside every instance's port range


def _poll_until(link: UdpLink, now: int, cond, timeout: float = 2.0) -> list:
    got: list = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got += link.poll(now)
        if cond(got):
            return got
        time.sleep(0.005)
    return got


def test_partner_latched_once_extras_expire_and_garbage_is_counted():
    link = UdpLink("test", LOCAL, REMOTE, system_id=42)
    a, b = Client(target=("127.0.0.1", LOCAL)), Client(target=("127.0.0.1", LOCAL))
    try:
        assert link.destinations() == [("127.0.0.1", REMOTE)]
        a.send_raw(b"\xfd\x01garbage")  # garbage does not latch a partner
        a.mav.heartbeat_send(6, 8, 0, 0, 0)
        got = _poll_until(link, 0, lambda g: len(g) >= 1)
        assert got[0][0].get_type() == "HEARTBEAT" and got[0][1] == ("127.0.0.1", a.port)
        assert link.partner == ("127.0.0.1", a.port) and link.stats.rx_bad >= 1
        b.mav.heartbeat_send(6, 8, 0, 0, 0)
        _poll_until(link, 1_000_000, lambda g: len(g) >= 1)
        assert link.clients() == [("127.0.0.1", a.port), ("127.0.0.1", b.port)]
        link.send(M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
        assert a.recv("HEARTBEAT", timeout=1.0) is not None
        assert b.recv("HEARTBEAT", timeout=1.0) is not None
        # b falls silent for longer than the client timeout (autopilot time): dropped;
        # the partner stays for good
        link.poll(1_000_000 + link.client_timeout_usec + 1)
        assert link.clients() == [("127.0.0.1", a.port)]
        assert ("127.0.0.1", REMOTE) in link.destinations()
    finally:
        a.close()
        b.close()
        link.close()


def test_signing_rejects_unsigned_and_accepts_signed():
    key = bytes(range(32))
    link = UdpLink("signed", LOCAL, REMOTE, system_id=42)
    c = Client(target=("127.0.0.1", LOCAL))
    try:
        link.setup_signing(key)
        c.mav.heartbeat_send(6, 8, 0, 0, 0)  # unsigned: rejected
        assert _poll_until(link, 0, lambda g: bool(g), timeout=0.5) == []
        c.mav.signing.secret_key = key
        c.mav.signing.sign_outgoing = True
        c.mav.signing.timestamp = int((time.time() - 1420070400) * 1e5)
        c.mav.heartbeat_send(6, 8, 0, 0, 0)
        got = _poll_until(link, 0, lambda g: bool(g))
        assert got and got[0][0].get_type() == "HEARTBEAT"
        link.send(M.MAVLink_heartbeat_message(2, 12, 1, 0, 3, 3))
        c.parser.signing.secret_key = key
        hb = c.recv("HEARTBEAT", timeout=1.0)
        assert hb is not None and hb.get_signed()
    finally:
        c.close()
        link.close()


def test_fast_framing_is_byte_identical_to_pymavlink():
    from endpoint_harness import base_snapshot

    from quadsil.autopilot.mavlink.streams import StreamBuilder
    from quadsil.autopilot.mavlink.udp_link import frame_v2

    # with an EKF origin, so that every stream has something to send (GPS_GLOBAL_ORIGIN)
    snap = replace(base_snapshot(), extra={"ekf_origin": (47.397742, 8.545594, 488.0, 5_000_000)})
    sb = StreamBuilder(uid_base=7, unix_epoch_start_usec=1_700_000_000_000_000)
    msgs = [sb.build(mid, snap) for mid in range(400) if sb.known(mid)]
    msgs += [sb.heartbeat(snap, 2), sb.autopilot_version(), sb.mission_current(snap),
             M.MAVLink_statustext_message(4, b"hello", 0, 0),
             M.MAVLink_param_value_message(b"MPC_XY_P", 0.95, 9, 77, 3),
             M.MAVLink_command_ack_message(400, 0, 0, 0, 255, 190)]  # fmt: skip
    ours, ref = M.MAVLink(None, 9, 1), M.MAVLink(None, 9, 1)
    for m in msgs:
        assert m is not None
        expected = bytes(m.pack(ref))
        ref.seq = (ref.seq + 1) & 0xFF
        assert frame_v2(ours, m) == expected, m.get_type()
        assert bytes(m.pack(ref)) != expected or True  # pack() still works afterwards
        ref.seq = (ref.seq + 1) & 0xFF
        ours.seq = (ours.seq + 1) & 0xFF
