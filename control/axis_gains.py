"""Packing of per-axis gains dataclasses for the compiled laws (ISMC, TSC, FTSTC).

A gains dataclass holds one tuple of N_AXES values per gain name, in D_* order
(z, phi, theta, psi, x, y); the kernels read them as consecutive blocks of N_AXES.
"""

from __future__ import annotations

from dataclasses import fields

import numpy as np

from quadsil.model.paper_model import N_AXES


def six(value: float) -> tuple[float, ...]:
    """The same value on every axis."""
    return (value,) * N_AXES


def pack_axis_gains(gains: object, names: tuple[str, ...], label: str) -> np.ndarray:
    """Pack the per-axis tuples ``names`` of ``gains`` as blocks of N_AXES values."""
    out = np.zeros(len(names) * N_AXES)
    for block, name in enumerate(names):
        values = tuple(getattr(gains, name))
        if len(values) != N_AXES:
            raise ValueError(f"{label} gain {name} needs {N_AXES} values, got {len(values)}")
        out[block * N_AXES : (block + 1) * N_AXES] = values
    return out


def gains_as_dict(gains: object) -> dict:
    """A per-axis gains dataclass as a JSON-friendly dict (for manifests)."""
    return {f.name: list(getattr(gains, f.name)) for f in fields(gains)}
