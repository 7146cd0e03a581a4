"""The fault suite (``pytest -m faults``; part of the normal suite): real
processes on loopback, real faults.

* HIL link cut and restored: a TCP proxy between the vehicle and the autopilot drops the
  connection mid-flight and refuses new ones for a while; the autopilot announces it, keeps
  running, reconnects, and the flight goes on where it was (lockstep: no time passes meanwhile).
* GCS and API link floods at 10x the API link's normal rate, valid and invalid MAVLink: the
  flight is the same as an unflooded one of the same seed, and the autopilot keeps answering.
* Offboard node killed and restarted: the autopilot fails safe (offboard loss -> Hold, PX4's
  COM_OBL_RC_ACT default) and a restarted node takes over (OFFBOARD again, flies, lands).
* NaN in the vehicle state (``quadsil vehicle --inject-nan-at``): the run stops as diverged.
* A full disk under the run directory: the error is named once, the flight goes on, and the
  manifest says the run's data is incomplete.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from autopilot_harness import start_vehicle, stop_process, wait_line
from pymavlink.dialects.v20 import common as mavlink2
from test_fly import (
    _finish,
    _free_instance,
    _mission_rows,
    _wait_ports_released,
)
from test_fly_signals import fly_into_mission

from quadsil.bridge.offboard.logs import log_columns

pytestmark = [pytest.mark.faults, pytest.mark.e2e]
M = mavlink2
PX4_HOLD = (4 << 16) | (3 << 24)  # custom_mode of AUTO_LOITER (Hold)
PX4_OFFBOARD = 6 << 16


# ----------------------------------------------------------------------------- helpers

#: The offboard node as a process of its own: flies the circle (paper gains with the flight
#: model's limits, as quadsil fly) for ARGV[2] s from as soon as the autopilot is ready, logs
#: to ARGV[3]/timeseries.csv, prints "ready" once built (and, with "wait", flies only after a
#: line on stdin) and its result as one JSON line.
NODE_SCRIPT = r"""
import json, sys
from pathlib import Path
from quadsil.bridge.offboard.offboard_node import NodeConfig, OffboardNode
from quadsil.runtime.offline_runs import make_config, make_flight_config
from quadsil.vehicle.flight_vehicle import flight_airframe
instance, duration, out = int(sys.argv[1]), float(sys.argv[2]), Path(sys.argv[3])
kw = dict(mission="circle", controller="rfbl", observer="auto", gains="paper",
          feedforward=False, disturbance="none", duration_s=duration)
oc, fc = make_config(log_every=4, **kw), make_flight_config(airframe="iris", **kw)
cfg = NodeConfig(mission=oc.mission, controller=oc.controller, observer=oc.observer,
                 gains=fc.gains, observer_gains=fc.observer_gains, options=fc.options,
                 airframe=flight_airframe("iris"), instance=instance, duration_s=duration,
                 start_at_s=None, log_path=out / "timeseries.csv", connect_timeout_s=60.0)
node = OffboardNode(cfg)
print("ready", flush=True)
if sys.argv[4:] == ["wait"]:
    sys.stdin.readline()
res = node.fly()
print(json.dumps({"status": res.status.value, "reason": res.reason, "sim_s": res.sim_s,
                  "texts": node.statustexts, "axes": res.axes}), flush=True)
"""


def start_node(instance: int, duration_s: float, out: Path, wait: bool = False):
    out.mkdir(parents=True, exist_ok=True)
    p = subprocess.Popen(
        [sys.executable, "-c", NODE_SCRIPT, str(instance), str(duration_s), str(out),
         *(["wait"] if wait else [])],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        wait_line(p, r"^ready", 90.0, "built")
    except BaseException:
        stop_process(p)
        raise
    return p


def node_result(p: subprocess.Popen, timeout_s: float) -> dict:
    """The node's result line (it exits after printing it)."""
    return json.loads(wait_line(p, r"^(\{.*\})$", timeout_s, "finished").group(1))


