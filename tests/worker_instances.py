"""Vehicle instances per pytest-xdist worker. The suite runs on two workers (README's test
command, ``-n 2``); each worker flies only its own instances (worker k of n: the instances
whose last digit d has ``d * n // 10 == k``; two workers: 0-4 and 5-9, 40-44 and 45-49), so
two tests never race for one instance's ports. Without xdist every instance is allowed."""

from __future__ import annotations

import os


def allowed(i: int) -> bool:
    """Instance ``i`` belongs to this test process."""
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    name = os.environ.get("PYTEST_XDIST_WORKER", "")
    if count <= 1 or not name.startswith("gw"):
        return True
    return (i % 10) * count // 10 == int(name[2:]) % count


def px4_instance() -> int:
    """The first PX4 SITL instance of this test process that nothing on the machine uses (its
    lock, PX4's ports, the vehicle's and the API client's); skips the test if there is none."""
    import pytest

    from quadsil.bridge.px4.sitl import instance_is_free

    for i in range(10):
        if allowed(i) and instance_is_free(i):
            return i
    pytest.skip("no free PX4 SITL instance for this test process")
