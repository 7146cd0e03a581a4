"""The offboard node's fast paths (for speed) give exactly what pymavlink gives.

``fast_odometry`` decodes the 250 Hz ODOMETRY without pymavlink's byte-by-byte parser; the
setpoint is packed with ``struct`` and framed by ``mavlink_v2.frame_payload_v2`` instead of
``MAVLink.send``; CSV rows are filled (``fill_log_row``) and formatted (``csv_row_g9``,
Python's %-format where it refuses) compiled; the state conversion is
compiled (``odometry_state12``). Each is checked against the
general path it replaces, and the fast decoder must refuse (None: pymavlink then parses it)
anything but one good unsigned ODOMETRY frame.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from decimal import ROUND_FLOOR, Decimal

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.bridge import frames
from quadsil.bridge.offboard.csv_row_text import csv_row_g9, row_buffer
from quadsil.bridge.offboard.logs import (
    NAN_AXES,
    NAN_CONTROLLER_STATE,
    NAN_INPUTS,
    NAN_OBSERVER_STATE,
    NAN_SETPOINT,
    CsvLog,
    fill_log_row,
    log_columns,
    log_row,
)
from quadsil.bridge.offboard.odometry import (
    fast_odometry,
    interpreted_odometry_state12,
    odometry_state12,
)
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


def test_compiled_odometry_state_is_its_interpreted_source_bit_for_bit():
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
    compiled = []
    for c in cases:
        x = np.full(12, -7.0)  # what a refused sample leaves
        compiled.append((*odometry_state12(*c, x), x))
    interpreted = interpreted_odometry_state12()
    called = [interpreted.__globals__[n] for n in interpreted.__code__.co_names
              if callable(interpreted.__globals__.get(n))]  # fmt: skip
    frame_fns = [v for v in vars(frames).values() if callable(v)]
    assert len(called) == 6 and all(any(f is g for g in frame_fns) for f in called), called
    usable = 0
    for c, (ok, *q, x) in zip(cases, compiled, strict=True):
        x_ref = np.full(12, -7.0)
        ok_ref, *q_ref = interpreted(*c, x_ref)
        assert ok == ok_ref, c
        assert x.tobytes() == x_ref.tobytes(), c  # refused: untouched in both
        if ok:
            usable += 1
            assert q == q_ref, c
    assert 2000 < usable < 3000  # both outcomes were exercised


#: The storm of the test below, in a process of its own (a stray SIGINT must not reach the
#: test runner): the kinds of exception that came out of ``state_from_odometry``, as JSON.
_SIGNAL_STORM = """
import json, os, signal, sys, threading, time
from pymavlink.dialects.v20 import common as M
from quadsil.bridge.offboard.odometry import fast_odometry, state_from_odometry
msg = fast_odometry(M.MAVLink_odometry_message(
    1000, M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, 1.0, 2.0, -3.0, [0.9, 0.1, 0.3, 0.3],
    0.1, 0.2, 0.3, 0.01, 0.02, 0.03, [0.0] * 21, [0.0] * 21, 0, 0, 0).pack(M.MAVLink(None, 1, 1)))
assert state_from_odometry(msg) is not None
HERE = sys._getframe().f_code
def interrupt(signum, frame):  # raises only inside the conversion's calls, as fly's may
    if frame.f_code is not HERE:
        raise KeyboardInterrupt
stop = threading.Event()
def pinger():
    while not stop.is_set():
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.0003)
signal.signal(signal.SIGINT, signal.SIG_IGN)
threading.Thread(target=pinger, daemon=True).start()
signal.signal(signal.SIGINT, interrupt)
kinds, end = {}, time.monotonic() + 1.5
while time.monotonic() < end:
    try:
        for _ in range(1000):
            state_from_odometry(msg)
    except BaseException as exc:
        kinds[type(exc).__name__] = kinds.get(type(exc).__name__, 0) + 1
