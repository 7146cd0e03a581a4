"""MAVProxy as a ground station on udp 14550 against the endpoint's GCS link.

MAVProxy connects, downloads all parameters, sets one and reads it back, changes mode and
reads the position. MAVProxy 1.8.75's ``mode <NAME>`` command cannot set PX4 modes (it hands
pymavlink's ``px4_map`` tuple to ``set_mode`` and fails with "required argument is not a
float" before anything is sent, with real PX4 too), so the mode change uses its generic
``long DO_SET_MODE`` command, which is what ``set_mode_px4`` would send.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
from endpoint_harness import Loop, make_endpoint, pick_instance

from quadsil.bridge.mavlink.px4_enums import Px4Mode

INSTANCE = pick_instance()


def _mavproxy() -> str:
    exe = Path(sys.executable).parent / "mavproxy.py"
    found = str(exe) if exe.exists() else shutil.which("mavproxy.py")
    if found is None:
        pytest.fail("mavproxy.py not installed (test extra)")
    return found


class _Proc:
    """A MAVProxy subprocess whose output is collected by a reader thread."""

    def __init__(self, args: list[str], cwd: Path) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.p = subprocess.Popen(
            [sys.executable, *args], cwd=cwd, env=env, stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True,
        )  # fmt: skip
        self.lines: list[str] = []
        self._t = threading.Thread(target=self._read, daemon=True)
        self._t.start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.lines.append(line.rstrip("\n"))

    def send(self, cmd: str) -> None:
        assert self.p.stdin is not None
        self.p.stdin.write(cmd + "\n")
        self.p.stdin.flush()

    def wait_for(self, pattern: str, timeout: float, start: int = 0) -> re.Match:
        rx = re.compile(pattern)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in self.lines[start:]:
                m = rx.search(line)
                if m:
                    return m
            if self.p.poll() is not None:
                break
            time.sleep(0.05)
        tail = "\n".join(self.lines[-30:])
        raise AssertionError(f"MAVProxy never printed /{pattern}/; last output:\n{tail}")

    def stop(self) -> None:
        with contextlib.suppress(BrokenPipeError, OSError):
            self.p.stdin.close()  # type: ignore[union-attr]
        try:
            self.p.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.p.pid, signal.SIGTERM)
            try:
                self.p.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.p.pid, signal.SIGKILL)
                self.p.wait(timeout=5.0)


@pytest.mark.e2e
@pytest.mark.xdist_group("udp-14550")  # binds the GCS port: one such test at a time
def test_mavproxy_ground_station_on_14550(tmp_path):
    ep, core, params = make_endpoint(INSTANCE, tmp_path)
    loop = Loop(ep, core, speed=1.0).start()
    mp = None
    try:
        mp = _Proc(
            [_mavproxy(), "--master=udpin:127.0.0.1:14550", "--no-state",
             f"--target-system={INSTANCE + 1}", "--default-modules=param,mode,cmdlong"],
            cwd=tmp_path,
        )  # fmt: skip
        mp.wait_for(rf"Detected vehicle {INSTANCE + 1}:1", 15.0)
        m = mp.wait_for(r"Received (\d+) parameters", 20.0)
        assert int(m.group(1)) == len(params)
        mark = len(mp.lines)
        mp.send("param set MPC_XY_P 1.3")
        deadline = time.monotonic() + 5.0
        while abs(params.get("MPC_XY_P") - 1.3) > 1e-6:
            assert time.monotonic() < deadline, "param set never reached the autopilot"
            time.sleep(0.05)
        # MAVProxy's cache takes the value from the autopilot's PARAM_VALUE echo, which may
        # come a poll after the store changed: ask again (bounded) until the echo is in
        shown = []
        deadline = time.monotonic() + 5.0
        while not shown or abs(shown[-1] - 1.3) > 1e-6:
            assert time.monotonic() < deadline, f"MAVProxy showed MPC_XY_P as {shown}"
            start = len(mp.lines)
            mp.send("param show MPC_XY_P")
            shown.append(float(mp.wait_for(r"MPC_XY_P\s+([0-9.]+)", 5.0, start=start).group(1)))
        mp.send("param show MAV_TYPE")  # an INT32 parameter, decoded bytewise
        assert mp.wait_for(r"MAV_TYPE\s+(\S+)", 5.0, start=mark).group(1) == "2"
        mark = len(mp.lines)
        mp.send("long DO_SET_MODE 1 3 0")
        mp.wait_for(r"Mode POSCTL|POSCTL>", 5.0, start=mark)
        assert ("set_mode", Px4Mode.POSCTL) in core.calls
        mark = len(mp.lines)
        mp.send("status GLOBAL_POSITION_INT")
        m = mp.wait_for(r"GLOBAL_POSITION_INT \{.*lat : (-?\d+), lon : (-?\d+)", 5.0, start=mark)
        assert (int(m.group(1)), int(m.group(2))) == (473977420, 85455940)
    finally:
        if mp is not None:
            mp.stop()
        loop.stop()
        ep.close()
    assert not loop.errors, loop.errors
