"""``quadsil up --autopilot px4 --vehicles 3``: three PX4 SITL instances, each flying its own
quadsil vehicle in lockstep; the MAVSDK example script arms and takes off all three through
their own API ports (14540+i) and lands them, while ``quadsil record`` gets each one's truth
and what its PX4 reports (state, status). Needs ``QUADSIL_PX4_BUILD`` (skips otherwise).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys

import pytest
from autopilot_harness import stop_process
from test_fly_px4 import px4_build  # noqa: F401 - the fixture (skips without a build)
from up_harness import _reap, instances_free

from quadsil.bridge.px4.sitl import instance_is_free

pytestmark = [pytest.mark.px4, pytest.mark.e2e]

N = 3
START_TIMEOUT_S = 120.0


def _first_free() -> int:
    for first in (1, 4, 7):
        if all(instance_is_free(i) for i in range(first, first + N)) and instances_free(first, N):
            return first
    pytest.skip("no three free consecutive instances below 10")


def test_up_px4_three_vehicles_take_off_through_their_own_ports(tmp_path, px4_build):  # noqa: F811
    pytest.importorskip("mavsdk")
    psutil = pytest.importorskip("psutil")
    first = _first_free()
    endpoint = f"tcp/127.0.0.1:{17500 + first}"  # a private mesh: the router below holds it
    py = [sys.executable, "-m", "quadsil"]
    env = {**os.environ, "QUADSIL_PX4_BUILD": str(px4_build.root)}
    router = subprocess.Popen([*py, "router", "--zenoh-listen", endpoint], stdout=subprocess.PIPE,
                              stdin=subprocess.DEVNULL, text=True)
    up = record = None
    children: list = []
    try:
        assert "listening" in router.stdout.readline()
        up = subprocess.Popen(
            [*py, "up", "--autopilot", "px4", "--vehicles", str(N), "--first-instance",
             str(first), "--zenoh-connect", endpoint, "--out", str(tmp_path / "up")],
            stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, env=env, text=True)  # fmt: skip
        lines = []
        while not lines or "Ctrl-C to stop" not in lines[-1]:
            line = up.stdout.readline()
            assert line, f"quadsil up ended: {''.join(lines)}"
            lines.append(line)
        children = psutil.Process(up.pid).children(recursive=True)
        record = subprocess.Popen(
            [*py, "record", "--zenoh-connect", endpoint, "--out", str(tmp_path / "rec")],
            stdout=subprocess.DEVNULL, stdin=subprocess.DEVNULL)  # fmt: skip
        flown = subprocess.run(
            [sys.executable, "-m", "quadsil.missions.scripts.mavsdk_takeoff_all",
             "--first-instance", str(first), "--vehicles", str(N), "--hold", "2"],
            capture_output=True, text=True, timeout=400, check=False)  # fmt: skip
        assert flown.returncode == 0, flown.stdout + flown.stderr[-3000:]
        for i in range(first, first + N):
            assert f"vehicle {i}: reached" in flown.stdout
        record.send_signal(signal.SIGINT)
        record.wait(30)
    finally:
        for proc in (record, up, router):
            if proc is not None:
                stop_process(proc)
        assert not _reap(children), "quadsil up left processes behind"
    for i in range(first, first + N):
        truth = [json.loads(x) for x in (tmp_path / "rec" / f"v{i}" / "truth.jsonl").open()]
        assert max(m["pos_enu_m"][2] for m in truth) > 2.0, f"v{i} truth never above 2 m"
        state = [json.loads(x) for x in (tmp_path / "rec" / f"v{i}" / "state.jsonl").open()]
        assert max(m["pos_enu_m"][2] for m in state) > 2.0, f"v{i}: PX4's estimate"
        status = [json.loads(x) for x in (tmp_path / "rec" / f"v{i}" / "status.jsonl").open()]
        assert any(m["armed"] and m["landed_state"] == "in_air" for m in status)
        manifest = json.loads((tmp_path / "up" / f"vehicle-{i}" / "manifest.json").read_text())
        assert manifest["ended"] == "stopped" and manifest["final"]["contact"] == "landed"
