"""External disturbances per axis: the paper's 0.1 sin(2t), and constant, step and harmonic
terms, parsed from a one-line spec and evaluated in compiled code.

Disturbances are accelerations added to each axis as in eq. (1): m/s^2 on x, y, z and
rad/s^2 on phi, theta, psi (to apply a force F on x, give F/m).

Spec grammar (terms separated by ``,`` or ``;``; terms on the same axis add up)::

    paper                      0.1 sin(2t) on all six axes (section IV.A)
    none                       no disturbance
    AXIS=const:VALUE           constant
    AXIS=step:VALUE@T          VALUE for t > T (0 before)
    AXIS=harmonic:AMP:W[:PHASE]   AMP sin(W t + PHASE), W in rad/s, PHASE in rad

AXIS is one of x, y, z, phi, theta, psi (also roll, pitch, yaw) or ``all``.
Example: ``x=harmonic:0.3:5,z=step:-0.5@8``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from quadsil.model.paper_model import AXIS_NAMES, N_AXES

MAX_TERMS = 4  # per axis
KIND_NONE, KIND_CONST, KIND_STEP, KIND_HARMONIC = 0, 1, 2, 3
_KINDS = {"const": KIND_CONST, "step": KIND_STEP, "harmonic": KIND_HARMONIC}
_AXIS_ALIASES = {"roll": "phi", "pitch": "theta", "yaw": "psi"}
#: The paper's disturbance, section IV.A: d = 0.1 sin(2t) on every axis.
PAPER_SPEC = "all=harmonic:0.1:2"


class DisturbanceSpecError(ValueError):
    """A disturbance spec that cannot be parsed; the message names the bad part."""


@dataclass(frozen=True)
class DisturbanceSpec:
    """A parsed spec: ``table[axis, term] = (kind, a, b, c)`` (see the module docstring)."""

    text: str
    table: np.ndarray  # shape (N_AXES, MAX_TERMS, 4)

    def at(self, t: float) -> np.ndarray:
        """The disturbance vector (D_* order) at time t."""
        out = np.zeros(N_AXES)
        disturbance_at(t, self.table, out)
        return out


def parse_finite(text: str, context: str, error: type[ValueError]) -> float:
    """``text`` as a finite float, or ``error`` naming the text and its context."""
    try:
        value = float(text)
    except ValueError:
        raise error(f"bad number {text!r} in {context}") from None
    if not math.isfinite(value):
        raise error(f"non-finite number {text!r} in {context}")
    return value


def _number(text: str, term: str) -> float:
    return parse_finite(text, f"disturbance term {term!r}", DisturbanceSpecError)


def parse_disturbance_spec(text: str | None) -> DisturbanceSpec:
    """Parse a spec; raises DisturbanceSpecError naming the first bad part."""
    table = np.zeros((N_AXES, MAX_TERMS, 4))
    counts = [0] * N_AXES
    spec = (text or "none").strip()
    for raw in spec.replace(";", ",").split(","):
        term = raw.strip()
        if not term or term == "none":
            continue
        if term == "paper":
            term = PAPER_SPEC
        axis_text, sep, body = term.partition("=")
        if not sep:
            raise DisturbanceSpecError(f"disturbance term {term!r} lacks AXIS=KIND:...")
        axis_name = _AXIS_ALIASES.get(axis_text.strip().lower(), axis_text.strip().lower())
        if axis_name == "all":
            axes = list(range(N_AXES))
        elif axis_name in AXIS_NAMES:
            axes = [AXIS_NAMES.index(axis_name)]
        else:
            raise DisturbanceSpecError(f"unknown disturbance axis {axis_text.strip()!r}")
        kind_text, _, args_text = body.partition(":")
        kind = _KINDS.get(kind_text.strip().lower())
        if kind is None:
            raise DisturbanceSpecError(f"unknown disturbance kind {kind_text.strip()!r}")
        if kind == KIND_STEP:
            value_text, at, t_text = args_text.partition("@")
            if not at:
                raise DisturbanceSpecError(f"step term {term!r} needs VALUE@T")
            row = (kind, _number(value_text, term), _number(t_text, term), 0.0)
        else:
            args = [a for a in args_text.split(":") if a.strip()]
            if kind == KIND_CONST and len(args) == 1:
                row = (kind, _number(args[0], term), 0.0, 0.0)
            elif kind == KIND_HARMONIC and len(args) in (2, 3):
                numbers = [_number(a, term) for a in args] + [0.0]
                row = (kind, numbers[0], numbers[1], numbers[2])
            else:
                raise DisturbanceSpecError(f"wrong number of values in disturbance term {term!r}")
        for axis in axes:
            if counts[axis] == MAX_TERMS:
                raise DisturbanceSpecError(
                    f"more than {MAX_TERMS} disturbance terms on axis {AXIS_NAMES[axis]}"
                )
            table[axis, counts[axis]] = row
            counts[axis] += 1
    return DisturbanceSpec(text=spec, table=table)


@numba.njit(cache=True)
def disturbance_at(t: float, table: np.ndarray, out: np.ndarray) -> None:
    """Sum of the terms of every axis at time t, written into ``out`` (D_* order)."""
    for axis in range(table.shape[0]):
        total = 0.0
        for k in range(table.shape[1]):
            kind = table[axis, k, 0]
            if kind == KIND_CONST:
                total += table[axis, k, 1]
            elif kind == KIND_STEP:
                if t > table[axis, k, 2]:
                    total += table[axis, k, 1]
            elif kind == KIND_HARMONIC:
                total += table[axis, k, 1] * math.sin(table[axis, k, 2] * t + table[axis, k, 3])
        out[axis] = total
