"""A load generator for the tests: processes that keep cores busy, so that "at any load" is
tested, not assumed. Each busy loop ends by itself after ``limit_s`` and is stopped by pid
when the block ends."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator

BUSY_LOOP = (
    "import time\nend = time.monotonic() + {limit}\nwhile time.monotonic() < end:\n    pass\n"
)


@contextlib.contextmanager
def busy_cores(n: int = 2, limit_s: float = 300.0) -> Iterator[list[subprocess.Popen]]:
    """``n`` processes, each spinning one core, for at most ``limit_s`` seconds."""
    procs = [
        subprocess.Popen([sys.executable, "-c", BUSY_LOOP.format(limit=float(limit_s))])
        for _ in range(n)
    ]
    try:
        yield procs
    finally:
        for p in procs:
            p.kill()
            p.wait(10)