def kill(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.kill()
    p.wait(10)
    for f in (p.stdin, p.stdout):
        if f is not None:
            with contextlib.suppress(OSError):
                f.close()


class TcpProxy:
    """A real TCP relay 127.0.0.1:port -> 127.0.0.1:upstream that can cut the link (close
    both sides and refuse connections) and restore it (listen again on the same port)."""

    def __init__(self, upstream_port: int) -> None:
        self.upstream = upstream_port
        self._listen: socket.socket | None = self._bind(0)
        self.port = self._listen.getsockname()[1]
        self.pairs: list[tuple[socket.socket, socket.socket]] = []
        self.connections = 0
        self._requests: list[str] = []
        self._done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    @staticmethod
    def _bind(port: int) -> socket.socket:
        s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
        s.listen(4)
        return s

    def _request(self, what: str) -> None:
        self._done.clear()
        self._requests.append(what)
        assert self._done.wait(5.0), f"proxy did not {what}"

    def cut(self) -> None:
        self._request("cut")

    def restore(self) -> None:
        self._request("restore")

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _close_pairs(self) -> None:
        for a, b in self.pairs:
            a.close()
            b.close()
        self.pairs = []

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                while self._requests:
                    what = self._requests.pop(0)
                    if what == "cut":
                        self._close_pairs()
                        if self._listen is not None:
                            self._listen.close()
                            self._listen = None
                    else:
                        self._listen = self._bind(self.port)
                    self._done.set()
                socks = [s for pair in self.pairs for s in pair]
                if self._listen is not None:
                    socks.append(self._listen)
                r, _, _ = select.select(socks, [], [], 0.02)
                for s in r:
                    if s is self._listen:
                        a, _ = s.accept()
                        b = socket.create_connection(("127.0.0.1", self.upstream), timeout=5)
                        for x in (a, b):
                            x.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                        self.pairs.append((a, b))
                        self.connections += 1
                        continue
                    pair = next((p for p in self.pairs if s in p), None)
                    if pair is None:
                        continue
                    other = pair[1] if s is pair[0] else pair[0]
                    try:
                        data = s.recv(1 << 16)
                        if data:
                            other.sendall(data)
                    except OSError:
                        data = b""
                    if not data:
                        pair[0].close()
                        pair[1].close()
                        self.pairs.remove(pair)
        finally:
            self._close_pairs()
            if self._listen is not None:
                self._listen.close()


@contextlib.contextmanager
def sil_chain(tmp_path: Path, proxy: bool = False):
    """The vehicle (its own kernel-given port) and ``quadsil autopilot`` in offboard lockstep
    (as quadsil fly at --speed max), optionally through a :class:`TcpProxy`; stopped by pid."""
    instance = _free_instance()
    veh = start_vehicle(instance, seed=1)
    px = None
    ap = None
    log_path = tmp_path / "autopilot.log"
    log = open(log_path, "w")  # noqa: SIM115 - closed below
    try:
        px = TcpProxy(veh.hil_port) if proxy else None
        ap = subprocess.Popen(
            [sys.executable, "-m", "quadsil", "autopilot", "--instance", str(instance),
             "--hil-port", str(px.port if px else veh.hil_port), "--offboard-lockstep"],
            stdin=subprocess.DEVNULL, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        yield SimpleNamespace(instance=instance, vehicle=veh, autopilot=ap, proxy=px,
                              log=log_path)
        assert ap.poll() is None, "the autopilot died during the test"
    finally:
        if ap is not None:
            stop_process(ap)
        if px is not None:
            px.close()
        stop_process(veh)
        log.close()
    _wait_ports_released(instance)


class GcsWatch:
    """A ground station on the autopilot's GCS port (an additional client): collects
    HEARTBEAT modes and STATUSTEXT in a thread; :meth:`ask_param` probes responsiveness."""

    def __init__(self, instance: int) -> None:
        self.addr = ("127.0.0.1", 18570 + instance)
        self.sysid = instance + 1  # the autopilot's MAV_SYS_ID
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.mav = M.MAVLink(None, 250, 190)
        self.parser = M.MAVLink(None, 250, 190)
        self.parser.robust_parsing = True
        self.modes: list[tuple[bool, int]] = []
        self.texts: list[str] = []
        self.params: dict[str, float] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def send(self, msg) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendto(msg.pack(self.mav), self.addr)

    def _run(self) -> None:
        next_hb = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_hb:
                next_hb = now + 0.2
                self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID,
                                                      0, 0, 0, 3))
            try:
                data, _ = self.sock.recvfrom(65535)
            except (TimeoutError, OSError):
                continue
            for m in self.parser.parse_buffer(data) or []:
                t = m.get_type()
                if t == "HEARTBEAT" and m.get_srcComponent() == 1:
                    self.modes.append((bool(m.base_mode & 128), int(m.custom_mode)))
                elif t == "STATUSTEXT":
                    self.texts.append(m.text)
                elif t == "PARAM_VALUE":
                    self.params[m.param_id] = m.param_value

    def wait(self, cond, timeout_s: float, what: str) -> None:
        deadline = time.monotonic() + timeout_s
        while not cond():
            assert time.monotonic() < deadline, f"timed out waiting for {what}"
            time.sleep(0.02)

    def ask_param(self, name: str, timeout_s: float) -> float:
        """PARAM_REQUEST_READ until PARAM_VALUE comes back (bounded)."""
        self.params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        while name not in self.params:
            assert time.monotonic() < deadline, f"no PARAM_VALUE {name} in {timeout_s} s"
            self.send(M.MAVLink_param_request_read_message(self.sysid, 1, name.encode(), -1))
            time.sleep(0.05)
        return self.params[name]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5.0)
        self.sock.close()


