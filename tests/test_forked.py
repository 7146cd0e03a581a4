"""runtime/forked.py: a function's result (or its exception) from a forked child, the same
as in this process; no child left behind."""

from __future__ import annotations

import os

import numpy as np
import pytest

from quadsil.runtime.forked import Forked


def _pid_and_square(values: np.ndarray) -> tuple[int, np.ndarray]:
    return os.getpid(), values * values


def _fails(text: str) -> None:
    raise ValueError(text)


class _Unpicklable:
    def __reduce__(self):
        raise TypeError("not picklable")


def _unpicklable() -> _Unpicklable:
    return _Unpicklable()


def test_the_result_comes_from_a_child_and_its_exception_is_raised_here():
    pid, squares = Forked(_pid_and_square, np.arange(4.0)).result()
    assert pid != os.getpid() and squares.tolist() == [0.0, 1.0, 4.0, 9.0]
    with pytest.raises(ValueError, match="named"):
        Forked(_fails, "named").result()
    with pytest.raises(ChildProcessError):
        os.waitpid(pid, os.WNOHANG)  # the child reaped


def test_a_result_that_cannot_be_sent_is_computed_here():
    assert isinstance(Forked(_unpicklable).result(), _Unpicklable)
