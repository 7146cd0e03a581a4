"""``--per-process K|auto`` (quadsil/runtime/per_process.py): what ``auto`` picks, the one
spelling of the option in ``quadsil up`` and ``quadsil bench swarm``, one-line errors."""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from quadsil.runtime.per_process import (
    AUTO_MAX_PER_PROCESS,
    describe,
    parse_per_process,
    per_process_for,
)


@pytest.mark.parametrize(("vehicles", "cpus", "k"), [
    (1, 2, 1), (2, 2, 1), (3, 2, 2), (4, 2, 2), (8, 2, 4), (16, 2, AUTO_MAX_PER_PROCESS),
    (8, 8, 1), (9, 8, 2), (32, 4, 4),
])
def test_auto_hosts_one_each_up_to_one_vehicle_per_cpu(vehicles, cpus, k):
    assert per_process_for(None, vehicles, hosted=True, cpus=cpus) == k


def test_given_counts_and_unhosted_runs_are_kept():
    assert per_process_for(3, 16, hosted=True, cpus=2) == 3
    assert per_process_for(1, 16, hosted=True, cpus=2) == 1
    assert per_process_for(None, 16, hosted=False, cpus=2) == 1  # lockstep, PX4 SITL


def test_parse_and_describe():
    assert parse_per_process("auto") is None and parse_per_process("4") == 4
    for bad in ("0", "-2", "two", ""):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_per_process(bad)
    assert describe(None, 4) == "4 vehicles per process, their autopilots 4 per process " \
                                "(--per-process auto)"
    assert describe(1, 1) == "one process per vehicle and per autopilot"


@pytest.mark.parametrize("argv", [
    ["up", "--vehicles", "4", "--per-process", "0"],
    ["up", "--vehicles", "4", "--per-process", "many"],
    ["bench", "swarm", "--per-process", "0"],
])
def test_bad_per_process_is_one_line(argv):
    r = subprocess.run([sys.executable, "-m", "quadsil", *argv], capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    last = r.stderr.strip().splitlines()[-1]
    assert "--per-process" in last and ("at least 1" in last or "number or auto" in last)


def test_per_process_with_lockstep_is_refused():
    r = subprocess.run([sys.executable, "-m", "quadsil", "up", "--vehicles", "4", "--speed",
                        "2", "--per-process", "2", "--no-zenoh"], capture_output=True,
                       text=True, timeout=60)  # fmt: skip
    assert r.returncode == 2
    assert "--per-process K > 1 hosts real-time vehicles" in r.stderr