def _wait_mission_rows(csv_path: Path, rows: int, procs, timeout_s: float = 120.0) -> None:
    deadline = time.monotonic() + timeout_s
    while _mission_rows(csv_path) < rows:
        for p in procs:
            if p.poll() is not None:
                said = p.communicate(timeout=10) if p.stdout is not None else ""
                raise AssertionError(f"{p.args[:5]} exited (rc={p.poll()}): {said}")
        assert time.monotonic() < deadline, "the mission did not start"
        time.sleep(0.05)


def _mission(csv_path: Path) -> np.ndarray:
    data = np.genfromtxt(csv_path, delimiter=",", names=True)
    return data[data["phase"] == 2]


# ----------------------------------------------------------------------------- HIL link


def test_hil_link_cut_and_restored(tmp_path):
    """A 1 s cut of TCP 4560 in the middle of the mission: the autopilot says "Simulator link
    lost", reconnects, says "restored", and the flight completes; in lockstep the vehicle's
    time stood still, so the mission's samples run on without a gap and track as before."""
    with sil_chain(tmp_path, proxy=True) as chain:
        node = start_node(chain.instance, 6.0, tmp_path / "node")
        try:
            _wait_mission_rows(tmp_path / "node" / "timeseries.csv", 250,
                               [node, chain.autopilot])
            chain.proxy.cut()
            cut_rows = _mission_rows(tmp_path / "node" / "timeseries.csv")
            time.sleep(1.0)  # the link stays down for a while (refused); nothing to wait on
            chain.proxy.restore()
            result = node_result(node, 90)
        finally:
            kill(node)
        assert chain.proxy.connections == 2
    assert result["status"] == "completed", result
    assert any("Simulator link lost" in t for t in result["texts"]), result["texts"]
    assert any("Simulator link restored" in t for t in result["texts"]), result["texts"]
    log = chain.log.read_text()
    assert "simulator link lost" in log and "reconnecting to the simulator" in log, log
    mission = _mission(tmp_path / "node" / "timeseries.csv")
    assert len(mission) > cut_rows + 250  # flew on after the cut
    assert np.all(np.diff(mission["time_usec"]) == 4000)  # no sample lost, no time skipped
    late = mission[mission["t_s"] > 2.0]
    assert np.max(np.abs(late["err_z"])) < 0.25


# ----------------------------------------------------------------------------- floods


