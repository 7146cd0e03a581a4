"""The vehicle log's rows (runtime/vehicle_run.py ``_Table.add``, packed straight into the
chunk's array) are the doubles numpy's assignment of the same rows stores, to the bit, and
the chunks on disk hold them."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from quadsil.runtime.vehicle_run import STEP_COLUMNS, _Table


def _rows(n: int) -> list[tuple]:
    rng = np.random.default_rng(5)
    specials = (math.nan, -0.0, math.inf, -math.inf, 1e308, 5e-324, 2.0**53 + 1)
    rows = []
    for k in range(n):
        values = list(rng.normal(size=len(STEP_COLUMNS)) * 10.0 ** rng.integers(-8, 9))
        values[0] = 1_000_000 + 4000 * k + 2**40  # time_usec: an int
        values[18] = k % 3  # contact code: an int
        values[-1] = float(k % 2 == 0)  # armed
        values[5 + k % 7] = specials[k % len(specials)]
        if k % 4 == 0:
            values[1:14] = np.asarray(values[1:14])  # numpy scalars, as a state array gives
        rows.append(tuple(values))
    return rows


def test_rows_are_numpys_doubles(tmp_path):
    rows = _rows(25)
    table = _Table(tmp_path, "steps", STEP_COLUMNS, rows=10)
    expected = np.zeros((len(rows), len(STEP_COLUMNS)))
    for k, row in enumerate(rows):
        expected[k] = row
        table.add(row)
    table.flush()
    written = []
    for chunk in range(3):
        with np.load(tmp_path / f"steps_{chunk:05d}.npz") as z:
            written.append(z["data"])
    got = np.concatenate(written)
    assert got.shape == expected.shape
    assert np.array_equal(got.view(np.uint64), expected.view(np.uint64))


def test_a_row_of_the_wrong_length_is_refused(tmp_path):
    table = _Table(tmp_path, "steps", STEP_COLUMNS, rows=4)
    with pytest.raises(struct.error):
        table.add((1.0, 2.0))
    assert table.n == 0
