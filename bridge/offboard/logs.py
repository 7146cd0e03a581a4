"""The offboard node's logs: the link's .tlog and the flight's CSV time series.

:class:`Tlog` stores every frame sent and received, each prefixed by its Unix time in
microseconds as a big-endian u64 (the format MAVProxy, QGroundControl and pymavlink read).
:class:`CsvLog` stores one row per state sample in flight, columns :func:`log_columns`, row
:func:`log_row`: reference (R_* slots), state (S_* slots, ENU / ZYX Euler), tracking errors,
the setpoint (N, normalised thrust, ENU/FLU Euler rad, NED/FRD quaternion), the controller's
inputs, d_hat, the true d when the disturbance is known, and every controller and observer
state. Both are written only in whole flushes and survive a failing disk (:class:`_LogFile`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import struct
import time
from pathlib import Path

import numba
import numpy as np

from quadsil.bridge.offboard.csv_row_text import csv_row_g9, row_buffer
from quadsil.control.discrete import DiscreteOutput
from quadsil.control.laws import N_CONTROLLER_STATES, N_OBSERVER_STATES
from quadsil.model.paper_model import AXIS_NAMES
from quadsil.model.reference_layout import TRACKED_AXES

log = logging.getLogger(__name__)


#: Log buffers: large enough that the file is only written at the explicit flushes (whole
#: rows and frames, never half of one), which come every ``flush_every`` rows or frames.
_LOG_BUFFER_BYTES = 1 << 20


class _LogFile:
    """A log file that survives a failing disk: the first write error (e.g. ENOSPC) is
    logged once and named in :attr:`error`, the file is cut back to the end of the last
    whole flush (a failing write may have stored part of one) and everything after it is
    dropped, so that the flight goes on. Written only at :meth:`_flush` (see
    ``_LOG_BUFFER_BYTES``); what is put must be ASCII text or bytes."""

    def __init__(self, path: Path, mode: str) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = open(self.path, mode, buffering=_LOG_BUFFER_BYTES)  # noqa: SIM115
        self.error: str | None = None
        self._flushed = 0  # bytes on disk after the last successful flush
        self._pending = 0  # bytes put since

    def _failed(self, exc: OSError) -> None:
        self.error = f"{self.path.name}: {exc.strerror or exc}"
        log.error("cannot write %s (%s): it stops here, the flight goes on", self.path,
                  exc.strerror or exc)
        # close now (the flush inside close fails again, or stores some of the rest), then
        # cut the file back to its last whole flush (shrinking needs no space)
        with contextlib.suppress(OSError):
            self._fh.close()
        with contextlib.suppress(OSError):
            os.truncate(self.path, self._flushed)

    def _put(self, data) -> None:
        if self.error is None and not self._fh.closed:
            try:
                self._fh.write(data)
                self._pending += len(data)
            except OSError as exc:
                self._failed(exc)

    def _flush(self) -> None:
        if self.error is None and not self._fh.closed:
            try:
                self._fh.flush()
                self._flushed += self._pending
                self._pending = 0
            except OSError as exc:
                self._failed(exc)

    def close(self) -> None:
        self._flush()
        if not self._fh.closed:
            self._fh.close()


class Tlog(_LogFile):
    """A MAVLink telemetry log: every frame prefixed by its Unix time (us, big-endian u64),
    flushed every ``flush_every`` frames (about 0.1 s of a 250 Hz flight)."""

    def __init__(self, path: Path, flush_every: int = 64) -> None:
        super().__init__(path, "wb")
        self._n = 0
        self._flush_every = flush_every

    def write(self, frame: bytes) -> None:
        self._put(struct.pack(">Q", int(time.time() * 1e6)) + frame)
        self._n += 1
        if self._n % self._flush_every == 0:
            self._flush()


STATE_NAMES = ("z", "zdot", "phi", "phidot", "theta", "thetadot", "psi", "psidot",
               "x", "xdot", "y", "ydot")
REF_NAMES = ("x", "y", "z", "vx", "vy", "vz", "ax", "ay", "az", "yaw", "yaw_rate", "yaw_acc")
INPUT_NAMES = ("fz_n", "tau_phi_nm", "tau_theta_nm", "tau_psi_nm", "fx_virtual", "fy_virtual")


def log_columns() -> tuple[str, ...]:
    """Column names of the offboard time series (one row per state sample in flight)."""
    cols = ["t_s", "time_usec", "phase"]
    cols += [f"ref_{n}" for n in REF_NAMES]
    cols += [f"state_{n}" for n in STATE_NAMES]
    cols += [f"err_{n}" for n in TRACKED_AXES]
    cols += ["sp_thrust_n", "sp_thrust_norm", "sp_phi_rad", "sp_theta_rad", "sp_psi_rad",
             "sp_qw_ned", "sp_qx_ned", "sp_qy_ned", "sp_qz_ned"]
    cols += [f"u_{n}" for n in INPUT_NAMES]
    cols += [f"dhat_{n}" for n in AXIS_NAMES]
    cols += [f"d_{n}" for n in AXIS_NAMES]
    cols += [f"cs_{k}" for k in range(N_CONTROLLER_STATES)]
    cols += [f"ob_{k}" for k in range(N_OBSERVER_STATES)]
    return tuple(cols)


def _floats(values) -> list:
    """``values`` (a numpy array or a sequence) as a list of its elements."""
    return values.tolist() if isinstance(values, np.ndarray) else list(values)


class CsvLog(_LogFile):
    """Rows of floats to a CSV file, flushed (whole rows only) every ``flush_every`` rows
    (0.1 s of a 250 Hz flight) and at close. A row is formatted by the compiled
    :func:`~quadsil.bridge.offboard.csv_row_text.csv_row_g9` (the bytes of ``'%.9g' % v``),
    by Python's %-format where that refuses it."""

    def __init__(self, path: Path, columns: tuple[str, ...], flush_every: int = 25) -> None:
        super().__init__(path, "wb")
        self.columns = columns
        self._put((",".join(columns) + "\n").encode())
        self._flush()
        self._flush_every = flush_every
        self._row_format = ",".join(["%.9g"] * len(columns)) + "\n"
        self._row = np.empty(len(columns))
        self._text = row_buffer(len(columns))
        self._text_view = memoryview(self._text)
        self.rows = 0

    def add(self, values) -> None:
        if self.error is not None:
            return
        n = -1
        if len(values) == len(self.columns):
            try:
                self._row[:] = values
                n = csv_row_g9(self._row, self._text)
            except (TypeError, ValueError):  # not numbers: the general path below
                pass
        if n > 0:
            self._put(self._text_view[:n])
        else:
            self._put(self._python_text(values).encode())
        self.rows += 1
        if self.rows % self._flush_every == 0:
            self._flush()

    def add_array(self, row: np.ndarray) -> None:
        """A row already in a float64 array of the log's width (:func:`fill_log_row`): the
        bytes :meth:`add` writes for its values."""
        if self.error is not None:
            return
        n = csv_row_g9(row, self._text)
        if n > 0:
            self._put(self._text_view[:n])
        else:
            self._put(self._python_text(row.tolist()).encode())
        self.rows += 1
        if self.rows % self._flush_every == 0:
            self._flush()

    def _python_text(self, values) -> str:
        try:  # one %-format of the whole row
            return self._row_format % tuple(values)
        except TypeError:  # a row of another length or non-numbers
            return ",".join(f"{float(v):.9g}" for v in values) + "\n"


