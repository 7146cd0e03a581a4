"""The HIL stream's own MAVLink framing (mavlink_v2's and the compiled packers') is byte for
byte what pymavlink produces."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.frames import enu_to_ned_xyz, flu_to_frd_xyz, quat_enu_flu_to_ned_frd_wxyz
from quadsil.bridge.mavlink.mavlink_v2 import frame_payload_v2
from quadsil.bridge.simulator_link.hil_messages import (
    _i16,
    _i32,
    _u16,
    decode_actuator_frame,
)
from quadsil.bridge.simulator_link.hil_pack import (
    MAX_FRAME,
    float32_scratch,
    pack_hil_sensor,
    pack_hil_state_quaternion,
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
            ours_frame = frame_payload_v2(ours, S.id, S.crc_extra, S.unpacker.pack(*vals))
        else:
            q = [float(np.float32(v)) for v in rng.standard_normal(4)]
            ints = [int(v) for v in rng.integers(-30000, 30000, 9)]
            vals = [int(rng.integers(1, 2**40)), q, 0.1, -0.2, 0.3, 473977420, 85455940,
                    488000, ints[0], ints[1], ints[2], abs(ints[3]), abs(ints[4]),
                    ints[5], ints[6], 0 if k % 2 else ints[7]]
            ref.send(Q(*vals))
            ours_frame = frame_payload_v2(ours, Q.id, Q.crc_extra,
                                          Q.unpacker.pack(vals[0], *q, *vals[2:]))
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
    f = frame_payload_v2(ours, m.id, m.crc_extra, payload.ljust(m.unpacker.size, b"\x00"))
    assert f[1] == 1  # one payload byte left, as pymavlink does


def test_compiled_packers_equal_pymavlink_send():
    """HIL_SENSOR and HIL_STATE_QUATERNION from the compiled packers (hil_pack.py) against
    pymavlink's send of the same fields converted and clamped in Python: rounding halves to
    even, clamps, NaN, long zero runs, sequence wrap."""
    rng = np.random.default_rng(5)
    sink, ref, _ = _pair(sysid=3, compid=200)
    S, Q = mavlink2.MAVLink_hil_sensor_message, mavlink2.MAVLink_hil_state_quaternion_message
    buf, bits = np.zeros(MAX_FRAME, np.uint8), float32_scratch()
    seq = 0
    for k in range(300):
        t = int(rng.integers(1, 2**40))
        if k % 2 == 0:
            v = [0.0] * 12 if k % 10 == 0 else [float(a) for a in rng.standard_normal(12) * 50]
            fields = int(rng.choice([0, 63, 511, 6719, 7167]))
            acc, gyro, mag = tuple(v[0:3]), tuple(v[3:6]), tuple(v[6:9])
            ref.send(S(t, *flu_to_frd_xyz(*acc), *flu_to_frd_xyz(*gyro), *flu_to_frd_xyz(*mag),
                       v[9], 0.0, v[10], v[11], fields, 0))
            end = pack_hil_sensor(buf, 0, seq, 3, 200, t, acc, gyro, mag, v[9], v[10], v[11],
                                  fields, bits)
        else:
            x = [float(a) for a in rng.standard_normal(13) * 3]
            x[3:6] = [float(a) for a in rng.choice([0.005, -0.015, 400.0, 0.3], 3)]  # halves
            if k % 7 == 0:
                x[4] = math.nan
            n = math.sqrt(sum(c * c for c in x[6:10]))
            x[6:10] = [c / n for c in x[6:10]]
            a = tuple(float(c) for c in rng.choice([0.0005, -33.0, 2.5e-3, 1.0], 3))
            lat, lon, alt = 47.3977 + x[0] * 1e-5, 8.5456 + x[1] * 1e-5, 488.0 + x[2]
            vn, ve, vd = enu_to_ned_xyz(x[3], x[4], x[5])
            an, ae, ad = enu_to_ned_xyz(*a)
            speed = _u16(math.sqrt(vn * vn + ve * ve + vd * vd) * 100.0)
            ref.send(Q(t, quat_enu_flu_to_ned_frd_wxyz(*x[6:10]), *flu_to_frd_xyz(*x[10:13]),
                       _i32(lat * 1e7), _i32(lon * 1e7), _i32(alt * 1e3), _i16(vn * 100.0),
                       _i16(ve * 100.0), _i16(vd * 100.0), speed, speed, _i16(an * 1000.0),
                       _i16(ae * 1000.0), _i16(ad * 1000.0)))
            end = pack_hil_state_quaternion(buf, 0, seq, 3, 200, t, tuple(x), a, lat, lon, alt,
                                            bits)
        assert buf[:end].tobytes() == sink.frames[-1], k
        seq = (seq + 1) & 0xFF


def test_actuator_frames_equal_pymavlink_send():
    """The autopilot's compiled HIL_ACTUATOR_CONTROLS (hil_codec.HilEncoder) against
    pymavlink's message for the controls send_actuators used to build: four motors clamped
    with Python's min/max (NaN and -0.0 to 0, beyond 1 to 1), twelve zeros, all zero when
    disarmed; the sequence number wraps."""
    from quadsil.bridge.simulator_link.hil_codec import HilEncoder

    enc = HilEncoder(8)
    ref = mavlink2.MAVLink(None, srcSystem=8, srcComponent=1)
    rng = np.random.default_rng(1)
    cases = [(0.5, 0.6, 0.7, 0.8), (math.nan, -0.0, 1.5, math.inf),
             (-math.inf, 0.0, 1.0, 1e-300)] + [tuple(rng.uniform(-0.5, 1.5, 4)) for _ in range(5)]
    for k in range(600):
        motors, armed = cases[k % len(cases)], k % 3 != 0
        mode = 129 if armed else 1
        controls = ([min(1.0, max(0.0, float(u))) for u in motors] + [0.0] * 12 if armed
                    else [0.0] * 16)  # fmt: skip
        expected = mavlink2.MAVLink_hil_actuator_controls_message(
            4000 * k + 17, controls, mode, 1).pack(ref)
        ref.seq = (ref.seq + 1) & 0xFF  # what send() does after pack()
        assert bytes(enc.actuator_frame(4000 * k + 17, motors, armed, mode, 1)) == expected
