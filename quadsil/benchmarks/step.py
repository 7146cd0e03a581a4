"""``quadsil bench step``: the per-step hot functions of a lockstep flight, timed in one process.

What one 4 ms step of ``quadsil fly`` runs in each of its processes: the vehicle's physics
step (iris, the paper's disturbance, at hover) and HIL encoding, the autopilot's parse of those
frames, its compiled kernels (estimator, attitude and rate control, allocation) and its
flight-core step with and without its MAVLink endpoint's poll and streams (real UDP sockets of
a free instance, ``_endpoint_cases``), the node's ODOMETRY decode and state, CSV row and
controller evaluation, a MAVLink CRC, and one UDP datagram to a listener and to a closed port.
Each is the median over ``--repeat`` blocks of ``--calls`` calls, in microseconds and per
millisecond of the host loop (``host_loop_s``, quadsil/benchmarks/common.py). Fifteen have
their baseline in the same process (``PAIRS``): the vehicle's log row packed against numpy's
assignment, its step through the compiled air step (vehicle/air_step.py) against the chain
step by step, the compiled HIL packers against pymavlink's ``send``, the compiled RK4 step and
the four autopilot kernels against their interpreted source (``.py_func``), the ground contact
step against its interpreted source, ``mavlink_crc`` against pymavlink's ``x25crc``, the
HIGHRES_IMU packer against pymavlink's message, the SET_ATTITUDE_TARGET record against
pymavlink's parse, and the node's three (``_node_cases``). In a flight each costs about twice
its figure here: every step wakes the process up with its caches cold (bench/README.md).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

from quadsil.benchmarks.common import add_json_option, host_loop_s, write_json_atomic


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("step", help="the per-step hot functions of a lockstep flight in one "
                       "process (vehicle physics, HIL codec, ODOMETRY)")
    p.add_argument("--calls", type=int, default=200, help="calls per timed block")
    p.add_argument("--repeat", type=int, default=15, help="timed blocks (the median is given)")
    add_json_option(p)
    p.set_defaults(func=run)


def _time(fn: Callable[[], object], calls: int, repeat: int,
          before: Callable[[], None] | None = None) -> float:
    """Median microseconds per call of ``fn`` over ``repeat`` blocks of ``calls`` calls
    (``before`` runs untimed ahead of each block)."""
    blocks = []
    for _ in range(repeat):
        if before is not None:
            before()
        t0 = time.perf_counter()
        for _ in range(calls):
            fn()
        blocks.append((time.perf_counter() - t0) / calls * 1e6)
    return statistics.median(blocks)


def _cases() -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """name -> (one call, what to run before each block)."""
    from pymavlink.dialects.v20 import common as mavlink2

    from quadsil.bridge.mavlink.mavlink_v2 import mavlink_crc
    from quadsil.bridge.offboard.odometry import fast_odometry, state_from_odometry
    from quadsil.bridge.simulator_link.hil_codec import HilParser
    from quadsil.bridge.simulator_link.hil_messages import HilEncoder
    from quadsil.vehicle.disturbances import parse_disturbance_spec
    from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe
    from quadsil.vehicle.rigid_body import rk4_free_step

    iris = flight_airframe("iris")
    vehicle = FlightVehicle(FlightVehicleConfig(airframe=iris, seed=0),
                            disturbance=parse_disturbance_spec("paper"))
    chained = FlightVehicle(FlightVehicleConfig(airframe=iris, seed=0),
                            disturbance=parse_disturbance_spec("paper"),
                            external_wrench=lambda _t: ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0)))
    hover_w = iris.hover_speed_rad_s()
    u = iris.hover_command()
    commands = (u, u, u, u)

    def hover() -> None:  # open loop: back to hover in the air before each block
        for v in (vehicle, chained):
            v.set_pose((0.0, 0.0, 10.0), (1.0, 0.0, 0.0, 0.0), rotor_speed_rad_s=[hover_w] * 4)

    hover()
    encoder = HilEncoder(vehicle, 1)

    def encode() -> bytes:
        encoder.sensor(vehicle.time_us, vehicle.frame)
        encoder.groundtruth(vehicle.time_us)
        return encoder.take()

    sensor_msg, truth_msg = _pymavlink_pair(encode(), mavlink2)
    ref_mav = mavlink2.MAVLink(_Discard(), srcSystem=1, srcComponent=200)

    def encode_pymavlink() -> None:
        ref_mav.send(sensor_msg)
        ref_mav.send(truth_msg)

    frames = encode()
    parser = HilParser()
    body = vehicle.body
    rk4_args = (*body.x, 0.1, -0.1, 15.0, 0.05, -0.05, 0.1 - iris.gravity_m_s2, 0.01, -0.01,
                0.002, 0.001, 0.004, body.consts)  # fmt: skip
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    odometry = mavlink2.MAVLink_odometry_message(
        123_456_789, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD, 1.0, 2.0, -3.0,
        [0.99, 0.01, 0.02, 0.1], 0.1, 0.2, 0.3, 0.01, 0.02, 0.03, [float("nan")] * 21,
        [float("nan")] * 21, 0, 0, 0).pack(mav)  # fmt: skip
    header_and_payload = frames[1:frames[1] + 10]

    def x25() -> int:
        c = mavlink2.x25crc(header_and_payload)
        c.accumulate(bytes((107,)))
        return c.crc

    contact = _contact_cases(iris)
    cases = {
        "vehicle: FlightVehicle.step": (lambda: vehicle.step(0.004, commands, True), hover),
        "vehicle: FlightVehicle.step, step by step": (
            lambda: chained.step(0.004, commands, True), hover),
        "vehicle: RigidBody.step": (lambda: body.step(0.004, (0.1, -0.1, 15.0), (0.05, -0.05, 0.1),
                                                      (0.01, -0.01, 0.002), 0.001), None),
        "vehicle: RK4 step, compiled": (lambda: rk4_free_step(*rk4_args), None),
        "vehicle: RK4 step, interpreted": (lambda: rk4_free_step.py_func(*rk4_args), None),
        "vehicle: HIL encode (sensor + truth)": (encode, None),
        "vehicle: pymavlink send (the same)": (encode_pymavlink, None),
        "autopilot: HIL parse (sensor + truth)": (lambda: parser.feed(frames), None),
        "node: ODOMETRY decode + state": (
            lambda: state_from_odometry(fast_odometry(odometry)), None),
        "mavlink_crc (one HIL_SENSOR)": (lambda: mavlink_crc(header_and_payload, 107), None),
        "pymavlink x25crc (the same)": (x25, None),
        **contact,
    }
    return {**cases, **_autopilot_cases(), **_stream_cases(), **_setpoint_cases(),
            **_node_cases(), **_log_row_cases(), **_endpoint_cases()}


def _log_row_cases() -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """One row of the vehicle's steps log (30 numbers from the state, the IMU and the
    commands, as ``RunRecorder`` gives them): packed into the chunk's array
    (runtime/vehicle_run.py ``_Table.add``), and numpy's assignment of the row, its old path.
    Every block starts at the chunk's first row; the chunk never fills, so nothing is
    written."""
    import tempfile

    import numpy as np

    from quadsil.runtime.vehicle_run import STEP_COLUMNS, _Table

    rows = 1 << 16
    table = _Table(Path(tempfile.gettempdir()), "steps", STEP_COLUMNS, rows)
    buf = np.zeros((rows, len(STEP_COLUMNS)))
    x = [0.1, -0.2, 2.0, 0.5, -0.1, 0.02, 0.999, 0.01, -0.02, 0.03, 0.1, -0.2, 0.3]
    w = np.array([900.0, 910.0, 905.0, 903.0])
    a, g, c = (0.1, -0.2, 9.8), (0.01, -0.02, 0.003), [0.55, 0.56, 0.55, 0.54]
    at = [0]

    def row() -> tuple:
        wl = w.tolist()
        return (15_004_000, *x, wl[0], wl[1], wl[2], wl[3], 0, *a, *g, c[0], c[1], c[2], c[3],
                1.0)

    def assign() -> None:
        buf[at[0]] = row()
        at[0] += 1

    def restart() -> None:
        table.n = at[0] = 0

    packed, assigned = PAIRS["log row"]
    return {packed: (lambda: table.add(row()), restart), assigned: (assign, restart)}


def _node_cases() -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """The offboard node's compiled steps, each beside its baseline: the ODOMETRY -> 12-state
    conversion against its source interpreted over bridge/frames.py's interpreted conversions,
    a CSV row of 100 numbers against Python's %-format of it, and the controller's evaluation
    (RFBL + NHDO) against its source interpreted (its four kernels called one by one)."""
    import math

    import numpy as np

    from quadsil.bridge.offboard import odometry
    from quadsil.bridge.offboard.csv_row_text import csv_row_g9, row_buffer
    from quadsil.bridge.offboard.offboard_node import NodeConfig, OffboardNode
    from quadsil.control.discrete import evaluate_law

    state_py = odometry.interpreted_odometry_state12()
    odo = (0.999, 0.01, -0.02, 0.03, 1.2, -0.4, -1.0, 0.3, -0.1, 0.05, 0.02, -0.01, 0.1, True,
           np.zeros(12))
    rng = np.random.default_rng(0)
    values = [12.004, 15_004_000, 3, *rng.normal(0.0, 5.0, 90).tolist(), *[math.nan] * 7]
    fmt, row, text = ",".join(["%.9g"] * len(values)) + "\n", np.array(values), row_buffer(100)
    law = OffboardNode(NodeConfig()).controller.law  # quadsil fly's controller, reset; no socket
    x12, r12 = np.full(12, 0.01), np.zeros(law._r.shape[0])
    law_args = (int(law.kind), int(law.observer), int(law.reading), x12, r12, law.cs, law.ob,
                law._obs_gains, law._gains, law._p, law._opts, law._frozen_index,
                law._frozen_slot_index, law._x, law._r, law._dhat, law._angles, law._u,
                law._csdot, law._obdot, law._acc)  # fmt: skip
    cases: dict[str, tuple[Callable[[], object], Callable[[], None] | None]] = {}
    for key, compiled_call, baseline_call in (
            ("ODOMETRY state", lambda: odometry.odometry_state12(*odo), lambda: state_py(*odo)),
            ("CSV row", lambda: csv_row_g9(row, text), lambda: fmt % tuple(values)),
            ("law evaluate", lambda: evaluate_law(*law_args),
             lambda: evaluate_law.py_func(*law_args))):  # fmt: skip
        compiled, baseline = PAIRS[key]
        cases[compiled], cases[baseline] = (compiled_call, None), (baseline_call, None)
    return cases


def _stream_cases() -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """The autopilot's HIGHRES_IMU stream (50 Hz on the onboard link): packed straight into
    its payload, and built as pymavlink's message and packed (the path of the rare streams)."""
    from types import SimpleNamespace

    from quadsil.autopilot.mavlink.streams import MSG_ID, StreamBuilder
    from quadsil.autopilot.mavlink.udp_link import payload_of

    sb = StreamBuilder(uid_base=1, unix_epoch_start_usec=0)
    mid = MSG_ID["HIGHRES_IMU"]
    snap = SimpleNamespace(time_usec=123_456_789, accel_frd_m_s2=(0.1, -0.2, -9.8),
                           gyro_frd_rad_s=(0.01, -0.02, 0.003), mag_frd_gauss=(0.21, 0.01, 0.42),
                           abs_pressure_hpa=954.6, temperature_c=20.0)  # fmt: skip
    packed, built = PAIRS["HIGHRES_IMU"]
    return {packed: (lambda: sb.packer(mid)(snap), None),
            built: (lambda: payload_of(sb.build(mid, snap)), None)}


