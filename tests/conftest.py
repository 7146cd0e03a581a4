"""Shared fixtures, and the numba cache filled in the background on a long session
(tests/warm_numba_cache.py; ``QUADSIL_WARM_CACHE=0`` turns it off)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def run_cli(tmp_path):
    """Run ``python -m quadsil ...`` in a subprocess; returns the CompletedProcess."""

    def _run(*args: str, timeout: float = 300.0) -> subprocess.CompletedProcess:
        env = dict(os.environ)
        env.setdefault("MPLBACKEND", "Agg")
        return subprocess.run(
            [sys.executable, "-m", "quadsil", *args],
            cwd=tmp_path,
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )

    return _run


#: Sessions with at least this many tests fill the numba cache in the background.
WARM_CACHE_MIN_TESTS = 50
_warm: dict[str, object] = {}


def pytest_collection_finish(session: pytest.Session) -> None:
    """Start the cache warm-up (niced, output discarded) for a long session; under
    pytest-xdist only in the first worker (every worker collects the whole session)."""
    if os.environ.get("QUADSIL_WARM_CACHE") == "0" or len(session.items) < WARM_CACHE_MIN_TESTS:
        return
    if os.environ.get("PYTEST_XDIST_WORKER", "gw0") != "gw0":
        return
    out = Path(tempfile.mkdtemp(prefix="quadsil-warm-"))
    _warm["dir"] = out
    _warm["proc"] = subprocess.Popen(
        [sys.executable, str(REPO / "tests" / "warm_numba_cache.py"), str(out)],
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        preexec_fn=lambda: os.nice(10),
    )  # fmt: skip


def pytest_sessionfinish(session: pytest.Session) -> None:
    """Stop the warm-up if it still runs (by pid) and remove what it wrote."""
    proc = _warm.pop("proc", None)
    if isinstance(proc, subprocess.Popen) and proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    out = _warm.pop("dir", None)
    if isinstance(out, Path):
        shutil.rmtree(out, ignore_errors=True)
