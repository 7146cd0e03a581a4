"""The autopilot's HIL stream parser (bridge/simulator_link/hil_codec.py ``HilParser``): on a
fuzzed stream fed in random pieces it gives pymavlink's messages for every good frame it
wants, and counts stray bytes and bad frames as its documentation says."""

from __future__ import annotations

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.hil_codec import HilParser

M = mavlink2
SENSOR, GPS, TRUTH = (M.MAVLINK_MSG_ID_HIL_SENSOR, M.MAVLINK_MSG_ID_HIL_GPS,
                      M.MAVLINK_MSG_ID_HIL_STATE_QUATERNION)  # fmt: skip


def _good(mav, rng) -> bytes:
    k = int(rng.integers(0, 5))
    if k == 0:
        return M.MAVLink_hil_sensor_message(int(rng.integers(0, 2**40)),
                                            *rng.normal(size=13).tolist(), 7167, 0).pack(mav)
    if k == 1:
        return M.MAVLink_hil_gps_message(int(rng.integers(0, 2**40)), 3, 473977418, 85455936,
                                         488000, 30, 40, 100, 0, 0, 0, 0, 10, 0, 0).pack(mav)
    if k == 2:
        return M.MAVLink_hil_state_quaternion_message(
            5, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 473977418, 85455936, 488000, 1, 2, 3, 4,
            5, 6, 7, 8).pack(mav)  # fmt: skip
    if k == 3:  # a good frame nobody on this link wants
        return M.MAVLink_heartbeat_message(2, 3, 0, 0, 0, 3).pack(mav)
    return M.MAVLink_hil_sensor_message(9, *([0.0] * 13), 0, 0).pack(mav)  # zero-trimmed


def _bad(mav, rng) -> bytes:
    k = int(rng.integers(0, 4))
    if k == 0:
        return rng.bytes(int(rng.integers(1, 40))).replace(b"\xfd", b"\x00")
    if k == 1:  # one byte of a good frame changed
        b = bytearray(_good(mav, rng))
        b[int(rng.integers(1, len(b)))] ^= int(rng.integers(1, 256))
        return bytes(b)
    if k == 2:
        return bytes([0xFE, 9, 0, 1, 1, 0]) + bytes(11)  # MAVLink 1: stray bytes here
    return bytes([0xFD]) + rng.bytes(int(rng.integers(1, 20)))  # a bare start marker


def test_the_wanted_good_frames_are_pymavlinks_messages_in_any_pieces():
    rng = np.random.default_rng(7)
    mav = M.MAVLink(None, 1, 1)
    for wanted in ({SENSOR, GPS, TRUTH}, {SENSOR, GPS}):
        good = [_good(mav, rng) for _ in range(300)]
        # stray bytes at the end: a damaged length may claim up to 280 bytes after its start
        stream = b"".join(g + (_bad(mav, rng) if k % 3 == 0 else b"")
                          for k, g in enumerate(good)) + bytes(300)  # fmt: skip
        parser, got, i = HilParser(wanted), [], 0
        while i < len(stream):
            n = int(rng.integers(1, 400))
            got += parser.feed(stream[i : i + n])
            i += n
        reference = M.MAVLink(None)
        expected = [reference.decode(bytearray(g)) for g in good]
        expected = [m for m in expected if m.get_msgId() in wanted]
        assert [m.mtype for m in got] == [m.get_type() for m in expected]
        for g, m in zip(got, expected, strict=True):
            values = [getattr(m, f) for f in m.ordered_fieldnames]
            assert list(g) == [tuple(v) if isinstance(v, list) else v for v in values]
        assert parser.bad_bytes > 0 and parser.bad_frames > 0


def test_stray_bytes_bad_frames_and_a_partial_frame_are_counted():
    mav = M.MAVLink(None, 1, 1)
    frame = M.MAVLink_hil_sensor_message(7, *([0.5] * 13), 7167, 0).pack(mav)
    bad = bytearray(frame)
    bad[-1] ^= 0xFF  # the CRC's high byte
    parser = HilParser()
    msgs = parser.feed(b"abc" + bytes(bad) + frame + frame[:20])
    assert [m.time_usec for m in msgs] == [7]
    assert parser.bad_frames == 1
    # the bad frame's bytes after its start marker are stray (no other 0xFD in them), the
    # last error said of them
    assert parser.bad_bytes == 3 + len(bad) - 1
    assert parser.last_error == "bytes outside a MAVLink 2 frame"

    assert bytes(parser.buf) == frame[:20]  # the partial frame waits for its rest
    assert [m.time_usec for m in parser.feed(frame[20:])] == [7]
