"""runtime/forked_command.py: a ``quadsil <command>`` forked from this process behaves as the
same command started anew (``python -m quadsil``): its output and exit code, the command line
ps shows, a stop by its pid; it holds none of this process's descriptors, runs none of its
exit handlers, and one never given a command ends at once."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest
from autopilot_harness import free_instance, process_argv

from quadsil.runtime import forked_command
from quadsil.runtime.forked_command import (
    NOT_STARTED,
    ForkedCommand,
    can_fork,
    fork_commands,
    start_command,
)

pytestmark = pytest.mark.skipif(not can_fork(), reason="needs os.fork")


def _popen_output(argv: list[str]) -> tuple[int, str]:
    p = subprocess.run([sys.executable, "-m", "quadsil", *argv], stdin=subprocess.DEVNULL,
                       stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, timeout=120)
    return p.returncode, p.stdout


def _forked_output(argv: list[str], log: Path) -> tuple[int, str]:
    child = ForkedCommand()
    child.start(argv, log)
    code = child.wait(120)
    with pytest.raises(ChildProcessError):
        os.waitpid(child.pid, os.WNOHANG)  # reaped
    return code, log.read_text()


@pytest.mark.parametrize("argv", [["controllers"], ["sim", "--no-such-option"]],
                         ids=["output", "usage-error"])
def test_output_and_exit_code_are_those_of_a_new_process(argv, tmp_path):
    assert _forked_output(argv, tmp_path / "command.log") == _popen_output(argv)


def test_a_forked_vehicle_shows_its_command_line_and_stops_by_pid(tmp_path):
    argv = ["vehicle", "--lockstep", "--no-log", "--out", str(tmp_path / "vehicle"),
            "--instance", str(free_instance()), "--port", "0", "--seed", "1"]
    log = tmp_path / "vehicle.log"
    proc, fh = start_command([sys.executable, "-m", "quadsil", *argv], log, ForkedCommand())
    assert fh is None and isinstance(proc, ForkedCommand)
    try:
        deadline = time.monotonic() + 60
        while not (log.exists() and "quadsil vehicle:" in log.read_text()):
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        assert "quadsil vehicle:" in log.read_text()
        shown = process_argv(psutil.Process(proc.pid))
        assert shown == [sys.executable, "-m", "quadsil", *argv]
        # what bench swarm reads to tell a vehicle's CPU from an autopilot's
        from quadsil.benchmarks.swarm import _kind

        assert _kind(psutil.Process(proc.pid).cmdline()) == "vehicle"
        assert _kind([sys.executable, "-m", "quadsil", "autopilot", "--instance", "3"]) == \
            "autopilot"
    finally:
        proc.terminate()
        code = proc.wait(30)
    assert code == 0, log.read_text()
    assert "quadsil vehicle: stopped after 0 steps" in log.read_text()  # its own clean stop


def test_the_child_holds_no_descriptor_of_ours_and_runs_none_of_our_exit_handlers(tmp_path):
    marker = tmp_path / "exit-handlers"
    script = f"""
import atexit, os, sys
from pathlib import Path
from quadsil.runtime.forked_command import ForkedCommand
atexit.register(lambda: Path({str(marker)!r}).open("a").write(f"{{os.getpid()}}\\n"))
r, w = os.pipe()
child = ForkedCommand()
os.close(w)
eof_at_once = os.read(r, 1) == b""  # the child closed its copy of the write end
child.start(["controllers"], Path({str(tmp_path / "c.log")!r}))
code = child.wait(120)
print(eof_at_once, code, os.getpid())
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=180, check=True).stdout.split()
    assert out[:2] == ["True", "0"]
    assert marker.read_text().split() == [out[2]]  # this process's handler, not the child's


def test_fork_commands_forks_the_quadsil_commands_only(tmp_path, monkeypatch):
    # this test process may run a Zenoh runtime of an earlier test: "controllers" needs none
    monkeypatch.setattr(forked_command, "can_fork", lambda: True)
    py = [sys.executable, "-m", "quadsil"]
    cmds = [("controllers", [*py, "controllers"]),
            ("host", [sys.executable, "-m", "quadsil.runtime.swarm_host", "vehicles", "[]"])]
    children = fork_commands(cmds)
    assert list(children) == ["controllers"]
    proc, fh = start_command(cmds[0][1], tmp_path / "c.log", children["controllers"])
    assert proc.wait(120) == 0 and fh is None
    assert (tmp_path / "c.log").read_text() == _popen_output(["controllers"])[1]


def test_nothing_is_forked_once_a_zenoh_session_was_opened():
    script = """
import sys
from quadsil.bridge.zenoh.session import open_session
from quadsil.runtime.forked_command import can_fork, fork_commands
before = can_fork()
session = open_session(listen=["tcp/127.0.0.1:0"])
cmds = [("c", [sys.executable, "-m", "quadsil", "controllers"])]
print(before, can_fork(), fork_commands(cmds) == {})
session.close()
"""
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=120, check=True).stdout.split()
    assert out == ["True", "False", "True"]


def test_a_child_never_given_its_command_ends_at_once():
    child = ForkedCommand()
    t = time.monotonic()
    child.cancel()
    assert child.returncode == NOT_STARTED and time.monotonic() - t < 10
    with pytest.raises(ChildProcessError):
        os.waitpid(child.pid, os.WNOHANG)


def test_the_children_inherit_their_commands_kernels_loaded_before_the_fork():
    """``fork_waiting`` loads the kernels of the commands its children will run (the
    vehicle's HIL packer, the autopilot's actuator packer and estimator) before forking: a
    child that asks for them finds them loaded (no cache read, no compile of its own)."""
    script = """
import sys
from quadsil.autopilot.flight.estimator_step import attitude_and_predict
from quadsil.bridge.simulator_link.hil_pack import pack_hil_actuator_controls, pack_hil_sensor
from quadsil.runtime.forked import Forked
from quadsil.runtime.forked_command import fork_waiting
kernels = (pack_hil_sensor, pack_hil_actuator_controls, attitude_and_predict)
before = [len(k.signatures) for k in kernels]
children = fork_waiting(["vehicle", "autopilot"], commands=["vehicle", "autopilot"])
in_child = Forked(lambda: [len(k.signatures) for k in kernels]).result()
for child in children.values():
    child.cancel()
print(json.dumps([before, in_child, sorted(children)]))
"""
    out = subprocess.run([sys.executable, "-c", "import json\n" + script], capture_output=True,
                         text=True, timeout=300, check=True).stdout
    before, in_child, names = json.loads(out.splitlines()[-1])
    assert before == [0, 0, 0] and min(in_child) >= 1
    assert names == ["autopilot", "vehicle"]