def _flood_frames(rng: random.Random, sysid: int) -> list[bytes]:
    """Valid and invalid MAVLink: heartbeats, parameter reads and unsupported commands for the
    autopilot (system ``sysid``), a setpoint for another system, then garbage, bad CRCs and
    truncated frames."""
    mav = M.MAVLink(None, 77, 1)
    valid = [
        M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3),
        M.MAVLink_param_request_read_message(sysid, 1, b"MPC_XY_VEL_MAX", -1),
        M.MAVLink_command_long_message(sysid, 1, 31999, 0, 0, 0, 0, 0, 0, 0, 0),
        # for another system, stamped after any sample of the flight (an "answer" to each)
        M.MAVLink_set_attitude_target_message(
            0x7FFFFFFF, 99, 1, 7, [0.7071, 0.7071, 0.0, 0.0], 0, 0, 0, 1.0),
        M.MAVLink_timesync_message(0, 123),
    ]
    frames = [m.pack(mav) for m in valid]
    good = frames[0]
    frames += [bytes(rng.getrandbits(8) for _ in range(rng.randint(1, 280))) for _ in range(8)]
    frames += [good[:-1] + bytes([good[-1] ^ 0xFF]), good[: len(good) // 2], b"\xfd" * 40]
    return frames


class Flooder:
    """Sends the frames round-robin to each address at ``rate_hz`` (wall) per address."""

    def __init__(self, addrs: list[tuple[str, int]], rate_hz: float, sysid: int,
                 seed: int = 8) -> None:
        self.addrs, self.rate = addrs, rate_hz
        self.frames = _flood_frames(random.Random(seed), sysid)
        self.sent = 0
        self.started = time.monotonic()
        self.socks = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in addrs]
        for s in self.socks:
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        k = 0
        n = len(self.frames)
        while not self._stop.is_set():
            due = int((time.monotonic() - self.started) * self.rate)
            while self.sent < due:
                frame = self.frames[k % n]
                k += 1
                for s, a in zip(self.socks, self.addrs):
                    with contextlib.suppress(OSError):
                        s.sendto(frame, a)
                self.sent += 1
            for s in self.socks:  # drop what the autopilot sends back to us
                with contextlib.suppress(OSError):
                    while s.recv(65535):
                        pass
            time.sleep(0.002)

    def stop(self) -> float:
        """Stop; the achieved rate per address (datagrams per wall second)."""
        self._stop.set()
        self._thread.join(5.0)
        for s in self.socks:
            s.close()
        return self.sent / max(1e-9, time.monotonic() - self.started)


#: Wall seconds a flooded autopilot gets to answer a parameter read (a loaded CI machine).
PROBE_TIMEOUT_S = 3.0


def test_gcs_and_api_floods_do_not_disturb_the_flight(tmp_path):
    """10x the API link's normal rate (250 setpoints per simulated second at --speed 2, i.e.
    500/s: 5000 datagrams/s; 6000 sent) on both the GCS (18570+i) and API (14580+i) ports during the
    mission. The flooded flight equals an unflooded one of the same seed flown beside it (the
    lockstep holds: every sample 4 ms apart, no lockstep lapse), and the autopilot answers a
    parameter read within PROBE_TIMEOUT_S while flooded. The flood is checked to have been at
    least 10x the node's own rate as it was during the flood."""
    args = ("circle", "--duration", "6", "--speed", "2", "--seed", "4")
    b, fb = fly_into_mission(tmp_path / "quiet", args, 0)  # started (its twin below)
    fa = flood = watch = None
    csv_a = tmp_path / "flooded" / "run" / "timeseries.csv"
    latencies = []
    try:
        a, fa = fly_into_mission(tmp_path / "flooded", args, 1, avoid=(b,))
        rows0, wall0 = _mission_rows(csv_a), time.monotonic()
        flood = Flooder([("127.0.0.1", 18570 + a), ("127.0.0.1", 14580 + a)], 12 * 250 * 2,
                        a + 1)
        watch = GcsWatch(a)
        for _ in range(3):
            t0 = time.monotonic()
            watch.ask_param("MPC_XY_VEL_MAX", PROBE_TIMEOUT_S)
            latencies.append(time.monotonic() - t0)
        while fa.poll() is None and _mission_rows(csv_a) < 5.5 * 250:
            time.sleep(0.05)
        # the node's normal rate: one setpoint per sample, samples per wall second
        normal = (_mission_rows(csv_a) - rows0) / (time.monotonic() - wall0)
        rate = flood.stop()
        out_a, err_a = _finish(fa, 120)
        out_b, err_b = _finish(fb, 120)
    finally:
        if watch is not None:
            watch.close()
        if flood is not None:
            flood.stop()
        for p in (fa, fb):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGTERM)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.communicate(timeout=30)
    assert rate >= 10 * normal, f"flood {rate:.0f}/s, normal rate {normal:.0f}/s"
    assert fa.returncode == 0, f"{out_a}\n{err_a}"
    assert fb.returncode == 0, f"{out_b}\n{err_b}"
    for i in (a, b):
        _wait_ports_released(i)
    flooded = json.loads((tmp_path / "flooded" / "fly.json").read_text())
    quiet = json.loads((tmp_path / "quiet" / "fly.json").read_text())
    for axis in ("x", "y", "z", "yaw"):
        for name in ("iae", "ise", "max"):
            assert flooded["sil"][axis][name] == pytest.approx(quiet["sil"][axis][name],
                                                               rel=1e-5), (axis, name)
    mission = _mission(tmp_path / "flooded" / "run" / "timeseries.csv")
    assert np.all(np.diff(mission["time_usec"]) == 4000)
    log = (tmp_path / "flooded" / "run" / "autopilot.log").read_text()
    assert "missed its answer" not in log, log


