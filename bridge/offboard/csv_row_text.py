"""A CSV row of floats as the text Python's ``'%.9g' % v`` gives, compiled.

The offboard node logs a row of about 100 numbers at every 250 Hz sample, where the
interpreter's %-format is most of the node's log (figures: bench/README.md, per-step hot
functions). :func:`csv_row_g9` writes the same bytes (comma-separated, newline-terminated)
into a preallocated buffer.

Exactness: a finite ``a = |v|`` in ``[1e-30, 1e30)`` is scaled to ``s = a * 10**(8 - e)`` in
``[1e8, 1e9)`` by at most two correctly rounded operations with exact powers of ten
(relative error below 2.3e-16, so below 2.3e-7 absolute on ``s``), and rounded to the nearest
integer: its nine digits are those of the exact decimal expansion unless the exact value lies
within that error of a rounding boundary. Where ``s``'s fraction is within 1e-6 of one half,
or ``a`` is outside that range, the row is refused (-1) and the caller formats it with Python
(:class:`quadsil.bridge.offboard.logs.CsvLog`). The text then follows C's ``%g`` with
precision 9, as Python does: fixed notation for exponents -4..8, else ``d.dddde+XX``,
trailing zeros and a bare point dropped, ``nan``, ``inf``, ``-inf``, ``-0``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: Exact powers of ten (10**22 is the largest a double holds exactly).
_POW10 = np.array([10.0**k for k in range(23)])
#: Bytes one number can take: sign, nine digits, point, exponent "e-XX", the comma.
MAX_BYTES_PER_VALUE = 16
_DIGITS = 9
_ROUNDING_WINDOW = 1e-6


def row_buffer(n_values: int) -> np.ndarray:
    """The byte buffer :func:`csv_row_g9` writes a row of ``n_values`` numbers into."""
    return np.zeros(MAX_BYTES_PER_VALUE * n_values + 1 + _DIGITS, dtype=np.uint8)


@numba.njit(cache=True, inline="always")
def _scaled(a: float, k: int) -> float:
    """``a * 10**k`` in at most two correctly rounded operations (``|k| <= 44``)."""
    if k >= 0:
        if k <= 22:
            return a * _POW10[k]
        return (a * _POW10[22]) * _POW10[k - 22]
    k = -k
    if k <= 22:
        return a / _POW10[k]
    return (a / _POW10[22]) / _POW10[k - 22]


@numba.njit(cache=True, inline="always")
def _nine_digits(a: float) -> tuple[int, int]:
    """(n, e): ``a`` (finite, > 0) rounded to nine significant digits as ``n * 10**(e - 8)``
    with ``10**8 <= n < 10**9``; n = -1 where the rounding is not certain (module doc)."""
    if not 1e-30 <= a < 1e30:
        return -1, 0
    e = int(math.floor(math.log10(a)))
    s = _scaled(a, 8 - e)
    if s < 1e8:  # log10 rounded up at a power of ten
        e -= 1
        s = _scaled(a, 8 - e)
    elif s >= 1e9:
        e += 1
        s = _scaled(a, 8 - e)
    if not 1e8 <= s < 1e9:
        return -1, 0
    whole = math.floor(s)
    frac = s - whole
    if abs(frac - 0.5) < _ROUNDING_WINDOW:
        return -1, 0
    n = int(whole) + (1 if frac > 0.5 else 0)
    if n == 1_000_000_000:  # rounded up to the next power of ten
        return 100_000_000, e + 1
    return n, e


@numba.njit(cache=True)
def csv_row_g9(values: np.ndarray, out: np.ndarray) -> int:
    """``values`` as ``','.join('%.9g' % v for v in values) + '\\n'`` in ``out`` (ASCII bytes,
    :func:`row_buffer` of ``len(values)``; its last nine bytes are scratch); the byte count,
    or -1 where one value needs Python's exact formatting (module doc)."""
    pos = 0
    scratch = out.shape[0] - _DIGITS
    for i in range(values.shape[0]):
        if i:
            out[pos] = 44  # ','
            pos += 1
        v = values[i]
        if v != v:
            out[pos], out[pos + 1], out[pos + 2] = 110, 97, 110  # nan
            pos += 3
            continue
        if v < 0.0 or (v == 0.0 and math.copysign(1.0, v) < 0.0):
            out[pos] = 45  # '-'
            pos += 1
        a = abs(v)
        if a == math.inf:
            out[pos], out[pos + 1], out[pos + 2] = 105, 110, 102  # inf
            pos += 3
            continue
        if a == 0.0:
            out[pos] = 48  # '0'
            pos += 1
            continue
        n, e = _nine_digits(a)
        if n < 0:
            return -1
        # the nine digits into the scratch at the buffer's end (division by the constant 10
        # only: a multiplication), then laid out; trailing zeros go
        for k in range(_DIGITS - 1, -1, -1):
            out[scratch + k] = 48 + n % 10
            n //= 10
        last = _DIGITS - 1
        while out[scratch + last] == 48:
            last -= 1
        if 0 <= e < _DIGITS:  # fixed, point after digit e
            for k in range(max(last, e) + 1):
                if k == e + 1:
                    out[pos] = 46  # '.'
                    pos += 1
                out[pos] = out[scratch + k]
                pos += 1
        elif -4 <= e < 0:  # fixed, 0.000ddd
            out[pos], out[pos + 1] = 48, 46
            pos += 2
            for _ in range(-e - 1):
                out[pos] = 48
                pos += 1
            for k in range(last + 1):
                out[pos] = out[scratch + k]
                pos += 1
        else:  # d.dddde+XX
            for k in range(last + 1):
                if k == 1:
                    out[pos] = 46
                    pos += 1
                out[pos] = out[scratch + k]
                pos += 1
            x = -e if e < 0 else e
            out[pos], out[pos + 1] = 101, 45 if e < 0 else 43  # e- / e+
            out[pos + 2], out[pos + 3] = 48 + x // 10, 48 + x % 10
            pos += 4
    out[pos] = 10  # '\\n'
    return pos + 1


def load_csv_row_g9() -> None:
    """Load (or compile) :func:`csv_row_g9` now: a first call in flight would stall the
    sample it logs for as long as numba takes."""
    csv_row_g9(np.array([1.5, math.nan]), row_buffer(2))


__all__ = ["MAX_BYTES_PER_VALUE", "csv_row_g9", "load_csv_row_g9", "row_buffer"]
