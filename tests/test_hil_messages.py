"""The HIL stream's own MAVLink framing is byte for byte what pymavlink produces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.simulator_link.hil_messages import (
    decode_actuator_frame,
    frame_v2,
)


class _Sink:
    def __init__(self) -> None:
        self.frames: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.frames.append(bytes(b))


def _pair(sysid=7, compid=200):
    sink = _Sink()
    ref = mavlink2.MAVLink(sink, srcSystem=sysid, srcComponent=compid)
    ours = mavlink2.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    return sink, ref, ours


def test_fast_frames_equal_pymavlink_frames():
    rng = np.random.default_rng(2)
    sink, ref, ours = _pair()
    S, Q = mavlink2.MAVLink_hil_sensor_message, mavlink2.MAVLink_hil_state_quaternion_message
    for k in range(600):  # sequence numbers wrap twice
        if k % 3 == 0:
            vals = [int(rng.integers(1, 2**40))] + [float(np.float32(v)) for v in
                                                    rng.standard_normal(13)]
            vals += [int(rng.choice([63, 511, 6719, 7167])), 0]
            if k % 9 == 0:
                vals[1:14] = [0.0] * 13  # long runs of zeros in the payload
            ref.send(S(*vals))
            ours_frame = frame_v2(ours, S, S.unpacker.pack(*vals))
        else:
            q = [float(np.float32(v)) for v in rng.standard_normal(4)]
            ints = [int(v) for v in rng.integers(-30000, 30000, 9)]
            vals = [int(rng.integers(1, 2**40)), q, 0.1, -0.2, 0.3, 473977420, 85455940,
                    488000, ints[0], ints[1], ints[2], abs(ints[3]), abs(ints[4]),
                    ints[5], ints[6], 0 if k % 2 else ints[7]]
            ref.send(Q(*vals))
            ours_frame = frame_v2(ours, Q, Q.unpacker.pack(vals[0], *q, *vals[2:]))
        assert ours_frame == sink.frames[-1]
    assert ours.seq == ref.seq


def test_actuator_fast_decode_matches_pymavlink_and_rejects_the_rest():
    peer = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    controls = [0.25, 0.5, 1.0, math.nan] + [0.0] * 12
    frame = mavlink2.MAVLink_hil_actuator_controls_message(123456, controls, 129, 1).pack(peer)
    t, c, mode = decode_actuator_frame(frame)
    assert (t, mode) == (123456, 129) and list(c[:3]) == [0.25, 0.5, 1.0] and math.isnan(c[3])
    zero = mavlink2.MAVLink_hil_actuator_controls_message(5, [0.0] * 16, 0, 0).pack(peer)
    assert len(zero) < 12 + 81  # trailing zeros trimmed on the wire
    assert decode_actuator_frame(zero) == (5, (0.0,) * 16, 0)
    bad = frame[:-1] + bytes([frame[-1] ^ 1])
    assert decode_actuator_frame(bad) is None
    assert decode_actuator_frame(frame + frame) is None  # two frames: pymavlink's job
    hb = mavlink2.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3).pack(peer)
    assert decode_actuator_frame(hb) is None
    assert decode_actuator_frame(b"\xfd\x00") is None


@pytest.mark.parametrize("payload", [b"\x00" * 5, b"\x01\x00\x00"])
def test_zero_trimming_keeps_one_byte(payload):
    sink, ref, ours = _pair()
    m = mavlink2.MAVLink_heartbeat_message
    f = frame_v2(ours, m, payload.ljust(m.unpacker.size, b"\x00"))
    assert f[1] == 1  # one payload byte left, as pymavlink does