# ----------------------------------------------------------------------------- offboard node


def test_offboard_node_killed_then_restarted_takes_over(tmp_path):
    """SIGKILL the node mid-mission: after COM_OF_LOSS_T the autopilot announces the
    failsafe and holds (armed, AUTO_LOITER); a node started afterwards re-enters OFFBOARD,
    flies its mission and lands."""
    with sil_chain(tmp_path) as chain:
        first = start_node(chain.instance, 60.0, tmp_path / "first")
        second = None
        watch = GcsWatch(chain.instance)
        try:
            # built before the fault, so that it takes over as soon as it is told to
            second = start_node(chain.instance, 3.0, tmp_path / "second", wait=True)
            _wait_mission_rows(tmp_path / "first" / "timeseries.csv", 250,
                               [first, chain.autopilot])
            assert watch.modes and watch.modes[-1] == (True, PX4_OFFBOARD)
            first.send_signal(signal.SIGKILL)
            first.wait(10)
            watch.wait(lambda: any("offboard signal lost" in t for t in watch.texts), 30,
                       "the offboard-loss failsafe")
            watch.wait(lambda: watch.modes[-1] == (True, PX4_HOLD), 10, "Hold, armed")
            n_modes = len(watch.modes)
            second.stdin.write("go\n")
            second.stdin.flush()
            result = node_result(second, 90)
            assert result["status"] == "completed", result
            # the node saw the disarm on its own link; the GCS link's 1 Hz HEARTBEAT says it
            # up to a second later (the test once read the modes before it came)
            watch.wait(lambda: watch.modes[-1][0] is False, 10, "disarmed on the GCS link")
            seen = watch.modes[n_modes:]
        finally:
            watch.close()
            kill(first)
            if second is not None:
                kill(second)
    assert (True, PX4_OFFBOARD) in seen  # re-entered OFFBOARD
    assert seen[-1][0] is False  # landed and disarmed
    mission = _mission(tmp_path / "second" / "timeseries.csv")
    assert len(mission) >= 3 * 250 - 2


# ----------------------------------------------------------------------------- NaN state


