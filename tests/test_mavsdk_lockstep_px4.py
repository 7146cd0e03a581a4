"""The MAVSDK example script as a lockstep participant flies the circle through PX4 at
``--speed max`` with the error it has at ``--speed 1``.

``quadsil up --autopilot px4`` (its vehicle takes lockstep participants), then
missions/scripts/mavsdk_lockstep_circle.py in this process: MAVSDK's mavlink_direct for
ODOMETRY in, SET_ATTITUDE_TARGET and the PING proof out, the project's participant client for
the vehicle (docs/lockstep-participants.md). Without the lockstep the answers would race
PX4's steps; with it the indices may differ only by PX4's own run-to-run scatter (the few
outcomes fixed at its boot, bench/README.md), bounded by ``SCATTER``.
Needs ``QUADSIL_PX4_BUILD`` (skips otherwise).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest
from autopilot_harness import stop_process
from test_fly_px4 import px4_build  # noqa: F401 - the fixture (skips without a build)
from up_harness import _reap, instances_free

from quadsil.bridge.px4.sitl import instance_is_free

pytestmark = [pytest.mark.px4, pytest.mark.e2e]

DURATION_S = 20.0  # the whole circle
START_AT_S = 50.0  # PX4 time of t = 0: --speed max is at ~42 s when the script has set up
#: Relative difference of the IAE per axis between the two speeds that PX4's own scatter
#: covers (measured: bench/README.md, "A MAVSDK script as participant").
SCATTER = {"x": 0.10, "y": 0.40, "z": 0.15}


def _instance() -> int:
    for i in range(3, 10):
        if instance_is_free(i) and instances_free(i, 1):
            return i
    pytest.skip("no free PX4 instance below 10")


def _fly(px4_build, tmp_path, speed: str | None) -> dict:  # noqa: F811
    import psutil

    from quadsil.missions.scripts.mavsdk_lockstep_circle import fly_lockstep

    i = _instance()
    cmd = [sys.executable, "-m", "quadsil", "up", "--autopilot", "px4", "--no-zenoh",
           "--first-instance", str(i), "--out", str(tmp_path / f"up-{speed}")]
    up = subprocess.Popen([*cmd, *(["--speed", speed] if speed else [])],
                          stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True,
                          env={**os.environ, "QUADSIL_PX4_BUILD": str(px4_build.root)})
    children: list = []
    try:
        lines: list[str] = []
        while not lines or "Ctrl-C to stop" not in lines[-1]:
            line = up.stdout.readline()
            assert line, f"quadsil up ended: {''.join(lines)}"
            lines.append(line)
        children = psutil.Process(up.pid).children(recursive=True)
        return fly_lockstep("circle", i, start_at_s=START_AT_S, duration_s=DURATION_S,
                            land=False)
    finally:
        stop_process(up)
        assert not _reap(children), "quadsil up left processes behind"


def test_mavsdk_participant_flies_the_circle_as_exactly_at_max_as_at_1(px4_build, tmp_path):  # noqa: F811
    pytest.importorskip("mavsdk")
    slow = _fly(px4_build, tmp_path, None)
    fast = _fly(px4_build, tmp_path, "max")
    for speed, run in (("1", slow), ("max", fast)):  # the figures (pytest -s)
        print(f"--speed {speed}: {run['rtf']:.2f}x real time, IAE "
              + ", ".join(f"{a} {run['axes'][a]['iae']:.4f}" for a in SCATTER))
    for run in (slow, fast):
        ls = run["lockstep"]
        assert ls["joined"] and ls["late_releases_in_mission"] == 0, ls
        assert ls["echoes"] >= run["samples"], ls  # every mission answer proven inside PX4
        assert run["start_s"] == START_AT_S and run["t_s"] >= DURATION_S - 0.01
    assert fast["rtf"] > 1.5 * slow["rtf"], (slow["rtf"], fast["rtf"])
    for axis, bound in SCATTER.items():
        a, b = slow["axes"][axis]["iae"], fast["axes"][axis]["iae"]
        assert abs(a - b) <= bound * max(a, b), (axis, a, b)
