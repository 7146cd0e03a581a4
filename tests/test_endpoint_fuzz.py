"""10,000 random and mutated MAVLink frames at each UDP port of the endpoint leave it running
and answering. Seeded: the same frames every run."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from endpoint_harness import Client, Loop, make_endpoint, pick_instance
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.autopilot.mavlink.endpoint import instance_ports

M = mavlink2
INSTANCE = pick_instance()
SYSID = INSTANCE + 1
N_FRAMES = 10_000


def _frame(msg_id: int, payload: bytes, seq: int, sysid: int, compid: int, crc_extra: int) -> bytes:
    header = M.MAVLink_header(msg_id, 0, 0, len(payload), seq, sysid, compid).pack()
    crc = M.x25crc(header[1:] + payload)
    crc.accumulate(bytes([crc_extra]))
    return header + payload + struct.pack("<H", crc.crc)


def _valid_pool(mav: mavlink2.MAVLink) -> list[bytes]:
    nan = float("nan")
    msgs = [
        M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        M.MAVLink_command_long_message(SYSID, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(SYSID, 1, 511, 0, 30, 1, 0, 0, 0, 0, 0),
        M.MAVLink_param_set_message(SYSID, 1, b"MPC_XY_P", 1.0, 9),
        M.MAVLink_param_request_read_message(SYSID, 1, b"MAV_TYPE", -1),
        M.MAVLink_mission_count_message(SYSID, 1, 3, 0),
        M.MAVLink_mission_item_int_message(SYSID, 1, 0, 6, 16, 0, 1, 0, 0, 0, nan, 1, 2, 3, 0),
        M.MAVLink_set_attitude_target_message(0, SYSID, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.5),
        M.MAVLink_set_position_target_local_ned_message(
            0, SYSID, 1, 1, 2552, 0, 0, -2, 0, 0, 0, 0, 0, 0, 0, 0
        ),
        M.MAVLink_timesync_message(0, 5),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


def fuzz_frames(seed: int, n: int) -> list[bytes]:
    """Random bytes, bit-flipped valid frames, truncated frames, and frames with a valid CRC
    but random payloads for random known and unknown message ids."""
    rng = np.random.default_rng(seed)
    mav = M.MAVLink(None, srcSystem=200, srcComponent=1)
    pool = _valid_pool(mav)
    classes = sorted(M.mavlink_map.items())
    out: list[bytes] = []
    for i in range(n):
        kind = i % 5
        if kind == 0:  # random bytes, sometimes behind a v2 magic
            data = bytearray(rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8))
            if rng.random() < 0.5:
                data[0] = 0xFD
            out.append(bytes(data))
        elif kind == 1:  # a valid frame with 1-3 bytes flipped
            data = bytearray(pool[int(rng.integers(len(pool)))])
            for _ in range(int(rng.integers(1, 4))):
                data[int(rng.integers(len(data)))] ^= int(rng.integers(1, 256))
            out.append(bytes(data))
        elif kind == 2:  # truncated or concatenated frames
            a = pool[int(rng.integers(len(pool)))]
            b = pool[int(rng.integers(len(pool)))]
            cut = int(rng.integers(1, len(a)))
            out.append(a[:cut] + b if rng.random() < 0.5 else a[:cut])
        elif kind == 3:  # valid CRC, random payload, random known message
            msg_id, cls = classes[int(rng.integers(len(classes)))]
            length = int(rng.integers(1, 256))
            payload = bytes(rng.integers(0, 256, length, dtype=np.uint8))
            out.append(
                _frame(msg_id, payload, i & 0xFF, int(rng.integers(1, 256)),
                       int(rng.integers(0, 256)), cls.crc_extra)
            )  # fmt: skip
        else:  # valid framing, unknown message id
            msg_id = int(rng.integers(20000, 2**24))
            payload = bytes(rng.integers(0, 256, int(rng.integers(1, 64)), dtype=np.uint8))
            out.append(_frame(msg_id, payload, i & 0xFF, 77, 1, int(rng.integers(0, 256))))
    return out


@pytest.mark.faults
def test_fuzz_every_udp_port_keeps_endpoint_alive(tmp_path):
    ep, core, params = make_endpoint(INSTANCE, tmp_path)
    loop = Loop(ep, core, speed=4.0).start()
    senders: list[Client] = []
    try:
        frames = fuzz_frames(seed=4, n=N_FRAMES)
        for name, ls in (("gcs", ep.gcs), ("api", ep.api)):
            local, _ = instance_ports(INSTANCE)[name]
            fuzzer = Client(target=("127.0.0.1", local))
            senders.append(fuzzer)
            before = ls.link.stats.rx_datagrams
            for k in range(0, len(frames), 100):
                for data in frames[k : k + 100]:
                    fuzzer.send_raw(data)
                deadline = time.monotonic() + 5.0  # let the endpoint keep up (bounded)
                while ls.link.stats.rx_datagrams - before < k + 100 - 50:
                    assert time.monotonic() < deadline, "endpoint stopped reading"
                    assert not loop.errors, loop.errors
                    time.sleep(0.002)
            st = ls.link.stats
            assert st.rx_datagrams - before >= N_FRAMES * 0.99
            assert st.rx_bad > 1000 and st.rx_unknown > 100
        assert not loop.errors, loop.errors
        assert loop._thread.is_alive()
        # still answering on both links, to a fresh client
        for name in ("gcs", "api"):
            local, _ = instance_ports(INSTANCE)[name]
            c = Client(target=("127.0.0.1", local))
            senders.append(c)
            c.mav.param_request_read_send(SYSID, 1, b"MIS_TAKEOFF_ALT", -1)
            pv = c.recv("PARAM_VALUE", lambda m: m.param_id == "MIS_TAKEOFF_ALT", 5.0)
            assert pv is not None, name
            c.mav.command_long_send(SYSID, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, 148, 0, 0, 0, 0, 0, 0)
            assert c.recv("AUTOPILOT_VERSION", timeout=5.0) is not None, name
            assert c.recv("HEARTBEAT", timeout=3.0) is not None, name
    finally:
        loop.stop()
        for s in senders:
            s.close()
        ep.close()
    assert not loop.errors, loop.errors
