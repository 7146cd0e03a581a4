"""Kernel-side socket timeouts (bridge/socket_timeouts.py) and the offboard node's API socket,
which waits with them: real UDP sockets on loopback."""

from __future__ import annotations

import socket
import struct
import time

import pytest

from quadsil.bridge.offboard.offboard_node import API_WAIT_S, NodeConfig, OffboardNode
from quadsil.bridge.socket_timeouts import set_kernel_timeouts, timeval
from quadsil.model.reference_layout import Mission


def _seconds(raw: bytes) -> float:
    sec, usec = struct.unpack("@ll", raw)
    return sec + usec * 1e-6


@pytest.mark.parametrize(("seconds", "expected"), [
    (0.05, (0, 50_000)), (1.0, (1, 0)), (2.7500004, (2, 750_000)), (0.9999996, (1, 0)),
    (0.0, (0, 1)), (1e-9, (0, 1))])  # fmt: skip
def test_timeval_rounds_to_microseconds_and_never_means_forever(seconds, expected):
    assert struct.unpack("@ll", timeval(seconds)) == expected


def test_kernel_timeouts_give_up_in_one_blocking_call():
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rx, \
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:  # fmt: skip
        rx.bind(("127.0.0.1", 0))
        tx.bind(("127.0.0.1", 0))
        rx.settimeout(5.0)  # Python's own timeout, replaced
        set_kernel_timeouts(rx, 0.03, 0.2)
        assert rx.gettimeout() is None  # blocking: no poll() before each call
        size = len(timeval(0))
        assert _seconds(rx.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, size)) == \
            pytest.approx(0.03, abs=0.0045)  # the kernel keeps it in jiffies
        assert _seconds(rx.getsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, size)) == \
            pytest.approx(0.2, abs=0.0045)
        t0 = time.monotonic()
        with pytest.raises(BlockingIOError):
            rx.recvfrom(2048)
        waited = time.monotonic() - t0
        assert 0.02 <= waited < 1.0
        tx.sendto(b"sample", rx.getsockname())
        data, addr = rx.recvfrom(2048)
        assert data == b"sample" and addr == tx.getsockname()


def test_offboard_node_api_socket_waits_in_the_kernel():
    node = OffboardNode(NodeConfig(mission=Mission.CIRCLE, instance=9, log_path=None,
                                   tlog_path=None))  # fmt: skip
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        s.settimeout(1.0)
        node.open(s)
        try:
            assert s.gettimeout() is None
            raw = s.getsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, len(timeval(0)))
            assert _seconds(raw) == pytest.approx(API_WAIT_S, abs=0.0045)
            t0 = time.monotonic()
            node._pump()  # nothing comes: returns after the wait, no exception
            assert time.monotonic() - t0 >= 0.8 * API_WAIT_S
        finally:
            node.sock = None  # the test closes its socket
            node.close()