def _setpoint_cases() -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """The node's SET_ATTITUDE_TARGET (one per ODOMETRY) as the autopilot's link reads it:
    into its record (autopilot/mavlink/set_attitude_target.py), and by pymavlink's parser."""
    from pymavlink.dialects.v20 import common as mavlink2

    from quadsil.autopilot.mavlink.set_attitude_target import decode_attitude_target
    from quadsil.bridge.offboard.attitude_target import attitude_target_frame

    frame = attitude_target_frame(mavlink2.MAVLink(None, 255, 191), 15_004_000,
                                  (0.998, 0.03, -0.01, 0.05), 0.62, 1, 1)
    parser = mavlink2.MAVLink(None)
    record, pymavlink = PAIRS["SET_ATTITUDE_TARGET"]
    return {record: (lambda: decode_attitude_target(parser, frame), None),
            pymavlink: (lambda: parser.parse_buffer(frame), None)}


def _contact_cases(iris) -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """The ground contact step of a tilted, sliding touchdown (every block from the same
    state): compiled, and as ``RigidBody.step_with_wrench`` over the interpreted source of
    the contact wrench and anchors (``.py_func``)."""
    import numpy as np

    from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig
    from quadsil.vehicle.ground import anchor_feet, contact_wrench

    v = FlightVehicle(FlightVehicleConfig(airframe=iris, seed=0))
    body, ground = v.body, v.ground
    f_b, a_ext, tau = (0.0, 0.0, 0.9 * iris.mass_kg * iris.gravity_m_s2), (0.0,) * 3, (0.0,) * 3

    def touchdown() -> None:
        body.set_state((0.0, 0.0, 0.002), (0.3, -0.2, -0.3), (0.998, 0.04, -0.03, 0.02),
                       (0.2, -0.1, 0.3))
        ground.release()

    def wrench(s):
        return contact_wrench.py_func(*s, ground.feet_array, ground.anchor_xy, ground.anchored,
                                      ground.contact_params)

    def anchors(x) -> None:
        anchor_feet.py_func(np.asarray(x), ground.feet_array, ground.anchor_xy, ground.anchored,
                            ground.contact_params, False)

    n = ground.substeps(0.004)
    return {
        "vehicle: ground contact step, compiled": (
            lambda: ground.step_in_contact(body, 0.004, f_b, a_ext, tau, 0.01), touchdown),
        "vehicle: ground contact step, interpreted": (
            lambda: body.step_with_wrench(0.004, f_b, a_ext, tau, 0.01, wrench, n, anchors),
            touchdown),
    }


