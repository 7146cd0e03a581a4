"""``quadsil bench fly --against PYTHON`` and ``--against-fly-args`` (benchmarks/fly.py): the
runs alternate between the two interpreters or option sets, each pair's B / A is reported per
figure, and an interpreter that cannot run quadsil is one line naming the fix."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from quadsil.benchmarks.fly import check_interpreter, interpreter_path, pair_ratios
from quadsil.runtime.errors import UsageError


def test_pair_ratios_are_medians_of_each_pairs_ratio():
    pairs = [({"wall_s": 2.0, "connect_s": 1.0}, {"wall_s": 1.0, "connect_s": 1.5}),
             ({"wall_s": 4.0, "connect_s": 1.0}, {"wall_s": 3.0}),
             ({"wall_s": 1.0, "connect_s": 0.0}, {"wall_s": 1.5, "connect_s": 0.5})]
    r = pair_ratios(pairs)
    assert r["wall_s"] == {"median_ratio": 0.75, "b_lower": 2, "pairs": 3}
    # the second pair lacks B's connect_s, the third's A is 0: one pair left
    assert r["connect_s"] == {"median_ratio": 1.5, "b_lower": 0, "pairs": 1}
    assert "after_s" not in r


def test_an_interpreter_without_quadsil_is_a_usage_error(tmp_path):
    with pytest.raises(UsageError, match="cannot run it"):
        check_interpreter(str(tmp_path / "no-such-python"))
    bare = tmp_path / "bare"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(bare)], check=True)
    with pytest.raises(UsageError, match="cannot import quadsil"):
        check_interpreter(str(bare / "bin" / "python"))
    assert check_interpreter(sys.executable)  # this one runs quadsil


def test_a_relative_or_bare_interpreter_is_made_absolute(tmp_path, monkeypatch):
    """A's runs start in their work directory: ``--against ../venv/bin/python`` must still
    name the same file there."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "bin").mkdir()
    assert interpreter_path("bin/python") == str(tmp_path / "bin" / "python")
    name = os.path.basename(sys.executable)
    monkeypatch.setenv("PATH", os.path.dirname(sys.executable))
    assert interpreter_path(name) == sys.executable
    assert check_interpreter(interpreter_path(os.path.relpath(sys.executable)))


def test_runs_alternate_and_pairs_are_reported(tmp_path):
    """A: the same interpreter with other fly options (``--against-fly-args``; ``--pin-cpus``
    where there are two CPUs), which A's runs, and only they, were flown with."""
    out = tmp_path / "fly.json"
    two = hasattr(os, "sched_getaffinity") and len(os.sched_getaffinity(0)) >= 2
    a_args = "--no-zenoh --pin-cpus" if two else "--no-zenoh --seed 1"
    done = subprocess.run(
        [sys.executable, "-m", "quadsil", "bench", "fly", "--duration", "1", "--repeat", "2",
         "--against", sys.executable, "--fly-args=--no-zenoh", f"--against-fly-args={a_args}",
         "--keep", str(tmp_path / "keep"), "--json", str(out)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = [line.split(":")[0] for line in done.stdout.splitlines() if line.startswith("run ")]
    assert lines == ["run 1 A", "run 1 B", "run 2 B", "run 2 A"]  # the order alternates
    data = json.loads(out.read_text())
    assert len(data["pairs"]) == 2 and data["runs"] == [p["b"] for p in data["pairs"]]
    assert data["against"]["python"] == sys.executable
    assert data["against"]["fly_args"] == a_args
    for k in range(4):  # run directories 1 and 3 are A's (bench fly numbers them 2 k + A)
        config = json.loads((tmp_path / "keep" / f"run{k}" / "manifest.json").read_text())
        config = config["config"]
        if k % 2:
            assert (config["pin_cpus"] is not None) if two else config["seed"] == 1, config
        else:
            assert config["pin_cpus"] is None and config["seed"] == 0, config
    for key in ("wall_s", "cpu_us_per_step"):
        assert data["ratios"][key]["pairs"] == 2 and data["ratios"][key]["median_ratio"] > 0
    for pair in data["pairs"]:
        assert abs(pair["a"]["sim_s"] - 1.0) < 0.01 and abs(pair["b"]["sim_s"] - 1.0) < 0.01
