"""The autopilot's MAVLink link fast paths (for speed) give exactly what pymavlink gives.

``udp_link.decode_v2`` and ``set_attitude_target.decode_attitude_target`` decode the offboard
setpoints without pymavlink's byte-wise parser;
``UdpLink.begin_batch``/``flush`` send one poll's frames as few datagrams; the offboard node
cuts such datagrams into frames (``odometry.frames_v2``). Each is checked against the
general path it stands in for.
"""

from __future__ import annotations

import socket
import struct

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.set_attitude_target import CRC_EXTRA, decode_attitude_target
from quadsil.autopilot.mavlink.udp_link import (
    MAX_BATCH_BYTES,
    UdpLink,
    decode_v2,
)
from quadsil.bridge.mavlink.mavlink_v2 import mavlink_crc
from quadsil.bridge.offboard.odometry import frames_v2
from quadsil.bridge.offboard.offboard_node import NodeConfig, OffboardNode

M = mavlink2


def _receiver() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(1.0)
    return s


def test_batch_sends_the_same_frames_in_few_datagrams():
    rx = _receiver()
    link = UdpLink("test", 0, rx.getsockname()[1], 1)
    try:
        msgs = [M.MAVLink_attitude_message(k, 0.1, 0.2, 0.3, 0.0, 0.0, float(k))
                for k in range(120)]  # fmt: skip
        # unbatched: one datagram per frame
        ref = UdpLink("ref", 0, rx.getsockname()[1], 1)
        expected = []
        for m in msgs:
            ref.send(m)
            expected.append(rx.recv(65535))
        ref.close()
        link.begin_batch()
        for m in msgs:
            link.send(m)
        link.flush()
        got = []
        while sum(len(d) for d in got) < sum(len(f) for f in expected):
            got.append(rx.recv(65535))
        assert 1 < len(got) < len(msgs)
        assert all(len(d) <= MAX_BATCH_BYTES for d in got)
        assert b"".join(got) == b"".join(expected)  # same frames, same order, same seq
        parser = M.MAVLink(None)
        parsed = [p for d in got for p in parser.parse_buffer(d)]
        assert [p.yawspeed for p in parsed] == [float(k) for k in range(120)]
        link.send(msgs[0])  # no batch open: at once
        assert len(rx.recv(65535)) == len(expected[0])
    finally:
        link.close()
        rx.close()


def test_node_reads_every_frame_of_a_batched_datagram():
    node = OffboardNode(NodeConfig(instance=9))
    sender = M.MAVLink(None, 1, 1)
    odo = M.MAVLink_odometry_message(
        15_004_000, 1, 12, 1.0, 2.0, -3.0, [1.0, 0.0, 0.0, 0.0], 0.1, 0.2, 0.3, 0.0, 0.0, 0.0,
        [float("nan")] + [0.0] * 20, [float("nan")] + [0.0] * 20, 0, 1, 100,
    )  # fmt: skip
    heartbeat = M.MAVLink_heartbeat_message(2, 12, 129, 6 << 16, 4, 3)
    frames = [M.MAVLink_command_ack_message(176, 0).pack(sender), odo.pack(sender),
              heartbeat.pack(sender)]  # fmt: skip
    data = b"".join(frames)
    assert frames_v2(data) == frames
    assert frames_v2(data[:-1]) is None and frames_v2(b"\x00" + data) is None
    node._receive_datagram(data, ("127.0.0.1", 14589))
    types = [m.get_type() for m, _ in node._inbox]
    assert types == ["COMMAND_ACK", "ODOMETRY", "HEARTBEAT"]
    assert [bytes(m.get_msgbuf()) for m, _ in node._inbox] == frames
    assert type(node._inbox[1][0]).__name__ == "FastOdometry"  # ODOMETRY kept its fast path


def _setpoints(rng: np.random.Generator, n: int):
    for k in range(n):
        zeros = k % 3 == 0  # trailing zero bytes dropped by MAVLink 2
        if k % 2:
            yield M.MAVLink_set_attitude_target_message(
                int(rng.integers(0, 2**32)), int(rng.integers(0, 256)),
                int(rng.integers(0, 256)), 0 if zeros else int(rng.integers(0, 256)),
                [0.0] * 4 if zeros else list(rng.normal(size=4)),
                *([0.0] * 3 if zeros else rng.normal(size=3)),
                0.0 if zeros else float(rng.random()),
            )  # fmt: skip
        else:
            yield M.MAVLink_set_position_target_local_ned_message(
                int(rng.integers(0, 2**32)), 1, 1, 1, 0 if zeros else int(rng.integers(0, 4096)),
                *([0.0] * 11 if zeros else rng.normal(size=11)),
            )  # fmt: skip


