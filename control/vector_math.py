"""sin, cos and asin in plain arithmetic, so that compiled loops over vehicles vectorise.

numba calls libm for ``math.sin`` and friends; a call per element stops LLVM's loop
vectoriser (llvmlite has no vector math library). These functions use only +, -, *, /,
sqrt, floor and selects, so a loop that calls them becomes SIMD code, and the same element
gives bit for bit the same result in a vector lane and in the scalar remainder of the loop
(no FMA contraction without fastmath): a batch row equals the same run alone.

Accuracy (tested against libm in tests/test_batch_equivalence.py): a few units in the last
place. Method, textbook:

* sin, cos: Cody-Waite reduction x = k pi/2 + r with pi/2 split in four parts (three of 24
  bits, so k Pi is exact for |k| < 2^29, i.e. |x| < 8e8 rad; beyond that the error grows
  like |x| 2^-53), then the Taylor series of sin and cos on |r| <= pi/4 (truncated past the
  r^17 and r^16 terms, where the next term is below 1e-19), then the quadrant by k mod 4.
* asin: |x| <= 1/2 by its Taylor series in x^2 (25 terms: the next one is below 2e-18);
  |x| > 1/2 by asin(x) = pi/2 - 2 asin(sqrt((1 - x)/2)). Arguments are clamped to [-1, 1].
"""

from __future__ import annotations

import math
from fractions import Fraction

import numba
import numpy as np

# pi to 64 digits (a fact, not a computation): enough for the four-part split below.
_PI = Fraction("3.141592653589793238462643383279502884197169399375105820974944592307816")


def _split(value: Fraction, bits: int) -> tuple[float, Fraction]:
    """``value`` truncated to ``bits`` significant bits, and the rest."""
    e = math.floor(math.log2(value))
    scale = Fraction(2) ** (bits - 1 - e)
    head = Fraction(math.floor(value * scale)) / scale
    return float(head), value - head


_P1, _rest = _split(_PI / 2, 24)
_P2, _rest = _split(_rest, 24)
_P3, _rest = _split(_rest, 24)
_P4 = float(_rest)
_TWO_OVER_PI = float(2 / _PI)
_HALF_PI = float(_PI / 2)

# Taylor coefficients, each the double nearest to the exact rational.
_S3, _S5, _S7, _S9, _S11, _S13, _S15, _S17 = (
    float(Fraction((-1) ** k, math.factorial(2 * k + 1))) for k in range(1, 9)
)
_C4, _C6, _C8, _C10, _C12, _C14, _C16 = (
    float(Fraction((-1) ** k, math.factorial(2 * k))) for k in range(2, 9)
)
# asin x = x (1 + sum_n a_n x^(2n)), a_n = (2n)! / (4^n (n!)^2 (2n + 1)), n = 1..25
(_A1, _A2, _A3, _A4, _A5, _A6, _A7, _A8, _A9, _A10, _A11, _A12, _A13, _A14, _A15, _A16, _A17,
 _A18, _A19, _A20, _A21, _A22, _A23, _A24, _A25) = (
    float(Fraction(math.factorial(2 * n), 4**n * math.factorial(n) ** 2 * (2 * n + 1)))
    for n in range(1, 26)
)


@numba.njit(cache=True, error_model="numpy", inline="always")
def sincos(x: float) -> tuple[float, float]:
    """(sin x, cos x)."""
    k = np.floor(x * _TWO_OVER_PI + 0.5)
    r = x - k * _P1
    r = r - k * _P2
    r = r - k * _P3
    r = r - k * _P4
    z = r * r
    s = r + r * z * (_S3 + z * (_S5 + z * (_S7 + z * (_S9 + z * (_S11 + z * (
        _S13 + z * (_S15 + z * _S17)))))))
    c = 1.0 - 0.5 * z + z * z * (_C4 + z * (_C6 + z * (_C8 + z * (_C10 + z * (
        _C12 + z * (_C14 + z * _C16))))))
    q = k - 4.0 * np.floor(0.25 * k)  # 0, 1, 2 or 3
    odd = q == 1.0 or q == 3.0
    sin_x = c if odd else s
    cos_x = s if odd else c
    if q >= 2.0:
        sin_x = -sin_x
    if q == 1.0 or q == 2.0:
        cos_x = -cos_x
    return sin_x, cos_x


@numba.njit(cache=True, error_model="numpy", inline="always")
def vsin(x: float) -> float:
    return sincos(x)[0]


@numba.njit(cache=True, error_model="numpy", inline="always")
def vcos(x: float) -> float:
    return sincos(x)[1]


@numba.njit(cache=True, error_model="numpy", inline="always")
def vasin(x: float) -> float:
    """asin x, x clamped to [-1, 1]."""
    a = min(abs(x), 1.0)
    big = a > 0.5
    z = 0.5 * (1.0 - a) if big else a * a
    s = math.sqrt(abs(z)) if big else a
    # Estrin-like: four interleaved Horner chains in z^4 (all terms positive, no cancellation)
    z2 = z * z
    z4 = z2 * z2
    q0 = _A1 + z4 * (_A5 + z4 * (_A9 + z4 * (_A13 + z4 * (_A17 + z4 * (_A21 + z4 * _A25)))))
    q1 = _A2 + z4 * (_A6 + z4 * (_A10 + z4 * (_A14 + z4 * (_A18 + z4 * _A22))))
    q2 = _A3 + z4 * (_A7 + z4 * (_A11 + z4 * (_A15 + z4 * (_A19 + z4 * _A23))))
    q3 = _A4 + z4 * (_A8 + z4 * (_A12 + z4 * (_A16 + z4 * (_A20 + z4 * _A24))))
    p = z * ((q0 + z * q1) + z2 * (q2 + z * q3))
    y = s + s * p
    if big:
        y = _HALF_PI - 2.0 * y
    return math.copysign(y, x)


@numba.njit(cache=True, error_model="numpy", inline="always")
def vwrap_pi(a: float) -> float:
    """a wrapped to [-pi, pi)."""
    return a - 2.0 * math.pi * np.floor((a + math.pi) / (2.0 * math.pi))
