"""The autopilot's compiled per-step arithmetic shares :mod:`quadsil.model.quaternion`'s own
helpers: importing this module makes them callable from numba-compiled code
(``register_jitable``) while they stay plain Python functions for everyone else, so each
equation has one source; :func:`~quadsil.model.quaternion.py_pow` is libm's ``pow`` in both
(numba would turn ``x ** 2`` into ``x * x``, not always the same double). ``JIT`` is the
options of every compiled autopilot function: cached on disk, fastmath off and Python's error
model (numba's defaults, spelt out because they are what keeps a flight the same to the bit:
every operation rounds and fails as in the interpreter).
"""

from __future__ import annotations

import math

from llvmlite import ir
from numba.core import types
from numba.extending import intrinsic, overload, register_jitable

from quadsil.model.quaternion import (
    py_pow,
    qcanonical,
    qconj,
    qdcm_z,
    qeuler,
    qfrom_axis_angle_vec,
    qfrom_two_vectors,
    qmul,
    qnormalize,
    qrotate,
    qrotate_inv,
    wrap_pi,
)

JIT = {"cache": True, "fastmath": False, "error_model": "python"}

for _fn in (qcanonical, qconj, qdcm_z, qeuler, qfrom_axis_angle_vec, qfrom_two_vectors, qmul,
            qnormalize, qrotate, qrotate_inv, wrap_pi):  # fmt: skip
    register_jitable(_fn)
del _fn


@intrinsic
def _opaque(typingctx, x):
    """``x``, through an empty inline assembly block: the optimiser cannot see its value, so
    ``pow(x, 2.0)`` stays a call to libm's ``pow`` instead of becoming ``x * x``."""

    def codegen(context, builder, signature, args):
        fnty = ir.FunctionType(ir.DoubleType(), [ir.DoubleType()])
        return builder.asm(fnty, "", "=r,0", [args[0]], side_effect=False)

    return types.float64(types.float64), codegen


@overload(py_pow, jit_options=JIT)
def _py_pow(x, y):
    def impl(x, y):
        return math.pow(x, _opaque(float(y)))

    return impl