def _same_message(fast, ref) -> None:
    assert type(fast) is type(ref)
    assert fast.to_dict() == ref.to_dict()
    assert vars(fast).keys() == vars(ref).keys()
    for name, value in vars(ref).items():
        assert type(getattr(fast, name)) is type(value), name
    assert fast.get_msgbuf() == ref.get_msgbuf()
    assert (fast._payload, fast._crc, fast._signed) == (ref._payload, ref._crc, ref._signed)
    assert vars(fast._header) == vars(ref._header)


def _decoded_as_pymavlink(decode, msgs, check) -> int:
    """Decode each message's frame with ``decode`` and with pymavlink; ``check(fast, ref)``;
    the parsers' counters must agree. Returns how many were decoded."""
    sender = M.MAVLink(None, 255, 191)
    n = 0
    for msg in msgs:
        frame = msg.pack(sender)
        sender.seq = (sender.seq + 1) % 256
        ref_parser, fast_parser = M.MAVLink(None), M.MAVLink(None)
        (ref,) = ref_parser.parse_buffer(frame)
        fast = decode(fast_parser, frame)
        assert fast is not None
        check(fast, ref)
        assert fast_parser.total_packets_received == ref_parser.total_packets_received
        assert fast_parser.total_bytes_received == ref_parser.total_bytes_received
        n += 1
    return n


