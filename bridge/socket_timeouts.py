"""Kernel-side socket timeouts: a blocking socket whose receive and send give up after a
time (SO_RCVTIMEO / SO_SNDTIMEO, Linux socket(7)), raising BlockingIOError then.

Python's own timeout (``settimeout``) waits in poll() before every receive and send, two
system calls where the kernel's timeout needs one; the per-step links use these instead.
"""

from __future__ import annotations

import socket
import struct


def timeval(seconds: float) -> bytes:
    """A struct timeval for SO_RCVTIMEO / SO_SNDTIMEO, at least 1 us (0 would mean forever)."""
    usec = max(1, int(round(seconds * 1e6)))
    return struct.pack("@ll", usec // 1_000_000, usec % 1_000_000)


def set_kernel_timeouts(sock: socket.socket, recv_s: float, send_s: float) -> None:
    """Make ``sock`` blocking, its receives giving up after ``recv_s`` and its sends after
    ``send_s`` (BlockingIOError) in the kernel: one system call per receive or send."""
    sock.setblocking(True)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVTIMEO, timeval(recv_s))
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDTIMEO, timeval(send_s))
