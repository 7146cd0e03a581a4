"""``quadsil up`` stopped by SIGINT and started again at once on the same instance: the second
starts (the port check counts TIME_WAIT as free, as the vehicle's bind does); each stop, by
SIGINT and by SIGTERM, leaves every vehicle manifest ended with a reason and a time, no
temporary file and the vehicle's final state (a failed start, a taken port, writes nothing:
test_cli_first_hour.py)."""

from __future__ import annotations

import json
import signal

import pytest
from autopilot_harness import stop_process
from up_harness import _reap, instances_free, start_up, wait_sim_time

pytestmark = pytest.mark.e2e


def _stop(proc, children, signum: int) -> None:
    try:
        proc.send_signal(signum)
        proc.wait(timeout=30)
    finally:
        stop_process(proc)
        assert not _reap(children), "quadsil up left processes behind"
    assert proc.returncode == 0, proc.returncode  # a stop is up's normal end


def _check_ended(out, i: int, signame: str) -> None:
    manifest = json.loads((out / f"vehicle-{i}" / "manifest.json").read_text())
    assert manifest["ended"] == "stopped" and manifest["ended_utc"], manifest
    # up stops its processes by pid with SIGTERM, whichever signal stopped up itself
    assert manifest["reason"] == "stopped by SIGTERM", (signame, manifest["reason"])
    assert manifest["final"]["time_s"] > 0
    assert not [f for f in out.rglob("*") if f.name.endswith(".tmp")]


def test_up_sigint_then_up_again_at_once(tmp_path):
    i = next((k for k in (6, 7, 8, 9, 3, 4, 5, 2, 1) if instances_free(k, 1)), None)
    if i is None:
        pytest.skip("no free vehicle instance")
    extra = ("--no-zenoh", "--out")
    proc, children = start_up(tmp_path, i, extra=(*extra, str(tmp_path / "first")))
    assert proc is not None, "quadsil up did not come up"
    wait_sim_time(i)  # the vehicle has stepped: its final state is not the initial one
    _stop(proc, children, signal.SIGINT)
    _check_ended(tmp_path / "first", i, "SIGINT")
    # at once, on the same instance (no wait for the ports)
    proc, children = start_up(tmp_path, i, extra=(*extra, str(tmp_path / "second")))
    assert proc is not None, "the second quadsil up did not start"
    wait_sim_time(i)
    _stop(proc, children, signal.SIGTERM)
    _check_ended(tmp_path / "second", i, "SIGTERM")