#: name: (the case, its baseline in the same process), whose ratio is the speed-up printed.
PAIRS = {
    "vehicle air step": ("vehicle: FlightVehicle.step",
                         "vehicle: FlightVehicle.step, step by step"),
    "HIL encode": ("vehicle: HIL encode (sensor + truth)", "vehicle: pymavlink send (the same)"),
    "rk4": ("vehicle: RK4 step, compiled", "vehicle: RK4 step, interpreted"),
    "ground contact": ("vehicle: ground contact step, compiled",
                       "vehicle: ground contact step, interpreted"),
    "estimator": ("autopilot: estimator step, compiled", "autopilot: estimator step, interpreted"),
    "attitude": ("autopilot: attitude control, compiled",
                 "autopilot: attitude control, interpreted"),
    "rate control": ("autopilot: rate control, compiled",
                     "autopilot: rate control, interpreted"),
    "allocation": ("autopilot: allocation, compiled", "autopilot: allocation, interpreted"),
    "mavlink_crc": ("mavlink_crc (one HIL_SENSOR)", "pymavlink x25crc (the same)"),
    "HIGHRES_IMU": ("autopilot: HIGHRES_IMU payload, packed",
                    "autopilot: HIGHRES_IMU via pymavlink"),
    "SET_ATTITUDE_TARGET": ("autopilot: SET_ATTITUDE_TARGET record",
                            "autopilot: SET_ATTITUDE_TARGET by pymavlink"),
    "ODOMETRY state": ("node: ODOMETRY state, compiled", "node: ODOMETRY state, interpreted"),
    "CSV row": ("node: CSV row of 100, compiled", "node: CSV row of 100, Python %-format"),
    "law evaluate": ("node: RFBL+NHDO evaluate, one call",
                     "node: RFBL+NHDO evaluate, kernel by kernel"),
    "log row": ("vehicle: log row of 30, packed", "vehicle: log row of 30, numpy assignment"),
}


