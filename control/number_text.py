"""How quadsil prints numbers: every value with 4 significant figures, every ratio with 3
decimals, and text tables whose columns are as wide as their widest cell.

The commands' summaries, the reports and the example scripts format through here, so that a
user reads the same digits everywhere and never a float's repr (``0.30000000000000004``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: Significant figures of every printed value (indices, peaks, durations measured).
SIGNIFICANT_FIGURES = 4


def format_value(v: float | None) -> str:
    """A value with 4 significant figures, trailing zeros kept (``3.700``, ``1.687e-07``);
    ``-`` for none, ``never`` for a NaN (a settling time that never came)."""
    if v is None:
        return "-"
    v = float(v)
    if math.isnan(v):
        return "never"
    return f"{v:#.{SIGNIFICANT_FIGURES}g}"


def format_ratio(v: float | None) -> str:
    """A ratio (near 1: with / without, ours / published) with 3 decimals; ``-`` for none."""
    if v is None or math.isnan(float(v)):
        return "-"
    return f"{float(v):.3f}"


def format_table(header: Sequence[str], rows: Sequence[Sequence[str]],
                 align: str | None = None) -> str:
    """Fixed-width text: every column as wide as its widest cell, two spaces apart, so that
    numbers of any width never run together. ``align``: one letter per column, ``l`` (names)
    or ``r`` (numbers); default the first column left, the others right."""
    align = align or "l" + "r" * (len(header) - 1)
    table = [list(header), *(list(r) for r in rows)]
    widths = [max(len(r[c]) for r in table) for c in range(len(header))]
    return "\n".join(
        "  ".join(cell.ljust(w) if a == "l" else cell.rjust(w)
                  for cell, w, a in zip(r, widths, align)).rstrip()
        for r in table
    )
