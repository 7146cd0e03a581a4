"""``quadsil bench swarm``: the largest swarm that stays in real time at 250 Hz.

For N = 1, 2, 4, 6, 8, 10, 12, ... (``--vehicles``) it starts ``quadsil up --vehicles N
--realtime`` on free instances (from ``--first-instance`` up), takes every vehicle off to
MIS_TAKEOFF_ALT over MAVLink, lets them hover and measures a ``--window`` of wall time: every
vehicle's missed deadlines (:mod:`quadsil.bridge.deadlines`) and the CPU time per step of the
vehicle and autopilot processes. A swarm is in real time when fewer than ``--threshold`` of
its steps missed; the figure is the largest N that was. It stops after the first N that is
not (``--keep-going`` tries the rest). ``--per-process K|auto`` and ``--priority fifo:N`` are
passed to ``quadsil up``. Prints one line per N; ``--json FILE`` writes
``{"max_realtime_vehicles", "runs": [...per N...], ...}`` with the load average and the CPU
the benchmark's processes did not use (``others_cpu_cores``) during each window.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import psutil
from pymavlink.dialects.v20 import common as mavlink2

from quadsil.benchmarks.common import add_json_option, command_words, write_json_atomic
from quadsil.model.port_layout import api_local_port
from quadsil.runtime.errors import UsageError
from quadsil.runtime.per_process import parse_per_process, per_process_for

DEFAULT_COUNTS = "1,2,4,6,8,10,12,14,16"
RATE_HZ = 250.0
MAV_MODE_FLAG_SAFETY_ARMED = 128


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("swarm", help="largest N of vehicles + autopilots in real time at 250 Hz")
    p.add_argument("--vehicles", default=DEFAULT_COUNTS, metavar="N,N,...",
                   help=f"swarm sizes to try, in order (default {DEFAULT_COUNTS})")
    p.add_argument("--window", type=float, default=20.0, metavar="S",
                   help="measured wall time per swarm, hovering (default 20 s)")
    p.add_argument("--settle", type=float, default=3.0, metavar="S",
                   help="wall time between the last take-off and the window (default 3 s)")
    p.add_argument("--threshold", type=float, default=0.01,
                   help="largest missed fraction that counts as real time (default 0.01)")
    p.add_argument("--first-instance", type=int, default=10,
                   help="lowest instance to use (default 10; the first N free ones from here)")
    p.add_argument("--ground", action="store_true",
                   help="leave the vehicles on the ground (default: take off and hover)")
    p.add_argument("--zenoh", action="store_true",
                   help="with quadsil up's Zenoh telemetry (default: --no-zenoh)")
    p.add_argument("--per-process", type=parse_per_process, default=None, metavar="K|auto",
                   help="quadsil up --per-process K: K vehicles per process, K autopilots per "
                        "process (default auto, quadsil up's default)")
    p.add_argument("--priority", default=None, metavar="fifo:N|nice:N",
                   help="quadsil up --priority (SCHED_FIFO or nice for the swarm's processes)")
    p.add_argument("--keep-going", action="store_true",
                   help="go on with larger N after one that missed too many deadlines")
    p.add_argument("--up-arg", action="append", default=[], metavar="ARG",
                   help="extra argument for quadsil up (repeatable, e.g. --up-arg=--estimator "
                        "--up-arg=truth)")
    add_json_option(p)
    p.set_defaults(func=run)


def _counts(text: str) -> list[int]:
    try:
        counts = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise UsageError(f"--vehicles wants N,N,... got {text!r}") from None
    if not counts or any(not 1 <= n <= 32 for n in counts):
        raise UsageError("--vehicles: every N must be 1..32")
    return counts


def _free_first(start: int, n: int) -> int | None:
    """The first instance from ``start`` with n consecutive instances whose ports are free."""
    from quadsil.runtime.instance_ports import taken_port

    for first in range(start, 100 - n + 1):
        if all(taken_port(i) is None for i in range(first, first + n)):
            return first
    return None


class _Pilot:
    """Arms one vehicle and takes it off over its API link (UDP 127.0.0.1:14580+i)."""

    def __init__(self, instance: int) -> None:
        self.instance = instance
        self.sysid = instance + 1
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        self.mav.robust_parsing = True
        self.dest = ("127.0.0.1", api_local_port(instance))
        self.armed = False
        self.alt_m = 0.0
        self.next_try = 0.0

    def _send(self, msg) -> None:
        with contextlib.suppress(OSError):
            self.sock.sendto(msg.pack(self.mav), self.dest)

    def poke(self, now: float) -> None:
        """Heartbeat, and arm + takeoff once a second until airborne."""
        if now < self.next_try:
            return
        self.next_try = now + 1.0
        m = mavlink2
        self._send(m.MAVLink_heartbeat_message(m.MAV_TYPE_GCS, m.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        if not self.armed:
            self._send(m.MAVLink_command_long_message(self.sysid, 1,
                       m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0))  # fmt: skip
        nan = math.nan
        self._send(m.MAVLink_command_long_message(self.sysid, 1, m.MAV_CMD_NAV_TAKEOFF, 0,
                                                  0, 0, 0, nan, nan, nan, nan))  # fmt: skip

    def read(self) -> None:
        while True:
            try:
                data = self.sock.recv(65536)
            except (BlockingIOError, OSError):
                return
            for msg in self.mav.parse_buffer(data) or ():
                if msg.get_srcSystem() != self.sysid:
                    continue
                t = msg.get_type()
                if t == "HEARTBEAT":
                    self.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
                elif t == "GLOBAL_POSITION_INT":
                    self.alt_m = msg.relative_alt * 1e-3

    @property
    def airborne(self) -> bool:
        return self.armed and self.alt_m > 2.0

    def close(self) -> None:
        self.sock.close()


def _cpu_s(procs: list[psutil.Process]) -> dict[int, float]:
    out = {}
    for p in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            t = p.cpu_times()
            out[p.pid] = t.user + t.system
    return out


def _kind(cmdline: list[str]) -> str:
    """'vehicle' for a vehicle process (quadsil vehicle, swarm_host vehicles), else 'autopilot'
    (``cmdline`` as psutil gives it: :func:`~quadsil.benchmarks.common.command_words`)."""
    return "vehicle" if {"vehicle", "vehicles"} & command_words(cmdline) else "autopilot"


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGTERM)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        with contextlib.suppress(ProcessLookupError):
            os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)


def measure(n: int, args: argparse.Namespace, work: Path) -> dict:
    """One swarm of ``n``: start, take off, measure the window, stop. Returns its figures."""
    from quadsil.bridge.deadlines import summary, window
    from quadsil.runtime.realtime_report import DeadlineReports

    first = _free_first(args.first_instance, n)
    if first is None:
        raise UsageError(f"no {n} consecutive free instances from {args.first_instance}")
    ddir = work / f"n{n}"
    cmd = [sys.executable, "-m", "quadsil", "up", "--vehicles", str(n), "--realtime",
           "--first-instance", str(first), "--deadline-dir", str(ddir), "--report-interval", "0",
           "--params-dir", str(work / "params")]  # fmt: skip
    cmd += [] if args.zenoh else ["--no-zenoh"]
    k = per_process_for(args.per_process, n, hosted=True)
    cmd += ["--per-process", str(k)]
    cmd += ["--priority", args.priority] if args.priority else []
    cmd += list(args.up_arg)
    log_path = work / f"up-{n}.log"
    instances = range(first, first + n)
    reports = DeadlineReports(ddir, instances)
    pilots = [] if args.ground else [_Pilot(i) for i in instances]
    res: dict = {"n": n, "per_process": k, "first_instance": first,
                 "command": ["quadsil", *cmd[3:]]}
    with open(log_path, "w") as log_fh:
        up = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log_fh, stderr=log_fh,
                              cwd=work)  # fmt: skip
    try:
        start = time.monotonic()
        deadline = start + 60.0 + 10.0 * n  # start-up of 2N interpreters on a loaded machine
        while any(reports.read(i) is None for i in instances):
            if up.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"quadsil up --vehicles {n} did not come up (log {log_path})")
            time.sleep(0.2)
        res["startup_s"] = time.monotonic() - start
        while pilots and not all(p.airborne for p in pilots):
            now = time.monotonic()
            if up.poll() is not None or now > deadline + 60.0:
                break
            for p in pilots:
                p.read()
                if not p.airborne:
                    p.poke(now)
            time.sleep(0.05)
        res["airborne"] = sum(p.airborne for p in pilots) if pilots else 0
        res["takeoff_s"] = time.monotonic() - start - res["startup_s"]
        for p in pilots:
            p.close()  # no reading during the window (its datagrams are dropped by the kernel)
        time.sleep(args.settle)
        procs = psutil.Process(up.pid).children()
        kinds = {p.pid: _kind(p.cmdline()) for p in procs}
        before = reports.snapshot()
        cpu0 = _cpu_s(procs)
        sys0 = psutil.cpu_times()
        w0 = time.monotonic()
        time.sleep(args.window)
        wall = time.monotonic() - w0
        cpu1 = _cpu_s(procs)
        sys1 = psutil.cpu_times()
        after = reports.snapshot()
        if up.poll() is not None:
            raise RuntimeError(f"quadsil up --vehicles {n} stopped during the window "
                               f"(log {log_path})")  # fmt: skip
    finally:
        for p in pilots:
            p.close()
        _stop(up)
    per = []
    steps = missed = 0
    for i in instances:
        s = summary(window(after[i], before[i]))
        per.append({"instance": i, **s})
        steps += s["steps"]
        missed += s["missed"]
    ours = {k: sum(cpu1.get(pid, 0.0) - cpu0.get(pid, 0.0) for pid in cpu0 if kinds[pid] == k)
            for k in ("vehicle", "autopilot")}  # fmt: skip
    busy = sum((getattr(sys1, f) - getattr(sys0, f)) for f in ("user", "system", "nice")
               if hasattr(sys0, f))  # fmt: skip
    vehicle_steps = max(1, steps)
    res.update({
        "window_s": wall,
        "steps": steps,
        "missed": missed,
        "missed_fraction": missed / steps if steps else math.nan,
        "realtime": bool(steps) and missed / steps < args.threshold
                    and (args.ground or res["airborne"] == n),
        "steps_per_vehicle_per_s": steps / n / wall,
        "response_p99_ms_worst": max(v["response_p99_ms"] for v in per),
        "late_max_ms_worst": max(v["late_max_ms"] for v in per),
        "vehicle_cpu_us_per_step": ours["vehicle"] / vehicle_steps * 1e6,
        "autopilot_cpu_us_per_step": ours["autopilot"] / vehicle_steps * 1e6,
        "swarm_cpu_cores": (ours["vehicle"] + ours["autopilot"]) / wall,
        "others_cpu_cores": max(0.0, busy - ours["vehicle"] - ours["autopilot"]) / wall,
        "load_average_1min": os.getloadavg()[0],
        "per_vehicle": per,
    })  # fmt: skip
    return res


def run(args: argparse.Namespace) -> int:
    counts = _counts(args.vehicles)
    if not args.window > 0 or args.settle < 0:
        raise UsageError("--window must be positive and --settle >= 0")
    if not 0 < args.threshold < 1:
        raise UsageError("--threshold must be between 0 and 1")
    if not 0 <= args.first_instance <= 99:
        raise UsageError("--first-instance must be 0..99")
    if args.priority is not None:
        from quadsil.runtime.processes import parse_priority

        try:
            parse_priority(args.priority)
        except argparse.ArgumentTypeError as exc:
            raise UsageError(f"--priority: {exc}") from None
    runs = []
    best = 0
    with tempfile.TemporaryDirectory(prefix="quadsil-bench-swarm-") as tmp:
        for n in counts:
            r = measure(n, args, Path(tmp))
            runs.append(r)
            flown = "on the ground" if args.ground else f"{r['airborne']}/{n} airborne"
            print(f"swarm: N={n:2d} ({flown}, {r['per_process']} per process): "
                  f"{100 * r['missed_fraction']:.2f} % missed of "
                  f"{r['steps']} steps ({r['steps_per_vehicle_per_s']:.0f} steps/s per vehicle), "
                  f"worst p99 response {r['response_p99_ms_worst']:.2f} ms, worst late "
                  f"{r['late_max_ms_worst']:.1f} ms; CPU/step vehicle "
                  f"{r['vehicle_cpu_us_per_step']:.0f} us, autopilot "
                  f"{r['autopilot_cpu_us_per_step']:.0f} us ({r['swarm_cpu_cores']:.2f} cores; "
                  f"others {r['others_cpu_cores']:.2f} cores, load {r['load_average_1min']:.1f})"
                  f" -> {'real time' if r['realtime'] else 'NOT real time'}", flush=True)
            if r["realtime"]:
                best = max(best, n)
            elif not args.keep_going:
                break
    print(f"swarm: max_realtime_vehicles = {best} (< {100 * args.threshold:g} % missed "
          f"deadlines at {RATE_HZ:.0f} Hz, {args.window:g} s windows, {os.cpu_count()} cpus)")
    result = {
        "max_realtime_vehicles": best,
        "threshold": args.threshold,
        "rate_hz": RATE_HZ,
        "window_s": args.window,
        "flying": not args.ground,
        "zenoh": args.zenoh,
        "per_process": "auto" if args.per_process is None else args.per_process,
        "priority": args.priority,
        "cpus": os.cpu_count(),
        "runs": runs,
    }
    if args.json:
        write_json_atomic(args.json, result)
    return 0