def _autopilot_cases() -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """The autopilot's compiled kernels near hover, each beside its interpreted source."""
    import numpy as np

    from quadsil.autopilot.flight.attitude_control import rate_setpoint
    from quadsil.autopilot.flight.control_allocator import RotorGeometry, allocate, mix_matrix
    from quadsil.autopilot.flight.estimator_step import attitude_and_predict
    from quadsil.autopilot.flight.rate_control import RateControl, rate_torque

    att, xh, xv = np.zeros(9), np.zeros((3, 2)), np.zeros((4, 1))
    est_args = (att, xh, xv, True, 0.004, 0.999, 0.01, -0.02, 0.03, 0.1, -0.2, -9.8, 0.01,
                -0.02, 0.003, True, 0.21, 0.01, 0.42, True, True, 0.07, 0.4, 0.02, 0.3, 2.0,
                0.4, 0.02)  # fmt: skip
    att_args = (0.999, 0.01, -0.02, 0.03, 0.998, 0.03, -0.01, 0.05, 0.1, 6.5, 6.5, 2.8, 0.4,
                3.84, 3.84, 3.49)  # fmt: skip
    alloc_args = (np.ascontiguousarray(mix_matrix(RotorGeometry())), 0.05, -0.08, 0.02, 0.62)
    rc = RateControl()
    rate_args = (rc.state, rc._gains_array(), 30.0, 0.01, -0.02, 0.03, 0.05, 0.01, -0.02,
                 0.004, False, False, False, False, False, False, False)  # fmt: skip
    cases: dict[str, tuple[Callable[[], object], Callable[[], None] | None]] = {}
    for key, fn, args in (("estimator", attitude_and_predict, est_args),
                          ("attitude", rate_setpoint, att_args),
                          ("rate control", rate_torque, rate_args),
                          ("allocation", allocate, alloc_args)):  # fmt: skip
        compiled, interpreted = PAIRS[key]
        cases[compiled] = (lambda f=fn, a=args: f(*a), None)
        cases[interpreted] = (lambda f=fn.py_func, a=args: f(*a), None)
    return cases


