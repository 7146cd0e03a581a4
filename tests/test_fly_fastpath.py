"""The offboard node's fast paths (for speed) give exactly what pymavlink gives.

``fast_odometry`` decodes the 250 Hz ODOMETRY without pymavlink's byte-by-byte parser; the
setpoint is packed with ``struct`` and framed by ``mavlink_v2.frame_payload_v2`` instead of
``MAVLink.send``; CSV rows are one
%-format; the state conversion is compiled (``odometry_state12``). Each is checked against the
general path it replaces, and the fast decoder must refuse (None: pymavlink then parses it)
anything but one good unsigned ODOMETRY frame.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge import frames
from quadsil.bridge.offboard import odometry
from quadsil.bridge.offboard.logs import CsvLog
from quadsil.bridge.offboard.odometry import fast_odometry, odometry_state12
from quadsil.bridge.offboard.offboard_node import NodeConfig, OffboardNode

M = mavlink2


def _odometry(rng: np.random.Generator, t_usec: int, zeros_at_end: bool = False):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    cov = [math.nan] * 21 if zeros_at_end else list(rng.normal(size=21))
    return M.MAVLink_odometry_message(
        t_usec, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, *rng.normal(size=3), list(q),
        *rng.normal(size=6), cov, cov, 0 if zeros_at_end else 3, 0, 0 if zeros_at_end else 7,
    )  # fmt: skip


def test_fast_odometry_decodes_as_pymavlink():
    rng = np.random.default_rng(5)
    sender = M.MAVLink(None, 7, 1)
    for k in range(200):
        msg = _odometry(rng, 15_000_000 + 4000 * k, zeros_at_end=k % 2 == 0)
        frame = msg.pack(sender)
        ref = M.MAVLink(None, 255, 191).parse_char(frame)
        fast = fast_odometry(frame)
        assert fast is not None and fast.get_type() == "ODOMETRY"
        assert (fast.get_srcSystem(), fast.get_srcComponent()) == (7, 1)
        assert fast.get_msgbuf() == bytes(ref.get_msgbuf())
        for name in ("time_usec", "x", "y", "z", "vx", "vy", "vz", "rollspeed", "pitchspeed",
                     "yawspeed", "child_frame_id"):
            assert getattr(fast, name) == getattr(ref, name), name
        assert list(fast.q) == list(ref.q)


def test_compiled_odometry_state_is_its_interpreted_source_bit_for_bit(monkeypatch):
    """``odometry_state12`` against its own source run by the interpreter over
    bridge/frames.py's interpreted conversions: the same bits for random attitudes, both
    velocity frames, quaternions off unit norm, and non-finite fields (refused alike)."""
    rng = np.random.default_rng(9)
    cases = []
    for k in range(3000):
        q = rng.normal(size=4)
        q *= rng.choice([1.0, 1.0, 0.7, 1.3, 0.4, 2.0]) / np.linalg.norm(q)
        f = [*q, *rng.uniform(-50.0, 50.0, size=3), *rng.normal(0.0, 3.0, size=3),
             *rng.normal(0.0, 2.0, size=3)]
        if k % 97 == 0:
            f[k % 13] = (math.nan, math.inf, -math.inf)[k % 3]
        cases.append((*(float(v) for v in f), k % 2 == 0))
    compiled = [odometry_state12(*c) for c in cases]
    for name, fn in (("_vector_frd_to_ned", frames.vector_frd_to_ned),
                     ("_quat_ned_frd_to_enu_flu", frames.quat_ned_frd_to_enu_flu_wxyz),
                     ("_euler_zyx_from_quat", frames.euler_zyx_from_quat),
                     ("_flu_to_frd", frames.flu_to_frd_xyz),
                     ("_euler_rates_zyx", frames.euler_rates_zyx),
                     ("_ned_to_enu", frames.ned_to_enu_xyz)):  # fmt: skip
        monkeypatch.setattr(odometry, name, fn)
    usable = 0
    for c, (ok, x, q) in zip(cases, compiled, strict=True):
        ok_ref, x_ref, q_ref = odometry_state12.py_func(*c)
        assert ok == ok_ref, c
        if ok:
            usable += 1
            assert x.tobytes() == np.asarray(x_ref).tobytes() and q == tuple(q_ref), c
    assert 2000 < usable < 3000  # both outcomes were exercised


def test_fast_odometry_refuses_everything_else():
    rng = np.random.default_rng(6)
    sender = M.MAVLink(None, 1, 1)
    frame = bytearray(_odometry(rng, 1000).pack(sender))
    assert fast_odometry(bytes(frame)) is not None
    bad = bytearray(frame)
    bad[20] ^= 0x55  # payload changed: CRC fails
    assert fast_odometry(bytes(bad)) is None
    assert fast_odometry(bytes(frame[:-1])) is None  # truncated
    assert fast_odometry(bytes(frame) + bytes(frame)) is None  # two frames in one datagram
    hb = M.MAVLink_heartbeat_message(2, 12, 0, 0, 3, 3).pack(sender)
    assert fast_odometry(hb) is None  # another message
    signer = M.MAVLink(None, 1, 1)
    signer.signing.secret_key = bytes(range(32))
    signer.signing.sign_outgoing = True
    signed = _odometry(rng, 2000).pack(signer)
    assert fast_odometry(signed) is None  # signed frames go through pymavlink (signature check)
    assert fast_odometry(b"") is None and fast_odometry(bytes(40)) is None


def test_setpoint_frame_is_what_pymavlink_sends(tmp_path):
    node = OffboardNode(NodeConfig(instance=9))
    sent: list[bytes] = []
    node._send_raw = sent.append  # capture instead of a socket
    node.target_system = 1
    ref = M.MAVLink(None, node.mav.srcSystem, node.mav.srcComponent)
    for k, (q, thrust) in enumerate((((1.0, 0.0, 0.0, 0.0), 0.0),
                                     ((0.9, 0.1, -0.2, 0.3), 0.705))):  # fmt: skip
        ref.seq = node.mav.seq  # pack() uses the sequence number, send() bumps it
        node._send_attitude(15_004_000 + 4000 * k, q, thrust)
        expected = M.MAVLink_set_attitude_target_message(
            (15_004_000 + 4000 * k) // 1000, 1, 1, 7, list(q), 0.0, 0.0, 0.0, thrust
        ).pack(ref)
        assert sent[-1] == expected


def test_csv_row_format_matches_the_general_path(tmp_path):
    cols = ("a", "b", "c", "d", "e")
    log = CsvLog(tmp_path / "x.csv", cols)
    rows = [[1.0, 15_004_000, 2, math.nan, -0.0],
            [np.float64(1 / 3), np.int64(7), math.inf, -math.inf, 1e-300],
            [1.0, 2.0]]  # a short row takes the general path  # fmt: skip
    for r in rows:
        log.add(r)
    log.close()
    lines = (tmp_path / "x.csv").read_text().splitlines()[1:]
    assert lines == [",".join(f"{float(v):.9g}" for v in r) for r in rows]


@pytest.mark.parametrize("signed", [False, True])
def test_fast_path_only_without_signing(signed):
    node = OffboardNode(NodeConfig(instance=9), signing_key=bytes(32) if signed else None)
    assert node._fast_path is (not signed)
