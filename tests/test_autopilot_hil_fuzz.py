"""Bad input on the HIL link: 10,000 random, mutated, truncated and out-of-range frames
between valid sensor steps leave the autopilot running, and every valid HIL_SENSOR still
gets exactly one HIL_ACTUATOR_CONTROLS echoing its time. The simulator side here is a
scripted TCP peer (the autopilot is the client, as PX4 is)."""

from __future__ import annotations

import math
import socket
import threading
import time

import numpy as np
import pytest
from autopilot_harness import free_instance
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.process import Autopilot

pytestmark = [pytest.mark.faults]

N_BAD = 10_000
FIELDS_ALL = 7167


def _sensor(mav, t_us: int, rng, nan: bool = False):
    acc = [0.0, 0.0, -9.81] + rng.normal(0.0, 0.05, 3)
    gyro = rng.normal(0.0, 0.003, 3)
    mag = [0.215, 0.01, 0.43] + rng.normal(0.0, 0.002, 3)
    vals = [*acc, *gyro, *mag]
    if nan:
        # accelerometer or gyro: the step cannot be used (a bad magnetometer only is dropped)
        vals[int(rng.integers(0, 6))] = float(rng.choice([math.nan, math.inf, -math.inf]))
    return mavlink2.MAVLink_hil_sensor_message(
        t_us, *vals, 954.6, 0.0, 488.0, 15.0, FIELDS_ALL, 0
    ).pack(mav)


def _garbage(mav, rng, valid: bytes) -> bytes:
    kind = int(rng.integers(0, 6))
    if kind == 0:  # random bytes
        return rng.bytes(int(rng.integers(1, 300)))
    if kind == 1:  # a valid frame with one byte flipped (bad CRC or a bad header)
        b = bytearray(valid)
        b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
        return bytes(b)
    if kind == 2:  # truncated frame
        return valid[: int(rng.integers(1, len(valid)))]
    if kind == 3:  # well-formed messages the autopilot does not expect, with odd values
        return mavlink2.MAVLink_heartbeat_message(
            int(rng.integers(0, 256)), int(rng.integers(0, 256)), 0, 0, 0, 3
        ).pack(mav)
    if kind == 4:  # HIL_GPS with out-of-range fields
        return mavlink2.MAVLink_hil_gps_message(
            0, int(rng.integers(0, 256)), int(rng.integers(-2**31, 2**31)),
            int(rng.integers(-2**31, 2**31)), int(rng.integers(-2**31, 2**31)), 65535, 65535,
            0, 0, 0, 0, 0, 255, 0, 0,
        ).pack(mav)  # fmt: skip
    return bytes([0xFD]) + rng.bytes(int(rng.integers(1, 20)))  # a bare start marker


def _answers(conn: socket.socket, parser, t_us: int, timeout: float) -> list:
    deadline = time.monotonic() + timeout
    got = []
    while time.monotonic() < deadline:
        try:
            data = conn.recv(65536)
        except TimeoutError:
            continue
        for m in parser.parse_buffer(data) or []:
            if m.get_type() == "HIL_ACTUATOR_CONTROLS":
                got.append(m)
        if any(m.time_usec == t_us for m in got):
            return got
    return got


def test_hil_link_fuzz_keeps_autopilot_answering():
    rng = np.random.default_rng(4)
    i = free_instance()
    srv = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    srv.bind(("127.0.0.1", 0))  # a port of its own: no other test's autopilot finds it
    srv.listen(1)
    ap = Autopilot(i, endpoint=False, hil_port=srv.getsockname()[1])
    th = threading.Thread(target=ap.run, daemon=True)
    th.start()
    conn = None
    try:
        srv.settimeout(10.0)
        conn, _ = srv.accept()
        conn.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        conn.settimeout(0.05)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=200)
        parser = mavlink2.MAVLink(None)
        parser.robust_parsing = True
        t_us, bad, steps, answered = 1_000_000, 0, 0, 0
        while bad < N_BAD:
            t_us += 4000
            nan = steps % 50 == 7  # now and then a finite-check failure in a valid frame
            frame = _sensor(mav, t_us, rng, nan)
            conn.sendall(frame)
            steps += 1
            got = _answers(conn, parser, t_us, 2.0)
            ours = [m for m in got if m.time_usec == t_us]
            assert len(ours) == 1, (t_us, [m.time_usec for m in got])
            assert ours[0].mode in (1, 129) and ours[0].flags == 1
            answered += 1
            burst = b"".join(_garbage(mav, rng, frame) for _ in range(20))
            bad += 20
            # zero padding completes any bogus partial frame at the end of the burst (its CRC
            # then fails and the parser resynchronises), so the next valid frame is not held
            conn.sendall(burst + bytes(300))
        assert th.is_alive()
        assert answered == steps
        assert ap.steps == steps - sum(1 for k in range(steps) if k % 50 == 7)
        assert ap.hil.bad_frames > 0
    finally:
        ap.stop()
        th.join(5.0)
        if conn is not None:
            conn.close()
        srv.close()
    assert not th.is_alive()