signal.signal(signal.SIGINT, signal.SIG_IGN)
stop.set()
print(json.dumps(kinds))
"""


def test_a_signal_during_the_state_conversion_stays_a_keyboard_interrupt():
    """``quadsil fly``'s signal handler raises KeyboardInterrupt wherever the node is; numba
    boxing a returned tuple that held an array turned about 7 % of those raised during
    ``state_from_odometry`` into a SystemError (a "quadsil defect" instead of the clean stop).
    Hundreds of interrupts (SIGINT every 0.3 ms from a thread for 1.5 s), none of them
    anything but KeyboardInterrupt."""
    proc = subprocess.run([sys.executable, "-c", _SIGNAL_STORM], capture_output=True,
                          text=True, timeout=120, check=False)  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    kinds = json.loads(proc.stdout.strip().splitlines()[-1])
    assert set(kinds) == {"KeyboardInterrupt"} and kinds["KeyboardInterrupt"] > 100, kinds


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


def _g9_cases(rng: np.random.Generator) -> list[np.ndarray]:
    """Rows of 100: log-uniform magnitudes 1e-32..1e32 (some out of the compiled range),
    normal values, integers, three decimals, random bit patterns, nine-digit values with a
    half at the tenth digit (ties: refused), powers of ten and their neighbours, specials."""
    n = 100
    rows = [rng.choice([-1.0, 1.0], n) * 10.0 ** rng.uniform(-32.0, 32.0, n) for _ in range(300)]
    rows += [rng.normal(0.0, 3.0, n) for _ in range(300)]
    rows += [rng.integers(-(2**40), 2**40, n).astype(float) for _ in range(50)]
    rows += [np.round(rng.normal(0.0, 100.0, n), 3) for _ in range(50)]
    rows += [rng.integers(0, 2**64, n, dtype=np.uint64).view(np.float64) for _ in range(50)]
    rows += [(rng.integers(10**8, 10**9, n) + 0.5) * 10.0 ** rng.integers(-20, 20, n)
             for _ in range(10)]  # fmt: skip
    edge = [v for p in range(-31, 31) for x in (10.0**p,)
            for v in (x, np.nextafter(x, 0.0), np.nextafter(x, 2 * x), -x, 9.9999999995 * x,
                      1.0000000005 * x)]  # fmt: skip
    edge += [0.0, -0.0, math.nan, -math.nan, math.inf, -math.inf, 123456789.5, 0.5, 2.5,
             1e-4, 9.99999999e-5, 1e-5, 1e9, 999999999.4, 999999999.6, 5e-324, 1e308]
    rows += [np.array(edge[i : i + n]) for i in range(0, len(edge), n)]
    return rows + [np.array([v]) for v in edge]


def _needs_exact(v: float) -> bool:
    """Outside the compiled formatter's range, or, in exact decimal arithmetic, within 1e-5
    of a tie at the tenth significant digit (its refusal window is 1e-6 plus its error)."""
    if v != v or v == 0.0 or abs(v) == math.inf:
        return False
    a = abs(v)
    if not 1e-30 <= a < 1e30:
        return True
    d = Decimal(a)
    s = d.scaleb(8 - d.adjusted())  # the exact value scaled into [1e8, 1e9)
    return abs(s - s.to_integral_value(rounding=ROUND_FLOOR) - Decimal("0.5")) < Decimal("1e-5")


def test_compiled_csv_row_is_pythons_percent_9g_byte_for_byte():
    """``csv_row_g9`` writes the bytes of ``'%.9g' % v`` for every value it does not refuse;
    it refuses only values outside [1e-30, 1e30) or within its rounding window of a tie, so
    that normal flight rows are never refused."""
    rng = np.random.default_rng(11)
    out = row_buffer(100)
    formatted = refused_values = 0
    for row in _g9_cases(rng):
        n = csv_row_g9(row, out)
        values = row.tolist()
        if n < 0:  # refused: some value must be out of range or at a tie
            assert any(_needs_exact(v) for v in values), values
            refused_values += 1
            continue
        formatted += 1
        text = ",".join("%.9g" % v for v in values) + "\n"  # noqa: UP031 - CsvLog's old format
        assert out[:n].tobytes() == text.encode()
    assert formatted > 600 and refused_values > 50
    flight_like = np.concatenate(([12.004, 15_004_000.0, 3.0], rng.normal(0.0, 5.0, 90),
                                  [math.nan] * 7))  # fmt: skip
    assert csv_row_g9(flight_like, out) > 0


def test_csv_log_writes_the_same_bytes_on_either_path(tmp_path):
    """Rows the compiled formatter takes, rows it refuses (a tie, a tiny value) and rows of
    another shape give the file Python's %-format gives."""
    cols = tuple(f"c{k}" for k in range(4))
    rows = [[1.0, 15_004_000, 2, math.nan], [123456789.5, 1e-40, -0.0, 3.0],
            [np.float64(1 / 3), np.int64(7), math.inf, -math.inf], [1.0, 2.0]]  # fmt: skip
    log = CsvLog(tmp_path / "x.csv", cols)
    for r in rows:
        log.add(r)
    log.close()
    lines = (tmp_path / "x.csv").read_text().splitlines()
    assert lines[0] == ",".join(cols)
    assert lines[1:] == [",".join(f"{float(v):.9g}" for v in r) for r in rows]


