"""The autopilot's MAVLink link fast paths (issue 5.5, speed) give exactly what pymavlink gives.

``udp_link.decode_v2`` decodes the offboard setpoints without pymavlink's byte-wise parser;
``UdpLink.begin_batch``/``flush`` send one poll's frames as few datagrams; the offboard node
cuts such datagrams into frames (``offboard_node.frames_v2``). Each is checked against the
general path it stands in for.
"""

from __future__ import annotations

import socket

from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge.autopilot.udp_link import MAX_BATCH_BYTES, UdpLink
from quadsil.bridge.offboard_node import NodeConfig, OffboardNode, frames_v2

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
    assert type(node._inbox[1][0]).__name__ == "_FastOdometry"  # ODOMETRY kept its fast path