#: The columns :func:`fill_log_row` leaves NaN without a controller output (module doc):
#: the setpoint (9), inputs, d_hat, controller and observer states.
NAN_SETPOINT = (math.nan,) * 9
NAN_INPUTS = np.full(len(INPUT_NAMES), math.nan)
NAN_AXES = np.full(len(AXIS_NAMES), math.nan)
NAN_CONTROLLER_STATE = np.full(N_CONTROLLER_STATES, math.nan)
NAN_OBSERVER_STATE = np.full(N_OBSERVER_STATES, math.nan)


@numba.njit(cache=True, inline="always")
def _put(row: np.ndarray, k: int, values: np.ndarray) -> int:
    for v in values:
        row[k] = v
        k += 1
    return k


@numba.njit(cache=True)
def fill_log_row(row: np.ndarray, t_s: float, time_usec: int, phase: int, r: np.ndarray,
                 x12: np.ndarray, err: tuple, setpoint: tuple, u: np.ndarray,
                 d_hat: np.ndarray, d: np.ndarray, cs: np.ndarray, ob: np.ndarray) -> bool:
    """:func:`log_row`'s values in the float64 ``row`` in one compiled call: ``setpoint`` is
    (thrust N, normalised thrust, roll, pitch, yaw, qw, qx, qy, qz), the ``NAN_*`` constants
    stand for a missing controller output. False (``row`` untouched) when the values do not
    fill the row exactly (a plug-in's estimate of another length): :func:`log_row` then."""
    n = (3 + r.shape[0] + x12.shape[0] + len(err) + len(setpoint) + u.shape[0] + d_hat.shape[0]
         + d.shape[0] + cs.shape[0] + ob.shape[0])
    if n != row.shape[0]:
        return False
    row[0], row[1], row[2] = t_s, time_usec, phase
    k = _put(row, 3, r)
    k = _put(row, k, x12)
    for v in err:
        row[k] = v
        k += 1
    for v in setpoint:
        row[k] = v
        k += 1
    k = _put(row, k, u)
    k = _put(row, k, d_hat)
    k = _put(row, k, d)
    k = _put(row, k, cs)
    _put(row, k, ob)
    return True


def log_row(t_s: float, time_usec: int, phase: int, r, x12: np.ndarray, err, d,
            out: DiscreteOutput | None = None, thrust: float = math.nan, q=None,
            att=None) -> list[float]:
    """One row of :func:`log_columns`: the setpoint, controller and observer columns NaN
    without a controller output ``out`` (before and after the mission)."""
    nan = math.nan
    # numpy arrays as lists of floats first (the same values, a quarter of the cost of
    # unpacking them element by element)
    row: list[float] = [t_s, time_usec, phase, *_floats(r), *x12.tolist(), *err]
    if out is None:
        row += [nan] * 9 + [nan] * 6 + [nan] * 6
    else:
        row += [out.thrust_n, thrust, *att, *q, *_floats(out.u), *_floats(out.d_hat)]
    row += _floats(d)
    if out is None:
        row += [nan] * (N_CONTROLLER_STATES + N_OBSERVER_STATES)
    else:
        row += [*_floats(out.controller_state), *_floats(out.observer_state)]
    return row


__all__ = ["CsvLog", "Tlog", "fill_log_row", "log_columns", "log_row"]