@pytest.mark.parametrize("signed", [False, True])
def test_fast_path_only_without_signing(signed):
    node = OffboardNode(NodeConfig(instance=9), signing_key=bytes(32) if signed else None)
    assert node._fast_path is (not signed)


def test_a_compiled_row_is_the_row_of_log_row(tmp_path):
    """``fill_log_row`` + ``CsvLog.add_array`` write the bytes ``log_row`` + ``CsvLog.add``
    write, with a controller output and without one (its columns NaN); values that do not
    fill the row are refused, the row untouched."""
    from quadsil.control.discrete import DiscreteOutput
    from quadsil.control.laws import N_CONTROLLER_STATES, N_OBSERVER_STATES

    rng = np.random.default_rng(5)
    cols = log_columns()
    out = DiscreteOutput(t=1.25, thrust_n=14.7, phi_des_rad=0.01, theta_des_rad=-0.02,
                         psi_des_rad=0.3, d_hat=rng.normal(size=6), u=rng.normal(size=6),
                         controller_state=rng.normal(size=N_CONTROLLER_STATES),
                         observer_state=rng.normal(size=N_OBSERVER_STATES))  # fmt: skip
    r, x12, d = rng.normal(size=12), rng.normal(size=12), rng.normal(size=6)
    err, att, q = (0.1, -0.2, 0.03, -0.004), (0.01, -0.02, 0.3), (0.9, 0.1, -0.2, 0.3)
    general, compiled = CsvLog(tmp_path / "a.csv", cols), CsvLog(tmp_path / "b.csv", cols)
    row = np.empty(len(cols))
    for phase, o in ((3, out), (4, None)):
        general.add(log_row(1.25, 15_254_000, phase, r, x12, err, d, o, 0.62, q, att))
        sp, arrays = ((NAN_SETPOINT, (NAN_INPUTS, NAN_AXES, NAN_CONTROLLER_STATE,
                                      NAN_OBSERVER_STATE)) if o is None
                      else ((o.thrust_n, 0.62, *att, *q),
                            (o.u, o.d_hat, o.controller_state, o.observer_state)))  # fmt: skip
        u, d_hat, cs, ob = arrays
        assert fill_log_row(row, 1.25, 15_254_000, phase, r, x12, err, sp, u, d_hat, d, cs, ob)
        compiled.add_array(row)
    general.close()
    compiled.close()
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    before = row.copy()
    assert not fill_log_row(row, 1.25, 15_254_000, 3, r, x12, err, NAN_SETPOINT, NAN_INPUTS,
                            np.zeros(3), d, NAN_CONTROLLER_STATE, NAN_OBSERVER_STATE)
    assert np.array_equal(row, before, equal_nan=True)