def test_decode_v2_builds_what_pymavlink_builds():
    rng = np.random.default_rng(11)
    msgs = [m for m in _setpoints(rng, 400) if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert _decoded_as_pymavlink(decode_v2, msgs, _same_message) == 200


def _same_fields(fast, ref) -> None:
    """The record's fields and message methods say what pymavlink's message says."""
    assert repr(fast.to_dict()) == repr(ref.to_dict())  # repr: NaN, -0.0 and inf alike
    for name in ref.get_fieldnames():
        assert type(getattr(fast, name)) is type(getattr(ref, name)), name
    assert (fast.get_type(), fast.get_msgId(), fast.get_srcSystem(), fast.get_srcComponent(),
            fast.get_seq()) == (ref.get_type(), ref.get_msgId(), ref.get_srcSystem(),
                                ref.get_srcComponent(), ref.get_seq())  # fmt: skip
    assert bytes(fast.get_msgbuf()) == bytes(ref.get_msgbuf())
    assert fast.thrust_body == (0.0, 0.0, 0.0)  # the bundled dialect sends no extension


def test_attitude_target_record_says_what_pymavlink_says():
    rng = np.random.default_rng(11)
    msgs = [m for m in _setpoints(rng, 400) if m.get_type() == "SET_ATTITUDE_TARGET"]
    msgs.append(M.MAVLink_set_attitude_target_message(
        2**32 - 1, 255, 255, 255, [float("nan"), -0.0, float("inf"), 1e-45], -1e38, 0, 0, -0.0))
    assert _decoded_as_pymavlink(decode_attitude_target, msgs, _same_fields) == 201


def test_attitude_target_record_reads_thrust_body():
    """The upstream extension (thrust_body[3], payload bytes 39-50) after pymavlink's 39."""
    sender = M.MAVLink(None, 255, 191)
    msg = M.MAVLink_set_attitude_target_message(5, 1, 1, 32 | 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5)
    base = bytes(msg.pack(sender))
    ext = struct.pack("<3f", 0.25, -0.5, -0.75)
    payload = base[10:-2] + bytes(39 - (len(base) - 12)) + ext
    header = bytes((253, len(payload))) + base[2:10]
    body = header[1:] + payload
    frame = header + payload + struct.pack("<H", mavlink_crc(body, CRC_EXTRA))
    m = decode_attitude_target(M.MAVLink(None), frame)
    assert m is not None and m.thrust_body == (0.25, -0.5, -0.75) and m.thrust == 0.5
    trimmed = frame[:-2][:-4] + frame[-2:]  # the last float cut: no longer a valid frame
    assert decode_attitude_target(M.MAVLink(None), trimmed) is None


@pytest.mark.parametrize("decode", [decode_v2, decode_attitude_target])
def test_fast_decoders_refuse_everything_else(decode):
    sender = M.MAVLink(None, 255, 191)
    if decode is decode_v2:
        msg = M.MAVLink_set_position_target_local_ned_message(5, 1, 1, 1, 0, *([0.5] * 11))
    else:
        msg = M.MAVLink_set_attitude_target_message(5, 1, 1, 7, [1.0, 0, 0, 0], 0, 0, 0, 0.5)
    frame = msg.pack(sender)
    parser = M.MAVLink(None)
    assert decode(parser, frame) is not None
    bad = bytearray(frame)
    bad[15] ^= 0x21
    assert decode(parser, bytes(bad)) is None  # CRC
    assert decode(parser, frame[:-1]) is None and decode(parser, frame + frame) is None
    assert decode(parser, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(sender)) is None
    signer = M.MAVLink(None, 255, 191)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    assert decode(parser, msg.pack(signer)) is None  # signed: pymavlink checks it
    checking = M.MAVLink(None)
    checking.signing.secret_key = bytes(range(32))
    assert decode(checking, frame) is None  # a parser that checks signatures
    assert decode(parser, b"") is None and decode(parser, bytes(40)) is None
    assert parser.total_packets_received == 1


def _snapshots(rng: np.random.Generator, n: int):
    from dataclasses import replace

    from endpoint_harness import base_snapshot

    base = base_snapshot()
    for k in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v3 = lambda scale=1.0: tuple(float(v) for v in rng.normal(size=3) * scale)  # noqa: E731
        nan_sp = k % 4 == 0  # no position setpoint: NaN fields
        yield replace(
            base, time_usec=int(rng.integers(0, 2**40)), q_ned_frd=tuple(float(v) for v in q),
            rate_frd_rad_s=v3(), roll_rad=float(rng.normal()), pitch_rad=float(rng.normal()),
            yaw_rad=float(rng.normal() * 3), pos_ned_m=v3(100.0), vel_ned_m_s=v3(5.0),
            lat_deg=float(rng.uniform(-90, 90)), lon_deg=float(rng.uniform(-180, 180)),
            alt_amsl_m=float(rng.normal() * 1e3), alt_rel_m=float(rng.normal() * 50),
            local_position_valid=k % 7 != 0, global_position_valid=k % 5 != 0,
            actuator_outputs=tuple(float(v) for v in rng.uniform(-0.2, 1.2, size=4)),
            thrust_setpoint=float("nan") if k % 9 == 0 else float(rng.random()),
            q_setpoint_ned_frd=tuple(float(v) for v in q[::-1]),
            rate_setpoint_frd_rad_s=(float("nan"), 0.1, -0.2) if k % 6 == 0 else v3(),
            pos_setpoint_ned_m=(float("nan"),) * 3 if nan_sp else v3(10.0),
            vel_setpoint_ned_m_s=(float("nan"), 1.0, float("nan")) if nan_sp else v3(),
            accel_frd_m_s2=v3(9.0), gyro_frd_rad_s=v3(), mag_frd_gauss=v3(0.5),
            abs_pressure_hpa=float(rng.uniform(0.0, 1100.0)),
            temperature_c=float(rng.normal() * 20),
        )  # fmt: skip


def test_stream_packers_give_pymavlinks_payload():
    from quadsil.autopilot.mavlink.streams import (
        MSG_ID,
        StreamBuilder,
    )
    from quadsil.autopilot.mavlink.udp_link import (
        frame_v2,
        payload_of,
    )
    from quadsil.bridge.mavlink.mavlink_v2 import frame_payload_v2

    sb = StreamBuilder(uid_base=1, unix_epoch_start_usec=0)
    packed = [name for name, mid in MSG_ID.items() if sb.packer(mid) is not None]
    assert {"ODOMETRY", "ATTITUDE", "GLOBAL_POSITION_INT", "SERVO_OUTPUT_RAW",
            "HIGHRES_IMU"} <= set(packed)
    rng = np.random.default_rng(12)
    a, b = M.MAVLink(None, 1, 1), M.MAVLink(None, 1, 1)
    for snap in _snapshots(rng, 300):
        for name in packed:
            mid = MSG_ID[name]
            msg = sb.build(mid, snap)
            payload = sb.packer(mid)(snap)
            if msg is None:
                assert payload is None, name
                continue
            assert payload == payload_of(msg), name
            assert frame_payload_v2(a, mid, sb.crc_extra(mid), payload) == frame_v2(b, msg)


def test_odometry_view_is_the_snapshots(tmp_path):
    from quadsil.autopilot.flight.core import FlightCore
    from quadsil.autopilot.flight.params import ParamStore
    from quadsil.autopilot.mavlink.streams import StreamBuilder

    core = FlightCore(ParamStore(9, tmp_path), 9)
    sb = StreamBuilder(uid_base=1, unix_epoch_start_usec=0)
    rng = np.random.default_rng(13)
    for k in range(400):
        acc = tuple(float(v) for v in rng.normal(size=3) * 0.1 + (0.0, 0.0, -9.81))
        gyro = tuple(float(v) for v in rng.normal(size=3) * 0.01)
        core.on_sensor(1_000_000 + 4000 * k, acc, gyro, (0.21, 0.01, 0.42), 954.6, 20.0)
        view, snap = core.odometry_view(), core.snapshot()
        for name in view._fields:
            assert getattr(view, name) == getattr(snap, name), name
        assert sb.odometry_payload(view) == sb.odometry_payload(snap)