def _endpoint_cases() -> dict[str, tuple[Callable[[], object], Callable[[], None] | None]]:
    """The autopilot's flight-core step (a sample at rest) alone and followed by its MAVLink
    endpoint's poll as in ``quadsil fly`` (offboard lockstep: the API link sends ODOMETRY on
    every step with the node's other streams off; the GCS link streams PX4's defaults to UDP
    14550, where nothing listens without a ground station), then without the GCS link's
    streams, then without ODOMETRY too: the differences are what the streams cost. Real UDP
    sockets of a free instance; the API link's datagrams go to a socket bound where the node
    would be, emptied before each block. Last, one datagram sent to a listening socket and to
    a port nothing listens on (the kernel answers that one with an ICMP error)."""
    import socket

    from quadsil.autopilot.flight.core import FlightCore
    from quadsil.autopilot.flight.params import ParamStore
    from quadsil.autopilot.mavlink.endpoint import MavlinkEndpoint
    from quadsil.autopilot.mavlink.streams import DEFAULT_RATES_HZ, MSG_ID, LinkMode
    from quadsil.benchmarks.fly import _free_instance
    from quadsil.bridge.offboard.offboard_node import NodeConfig
    from quadsil.model.port_layout import api_remote_port

    instance = _free_instance()
    if instance is None:
        print("bench step: no free autopilot instance (ports 18570+i, 14580+i, 14540+i in "
              "use): the endpoint rows are left out", file=sys.stderr)
        return {}
    params = ParamStore(instance, None)  # not persisted: nothing written
    core = FlightCore(params, instance)
    endpoint = MavlinkEndpoint(core, params, instance, offboard_lockstep=True)
    client = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    client.bind(("127.0.0.1", api_remote_port(instance)))
    client.setblocking(False)
    now = [1_000_000]

    def core_step() -> None:
        now[0] += 4000
        core.on_sensor(now[0], (0.01, -0.02, -9.81), (0.001, 0.002, -0.001), (0.21, 0.01, 0.42),
                       954.6, 20.0)  # fmt: skip

    def step_and_poll() -> None:
        core_step()
        endpoint.poll(now[0])

    for _ in range(100):
        step_and_poll()
    gcs_streams = DEFAULT_RATES_HZ[LinkMode.NORMAL]

    def streams(gcs: bool, odometry: bool):
        def before() -> None:
            for msg_id in NodeConfig().disable_streams:
                endpoint.set_message_interval(endpoint.api, msg_id, -1)
            endpoint.set_message_interval(endpoint.api, MSG_ID["ODOMETRY"],
                                          4000 if odometry else -1)
            for msg_id in gcs_streams:
                endpoint.set_message_interval(endpoint.gcs, msg_id, 0 if gcs else -1)
            empty_client()
        return before

    def empty_client() -> None:
        try:
            while True:
                client.recv(65536)
        except BlockingIOError:
            pass

    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sender.bind(("127.0.0.1", 0))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as gone:
        gone.bind(("127.0.0.1", 0))
        closed = gone.getsockname()  # free again once closed
    datagram = bytes(250)
    return {
        "autopilot: flight core step": (core_step, None),
        "autopilot: + endpoint poll (fly's streams)": (step_and_poll, streams(True, True)),
        "autopilot: + poll without the GCS streams": (step_and_poll, streams(False, True)),
        "autopilot: + poll without any stream": (step_and_poll, streams(False, False)),
        "link: UDP datagram to a listener": (
            lambda: sender.sendto(datagram, client.getsockname()), empty_client),
        "link: UDP datagram to a closed port": (lambda: sender.sendto(datagram, closed), None),
    }


