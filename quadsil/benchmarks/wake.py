"""``quadsil bench wake``: what one message exchange between two processes costs on this host.

Every link of a lockstep step has the same shape: a process sends a datagram and sleeps in a
blocking receive until the answer wakes it. Here two processes bounce one ODOMETRY frame over
loopback UDP ``--bounces`` times and say what each side spends per bounce (thread CPU) and the
wall time of a round trip: the cost of the exchange itself, beside a send and a receive within
one process where nothing sleeps (the system calls alone). Then the woken side also does the
offboard node's work for the sample before it answers (ODOMETRY decode and state, the
reference, the RFBL+NHDO setpoint and its SET_ATTITUDE_TARGET frame: what the node does before
its answer leaves), and that work is timed in a hot loop in the same process too; their ratio
is what being woken costs the work itself (caches and the CPU's state after the sleep).
bench/README.md ("Where a step's time goes") has the figures and their reading.
"""

from __future__ import annotations

import argparse
import os
import socket
import time
from collections.abc import Callable

from quadsil.benchmarks.common import add_json_option, host_loop_s, write_json_atomic
from quadsil.runtime.errors import UsageError

#: Seconds a side waits for the other before it gives up (a dead peer must not hang the run).
PEER_TIMEOUT_S = 10.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("wake", help="the cost of one message exchange between two processes "
                       "(loopback UDP), bare and with the offboard node's per-sample work")
    p.add_argument("--bounces", type=int, default=5000, help="round trips per measure")
    add_json_option(p)
    p.set_defaults(func=run)


def node_sample_work() -> tuple[bytes, Callable[[bytes], bytes]]:
    """(an ODOMETRY frame, the node's work on such a frame up to its answer's bytes), for a
    node built as ``quadsil fly`` builds it (controller reset, no socket)."""
    from pymavlink.dialects.v20 import common as mavlink2

    from quadsil.bridge import frames
    from quadsil.bridge.offboard.attitude_target import attitude_target_frame
    from quadsil.bridge.offboard.odometry import fast_odometry, state_from_odometry
    from quadsil.bridge.offboard.offboard_node import NodeConfig, OffboardNode

    node = OffboardNode(NodeConfig())
    odometry = mavlink2.MAVLink_odometry_message(
        15_004_000, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, 0.1, 0.2, -2.0,
        [0.999, 0.01, -0.02, 0.03], 0.1, 0.0, -0.1, 0.01, 0.02, 0.0, [float("nan")] * 21,
        [float("nan")] * 21, 0, 0, 100)  # fmt: skip
    frame = bytes(odometry.pack(mavlink2.MAVLink(None, 1, 1)))
    law, reference, mav = node.law, node.reference, node.mav
    law.start(state_from_odometry(fast_odometry(frame)).x12)
    clock = [1.0]

    def work(data: bytes) -> bytes:
        sample = state_from_odometry(fast_odometry(data))
        clock[0] += 0.004
        sp = law.update(clock[0], sample.x12, reference.vector(clock[0]))
        q = frames.quat_enu_flu_to_ned_frd_wxyz(*frames.quat_from_euler_zyx_wxyz(
            *sp.attitude_rad))
        return attitude_target_frame(mav, sample.time_usec, q, sp.thrust_norm, 1, 1)

    return frame, work


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(PEER_TIMEOUT_S)
    return s


def bounce(frame: bytes, bounces: int, work: Callable[[bytes], bytes] | None) -> dict:
    """``bounces`` round trips of ``frame`` to a forked process that answers each (after
    ``work(frame)`` when given): each side's thread CPU per bounce and the wall per round
    trip, in microseconds."""
    here, there = _udp(), _udp()
    report_r, report_w = os.pipe()
    pid = os.fork()
    if pid == 0:  # the woken side
        status = 1
        try:
            here.close()
            peer = None
            c0 = time.thread_time()
            for _ in range(bounces):
                data, peer = there.recvfrom(2048)
                there.sendto(work(data) if work is not None else data, peer)
            cpu = (time.thread_time() - c0) / bounces * 1e6
            os.write(report_w, f"{cpu!r}".encode())
            status = 0
        finally:
            os._exit(status)
    try:
        os.close(report_w)
        addr = there.getsockname()
        there.close()
        c0, t0 = time.thread_time(), time.perf_counter()
        for _ in range(bounces):
            here.sendto(frame, addr)
            here.recvfrom(2048)
        wall = (time.perf_counter() - t0) / bounces * 1e6
        cpu = (time.thread_time() - c0) / bounces * 1e6
        report = os.read(report_r, 64)
    finally:
        os.close(report_r)
        here.close()
        _, status = os.waitpid(pid, 0)
    if status != 0 or not report:
        raise RuntimeError("the answering process failed")
    return {"sender_cpu_us": cpu, "woken_cpu_us": float(report), "round_trip_us": wall}


def no_sleep_us(frame: bytes, sends: int) -> float:
    """Thread CPU of one send and one receive of ``frame`` within this process (the datagram
    is there when it is read: the exchange's system calls without the sleep and the wake-up)."""
    a, b = _udp(), _udp()
    try:
        addr = b.getsockname()
        c0 = time.thread_time()
        for _ in range(sends):
            a.sendto(frame, addr)
            b.recvfrom(2048)
        return (time.thread_time() - c0) / sends * 1e6
    finally:
        a.close()
        b.close()


def _hot_us(frame: bytes, work: Callable[[bytes], bytes], calls: int) -> float:
    """Thread CPU per call of ``work(frame)`` called back to back (its caches warm)."""
    work(frame)
    c0 = time.thread_time()
    for _ in range(calls):
        work(frame)
    return (time.thread_time() - c0) / calls * 1e6


def run(args: argparse.Namespace) -> int:
    if args.bounces < 1:
        raise UsageError("--bounces must be at least 1")
    print("building the offboard node (its compiled kernels load) ...", flush=True)
    frame, work = node_sample_work()
    loop_s = host_loop_s()
    bare = bounce(frame, args.bounces, None)
    unslept = no_sleep_us(frame, args.bounces)
    hot = _hot_us(frame, work, args.bounces)
    loaded = bounce(frame, args.bounces, work)
    woken_work = loaded["woken_cpu_us"] - bare["woken_cpu_us"]
    print(f"bare exchange: {bare['sender_cpu_us']:.1f} us CPU sender, "
          f"{bare['woken_cpu_us']:.1f} us CPU answering side per bounce; "
          f"round trip {bare['round_trip_us']:.1f} us wall; a send and a receive in one "
          f"process, without sleeping: {unslept:.1f} us CPU")
    print(f"with the node's work: answering side {loaded['woken_cpu_us']:.1f} us CPU per "
          f"bounce, round trip {loaded['round_trip_us']:.1f} us wall")
    print(f"the node's work: {hot:.1f} us in a hot loop, {woken_work:.1f} us when woken "
          f"for it ({woken_work / hot:.2f}x)")
    print(f"host: a 3 M-iteration Python loop took {loop_s:.3f} s (about 0.075 s at this "
          "project's host's usual speed)")
    if args.json is not None:
        write_json_atomic(args.json, {"bounces": args.bounces, "bare": bare,
                                      "no_sleep_us": unslept, "work": loaded,
                                      "work_hot_us": hot, "work_woken_us": woken_work,
                                      "woken_over_hot": woken_work / hot,
                                      "host_loop_s": loop_s})
    return 0