def test_nan_in_vehicle_state_stops_the_run_as_diverged(tmp_path):
    """``QUADSIL_INJECT_NAN_AT`` reaches the vehicle that quadsil fly starts: its state turns
    NaN at 16.2 s (1.2 s into the mission); the vehicle ends its run as diverged and quadsil
    fly stops cleanly with ``"ended": "diverged"`` and every sample up to then."""
    def start(tmp, i, *args):
        cmd = [sys.executable, "-m", "quadsil", "fly", *args, "--instance", str(i), "--out",
               str(tmp / "run"), "--no-plot"]
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True, stdin=subprocess.DEVNULL,
                                env=dict(os.environ, QUADSIL_INJECT_NAN_AT="16.2"))

    i, proc = fly_into_mission(tmp_path, ("circle", "--duration", "4"), 1, start)
    out, err = _finish(proc, 120)
    assert proc.returncode == 1, f"{out}\n{err}"
    _wait_ports_released(i)
    run = tmp_path / "run"
    manifest = json.loads((run / "manifest.json").read_text())
    assert manifest["ended"] == "diverged", manifest
    vehicle = json.loads((run / "vehicle" / "manifest.json").read_text())
    assert vehicle["ended"] == "diverged"
    assert vehicle["final"]["crash_reason"] == "diverged"
    assert "fault injection: vehicle state set to NaN" in (run / "vehicle.log").read_text()
    mission = _mission(run / "timeseries.csv")
    assert np.all(np.diff(mission["time_usec"]) == 4000)
    assert 1.0 < mission["t_s"][-1] < 1.5  # up to the fault, not beyond it
    assert np.all(np.isfinite(mission["state_z"]))


# ----------------------------------------------------------------------------- full disk


@contextlib.contextmanager
def small_disk(path: Path, size_mb: int = 24):
    """A tmpfs of ``size_mb`` at ``path`` (None if mounting is not permitted here)."""
    path.mkdir(parents=True, exist_ok=True)
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_mb}m", "tmpfs", str(path)],
                         capture_output=True, text=True, check=False)
    if res.returncode != 0:
        yield None
        return
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True, check=False)


def _fill(path: Path) -> None:
    """Write to ``path`` until the filesystem has no space left."""
    with open(path, "wb", buffering=0) as fh:
        for size in (1 << 20, 1 << 12):
            with contextlib.suppress(OSError):
                while True:
                    fh.write(b"\0" * size)


def test_full_disk_names_the_error_and_the_flight_goes_on(tmp_path):
    """The run directory's filesystem fills up mid-mission (a small tmpfs, filled by the test;
    where mounting is not permitted, the time series goes to /dev/full instead, which fails
    from its first write): the node names the error once, the flight completes as the same
    flight, the run's manifest (written with its reserve) says ``"ended": "write error"`` and
    names the files; the results also went to --json on another disk."""
    with small_disk(tmp_path / "disk") as disk:
        base = disk if disk is not None else tmp_path / "nodisk"
        run = base / "run"
        if disk is None:
            run.mkdir(parents=True)
            (run / "timeseries.csv").symlink_to("/dev/full")

        def start(tmp, i, *args):
            cmd = [sys.executable, "-m", "quadsil", "fly", *args, "--instance", str(i),
                   "--out", str(run), "--json", str(tmp_path / "fly.json")]
            return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, stdin=subprocess.DEVNULL)

        # with /dev/full the time series stays empty: started, not waited for
        i, proc = fly_into_mission(base, ("circle", "--duration", "6"),
                                   250 if disk is not None else 0, start)
        try:
            if disk is not None:
                _fill(disk / "filler")
            out, err = _finish(proc, 120)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 1, f"{out}\n{err}"
        _wait_ports_released(i)
        manifest = json.loads((run / "manifest.json").read_text())
        assert manifest["ended"] == "write error", manifest
        assert manifest["flight"] == "completed"
        assert "timeseries.csv: No space left on device" in manifest["write_errors"]
        if disk is not None:
            rows = (run / "timeseries.csv").read_text().splitlines()
            assert all(r.count(",") == len(log_columns()) - 1 for r in rows)  # whole rows
    named = [ln for ln in err.splitlines() if "timeseries.csv (No space left on device)" in ln]
    assert len(named) == 1, err
    assert "run directory incomplete" in err.strip().splitlines()[-1]
    summary = json.loads((tmp_path / "fly.json").read_text())
    assert summary["status"] == "completed" and summary["ended"] == "write error"
    for axis in ("x", "y", "z"):  # the flight itself as any other (test_fly: 0.9-1.1)
        ratio = summary["sil"][axis]["iae"] / summary["offline"][axis]["iae"]
        assert 0.5 < ratio < 2.0, (axis, ratio)