class _Discard:
    """A file-like sink that drops what pymavlink writes."""

    def write(self, _data: bytes) -> None:
        pass


def _pymavlink_pair(frames: bytes, mavlink2):
    """pymavlink's HIL_SENSOR and HIL_STATE_QUATERNION messages decoded from ``frames``."""
    parser = mavlink2.MAVLink(None)
    sensor, truth = parser.parse_buffer(frames)
    return sensor, truth


def run(args: argparse.Namespace) -> int:
    cases = _cases()
    loop_ms = host_loop_s() * 1e3
    results: dict[str, dict[str, float]] = {}
    print(f"{'function':<42}{'us/call':>9}{'us per host-loop ms':>21}")
    for name, (fn, before) in cases.items():
        us = _time(fn, args.calls, args.repeat, before)
        results[name] = {"us": us, "us_per_loop_ms": us / loop_ms}
        print(f"{name:<42}{us:>9.2f}{us / loop_ms:>21.3f}")
    speedups = {key: results[py]["us"] / results[jit]["us"] for key, (jit, py) in PAIRS.items()}
    print("against the baseline in the same process: "
          + ", ".join(f"{key} {r:.1f}x" for key, r in speedups.items()))
    print(f"host: a 3 M-iteration Python loop took {loop_ms / 1e3:.3f} s (about 0.075 s at "
          "this project's host's usual speed)")
    if args.json is not None:
        write_json_atomic(args.json, {"functions": results, "host_loop_s": loop_ms / 1e3,
                                      "speedups": speedups})
    return 0
