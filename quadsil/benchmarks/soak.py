"""``quadsil bench soak``: a long flight at ``--speed max`` with Zenoh telemetry on.

Runs the processes of ``quadsil up --missions zenoh`` as ``quadsil fly --speed max`` runs
them (vehicle in unpaced lockstep, autopilot with the offboard lockstep) on a private
loopback Zenoh mesh, the mission service holding the API port between flights. As the
client, it flies ``--mission`` again and again through the mission queryable
(:class:`quadsil.bridge.zenoh.client.Vehicle`) until ``--sim-minutes`` of simulated time
have passed, subscribed to every topic of the vehicle.

Every ``--sample-s`` wall seconds it records each process's RSS, open descriptors and threads
(psutil). Pass: RSS growth below :data:`MAX_RSS_GROWTH` for every product process, no
FD growth, no missed lockstep step (the vehicle's HIL statistics and the autopilot's
"lockstep participant ... missed its answer" reports), every flight completed, the whole
simulated time flown. A crash ends the soak. The telemetry of every failed flight is kept in
``--out`` as ``flight-NNN.jsonl``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import logging
import math
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from quadsil.benchmarks.common import add_json_option, write_json_atomic
from quadsil.runtime.errors import UsageError

log = logging.getLogger(__name__)

#: Pass criteria (module doc).
MAX_RSS_GROWTH = 0.10
#: Processes the pass criteria apply to (this process, the client, is measured too).
PRODUCT = ("vehicle", "autopilot", "node")
_OFFBOARD_MISS = re.compile(r"lockstep participant .* missed its answer .*\((\d+) time\(s\)\)")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "soak", help="long lockstep flight with telemetry: memory, FDs and missed steps"
    )
    p.add_argument("--sim-minutes", type=float, default=30.0,
                   help="simulated minutes to fly (default 30)")
    p.add_argument("--mission", default="circle", help="mission flown again and again")
    p.add_argument("--warmup-sim-minutes", type=float, default=2.0,
                   help="simulated minutes before the baseline (default 2)")
    p.add_argument("--window-sim-minutes", type=float, default=2.0,
                   help="length of the baseline and end windows (default 2)")
    p.add_argument("--sample-s", type=float, default=1.0,
                   help="wall seconds between process samples (default 1)")
    p.add_argument("--instance", type=int, default=None,
                   help="vehicle instance (default: the highest one whose ports are free)")
    p.add_argument("--airframe", default="iris", help="airframe (default iris)")
    p.add_argument("--estimator", choices=("ekf", "truth"), default="ekf",
                   help="the embedded autopilot's estimator (as quadsil up --estimator)")
    p.add_argument("--out", type=Path, default=None,
                   help="keep the processes' logs and the samples here (default: temporary)")
    add_json_option(p)
    p.set_defaults(func=run)


# --------------------------------------------------------------------------- processes
def _node_main(instance: int, endpoint: str, airframe: str) -> None:
    """The mission server of ``quadsil up --missions zenoh`` in its own process, on the
    mesh at ``endpoint``, until SIGTERM."""
    from quadsil.bridge.offboard.offboard_node import NodeConfig
    from quadsil.bridge.zenoh.mission_service import MissionServer
    from quadsil.bridge.zenoh.offboard import OffboardMissionService
    from quadsil.bridge.zenoh.session import open_process_session
    from quadsil.bridge.zenoh.telemetry import TelemetryPublisher
    from quadsil.bridge.zenoh.telemetry_schema import vehicle_name
    from quadsil.runtime.zenoh_options import MISSION_RATES
    from quadsil.vehicle.flight_vehicle import flight_airframe

    logging.basicConfig(level=logging.WARNING,
                        format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    stop = threading.Event()
    for s in (signal.SIGTERM, signal.SIGINT):
        signal.signal(s, lambda *_: stop.set())
    name = vehicle_name(instance)
    session = open_process_session(connect=endpoint)
    pub = server = None
    try:
        pub = TelemetryPublisher(session, name, MISSION_RATES)
        cfg = NodeConfig(instance=instance, airframe=flight_airframe(airframe))
        # Holding the API link's port between flights (``up`` frees it for MAVSDK scripts):
        # on a shared machine another program's offboard node may bind 14540+i between two
        # flights and fly this autopilot (seen with concurrent test runs).
        svc = OffboardMissionService(cfg, pub, hold_port=True)
        svc.watch_truth(session, name)  # a crash fails the flight (the node sees only estimates)
        server = MissionServer(session, name, svc)
        print(f"soak node: mission server for {name} up", flush=True)
        stop.wait()
        svc.abort("soak is stopping")
        svc.join(10.0)
        svc.close()
    finally:
        if server is not None:
            server.close()
        if pub is not None:
            pub.close()
        session.close()


def _instance_free(i: int) -> bool:
    from quadsil.runtime.instance_ports import taken_port

    return taken_port(i, node=True) is None


def _commands(instance: int, endpoint: str, airframe: str, out: Path,
              estimator: str = "ekf") -> list[tuple[str, list]]:
    py = [sys.executable, "-m", "quadsil"]
    i = str(instance)
    vehicle = [*py, "vehicle", "--airframe", airframe, "--instance", i, "--lockstep",
               "--no-log", "--out", str(out / "vehicle"), "--zenoh-connect", endpoint]
    autopilot = [*py, "autopilot", "--instance", i, "--airframe", airframe,
                 "--estimator", estimator, "--params-dir", str(out / "params"),
                 "--offboard-lockstep", "--zenoh-connect", endpoint]
    node = [sys.executable, "-c", "from quadsil.benchmarks.soak import _node_main; "
            f"_node_main({instance}, {endpoint!r}, {airframe!r})"]
    return [("vehicle", vehicle), ("autopilot", autopilot), ("node", node)]


# --------------------------------------------------------------------------- sampling
@dataclass
class Sampler:
    """Samples RSS, FDs and threads of each process every ``period_s`` in a thread."""

    procs: dict  # role -> psutil.Process
    sim_time: object  # () -> float, the vehicle's simulated seconds
    battery: object  # () -> float | None, the autopilot's battery_remaining
    period_s: float
    samples: list = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def take(self) -> None:
        import psutil

        row: dict = {"wall": time.monotonic(), "sim_s": self.sim_time(),
                     "battery": self.battery()}
        for role, p in self.procs.items():
            try:
                with p.oneshot():
                    row[role] = {"rss": p.memory_info().rss, "fds": p.num_fds(),
                                 "threads": p.num_threads()}
            except (psutil.NoSuchProcess, psutil.AccessDenied):
                row[role] = None
        self.samples.append(row)

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self.take()

    def start(self) -> None:
        self.take()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        self.take()


class Telemetry:
    """Subscribes to every topic of the vehicle: counts messages, keeps the simulated time and
    the battery, and the raw messages of the flight in progress (written out if it fails)."""

    def __init__(self, session, vehicle: str) -> None:
        self.counts: dict[str, int] = {}
        self.t = 0.0
        self.battery: float | None = None
        self.crashed_t: float | None = None  # simulated time of the first "crashed" truth
        self.flight: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(f"quadsil/{vehicle}/**", self._on_sample)

    def _on_sample(self, sample) -> None:
        topic = str(sample.key_expr).split("/", 2)[-1]
        data = sample.payload.to_bytes()
        with self._lock:
            self.counts[topic] = self.counts.get(topic, 0) + 1
            self.flight.append((topic, data))
        if topic == "truth" and self.crashed_t is None and b'"crashed"' in data:
            with contextlib.suppress(ValueError, KeyError, TypeError):
                msg = json.loads(data)
                if msg.get("contact") == "crashed":
                    self.crashed_t = float(msg["t"])
        if topic == "status":  # the autopilot's clock, 10 Hz of simulated time
            with contextlib.suppress(ValueError, AttributeError, TypeError, KeyError):
                msg = json.loads(data)
                self.t = max(self.t, float(msg["t"]))
                self.battery = msg.get("battery_remaining")

    def new_flight(self) -> None:
        with self._lock:
            self.flight = []

    def flight_truth(self) -> dict:
        """Position and yaw of the vehicle at the start and the end of the flight."""
        with self._lock:
            truths = [data for topic, data in self.flight if topic == "truth"]
            states = [data for topic, data in self.flight if topic == "state"]
        out: dict = {}
        for when, data in (("start", truths[:1]), ("end", truths[-1:])):
            with contextlib.suppress(ValueError, KeyError, TypeError, IndexError):
                msg = json.loads(data[0])
                out[f"{when}_pos_enu_m"] = [round(x, 3) for x in msg["pos_enu_m"]]
                out[f"{when}_yaw_rad"] = round(msg["euler_rad"][2], 3)
        with contextlib.suppress(ValueError, KeyError, TypeError, IndexError):
            # the autopilot's yaw estimate against the truth as the flight starts
            err = json.loads(states[0])["euler_rad"][2] - out["start_yaw_rad"]
            out["start_yaw_estimate_error_rad"] = round(math.remainder(err, 2 * math.pi), 3)
        return out

    def dump_flight(self, path: Path) -> None:
        """The messages of the flight in progress as JSON lines [topic, message]."""
        with self._lock:
            rows = list(self.flight)
        with open(path, "w") as fh:
            for topic, data in rows:
                fh.write(f'["{topic}", {data.decode(errors="replace")}]\n')

    def close(self) -> None:
        self._sub.undeclare()


# --------------------------------------------------------------------------- analysis
def _window(samples: list, lo: float, hi: float) -> list:
    return [s for s in samples if lo <= s["sim_s"] <= hi]


def growth(samples: list, role: str, warmup_s: float, window_s: float) -> dict:
    """RSS and FD figures of ``role`` (module doc); None where no samples fall."""
    rows = [s for s in samples if s.get(role)]
    if not rows:
        return {}
    end_t = rows[-1]["sim_s"]
    base = _window(rows, warmup_s, warmup_s + window_s)
    end = _window(rows, max(warmup_s, end_t - window_s), end_t)
    if not base or not end:
        return {}
    rss0 = max(s[role]["rss"] for s in base)
    rss1 = max(s[role]["rss"] for s in end)
    after = [s for s in rows if s["sim_s"] >= warmup_s]
    slope = 0.0
    if len(after) > 2 and after[-1]["sim_s"] > after[0]["sim_s"]:
        import numpy as np

        x = np.array([s["sim_s"] for s in after]) / 3600.0
        y = np.array([s[role]["rss"] for s in after]) / 2**20
        slope = float(np.polyfit(x, y, 1)[0])
    return {
        "rss_start_mb": rows[0][role]["rss"] / 2**20,
        "rss_base_mb": rss0 / 2**20,
        "rss_end_mb": rss1 / 2**20,
        "rss_max_mb": max(s[role]["rss"] for s in rows) / 2**20,
        "rss_growth": (rss1 - rss0) / rss0,
        "rss_slope_mb_per_sim_h": slope,
        "fds_base": max(s[role]["fds"] for s in base),
        "fds_end": max(s[role]["fds"] for s in end),
        "fds_max": max(s[role]["fds"] for s in after),
        "threads_base": max(s[role]["threads"] for s in base),
        "threads_end": max(s[role]["threads"] for s in end),
    }


def missed_steps(vehicle_stats: dict, autopilot_log: str) -> dict:
    """Missed lockstep steps from the vehicle's HIL statistics and the autopilot's log."""
    misses = [int(m.group(1)) for m in _OFFBOARD_MISS.finditer(autopilot_log)]
    stalls = int(vehicle_stats.get("stalls", 0))
    held = int(vehicle_stats.get("held_boot_steps", 0))
    steps, answers = int(vehicle_stats.get("steps", 0)), int(vehicle_stats.get("answers", 0))
    return {
        "vehicle_steps": steps,
        "vehicle_answers": answers,
        "stalls": stalls,
        "held_boot_steps": held,
        "unanswered_steps": max(0, steps - answers),
        "offboard_lockstep_misses": max(misses, default=0),
        "missed": stalls + held + max(0, steps - answers) + max(misses, default=0),
    }


# --------------------------------------------------------------------------- run
def _wait_server(vehicle, procs: dict, timeout_s: float) -> None:
    from quadsil.bridge.zenoh.client import NoServerError

    deadline = time.monotonic() + timeout_s
    while True:
        for role, p in procs.items():
            if p.poll() is not None:
                raise RuntimeError(f"the {role} process exited with code {p.returncode}")
        try:
            if vehicle.status().get("state") == "idle":
                return
        except NoServerError:
            pass
        if time.monotonic() > deadline:
            raise RuntimeError(f"no mission server answered within {timeout_s:g} s")
        time.sleep(0.2)


def _settle(vehicle) -> None:
    """After a failed flight: stop a mission still running and wait until it has ended."""
    from quadsil.bridge.zenoh.client import MissionError

    with contextlib.suppress(MissionError):
        vehicle.stop()
    with contextlib.suppress(MissionError, TimeoutError):
        vehicle.wait(timeout_sim_s=120.0, stall_s=60.0)


def soak(sim_minutes: float, mission: str, out: Path, instance: int, airframe: str = "iris",
         warmup_s: float = 120.0, window_s: float = 120.0, sample_s: float = 1.0,
         estimator: str = "ekf") -> dict:
    """Run the soak (module doc); the figures as a dict."""
    import psutil

    from quadsil.bridge.zenoh.client import (
        MissionError,
        Vehicle,
    )
    from quadsil.bridge.zenoh.session import (
        free_tcp_port,
        loopback_endpoint,
        open_session,
    )
    from quadsil.bridge.zenoh.telemetry_schema import vehicle_name
    from quadsil.runtime.processes import stop_all

    out.mkdir(parents=True, exist_ok=True)
    endpoint = loopback_endpoint(free_tcp_port())
    session = open_session(listen=[endpoint])
    name = vehicle_name(instance)
    procs: list[tuple[str, subprocess.Popen]] = []
    logs = []
    flights: list[dict] = []
    telemetry = None
    sampler = None
    wall0 = time.monotonic()
    try:
        for role, cmd in _commands(instance, endpoint, airframe, out, estimator):
            fh = open(out / f"{role}.log", "w")  # noqa: SIM115 - closed below
            logs.append(fh)
            procs.append((role, subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=fh,
                                                 stderr=subprocess.STDOUT)))
        telemetry = Telemetry(session, name)
        sampler = Sampler({r: psutil.Process(p.pid) for r, p in procs} |
                          {"client": psutil.Process(os.getpid())},
                          lambda: telemetry.t, lambda: telemetry.battery,
                          sample_s)  # fmt: skip
        with Vehicle(name, session=session, timeout_s=10.0) as v:
            _wait_server(v, dict(procs), 120.0)
            sampler.start()
            fly_wall0 = time.monotonic()
            failures = 0
            while telemetry.t < sim_minutes * 60.0:
                t0, w0 = telemetry.t, time.monotonic()
                telemetry.new_flight()
                try:
                    st = v.fly(mission, stall_s=60.0)
                    ok, reason = True, ""
                except (MissionError, TimeoutError) as exc:
                    st, ok, reason = getattr(exc, "status", None) or {}, False, str(exc)
                if telemetry.crashed_t is not None:  # the mission service may not notice
                    ok = False
                    reason = (f"the vehicle crashed at t = {telemetry.crashed_t:.2f} s"
                              + (f" ({reason})" if reason else f" (mission {st.get('state')})"))
                flights.append({"ok": ok, "reason": reason, "sim_start_s": t0,
                                "sim_end_s": telemetry.t, "wall_s": time.monotonic() - w0,
                                "mission_t": st.get("mission_t"), **telemetry.flight_truth()})
                print(f"soak: flight {len(flights)} {'completed' if ok else 'FAILED: ' + reason}"
                      f" at t = {telemetry.t / 60:.1f} sim min, yaw "
                      f"{flights[-1].get('start_yaw_rad')} -> {flights[-1].get('end_yaw_rad')} rad"
                      f" (estimate off by {flights[-1].get('start_yaw_estimate_error_rad')}) "
                      f"({time.monotonic() - fly_wall0:.0f} s wall)", flush=True)
                if not ok:
                    telemetry.dump_flight(out / f"flight-{len(flights):03d}.jsonl")
                if telemetry.crashed_t is not None:
                    print("soak: the vehicle crashed (it cannot take off again): stopping",
                          flush=True)
                    break
                failures = 0 if ok else failures + 1
                if not ok:  # end what may still run before the next start
                    _settle(v)
                if failures >= 3:
                    print("soak: 3 flights failed in a row: stopping", flush=True)
                    break
                if any(p.poll() is not None for _r, p in procs):
                    print("soak: a process exited: stopping", flush=True)
                    break
            fly_wall = time.monotonic() - fly_wall0
            sim_end = telemetry.t
            sampler.stop()
    finally:
        exited = {role: p.poll() for role, p in procs}
        stop_all(procs)
        for fh in logs:
            fh.close()
        if telemetry is not None:
            telemetry.close()
        session.close()
    samples = sampler.samples if sampler is not None else []
    (out / "samples.json").write_text(json.dumps(samples))
    vstats = {}
    with contextlib.suppress(OSError, ValueError):
        vstats = json.loads((out / "vehicle" / "manifest.json").read_text()).get("stats") or {}
    miss = missed_steps(vstats, (out / "autopilot.log").read_text(errors="replace"))
    per_process = {role: growth(samples, role, warmup_s, window_s)
                   for role in (*PRODUCT, "client")}  # fmt: skip
    checks = {
        "rss_growth_below_10pct": all(
            per_process[r].get("rss_growth", 1.0) < MAX_RSS_GROWTH for r in PRODUCT),
        "no_fd_growth": all(
            per_process[r].get("fds_end", 1) <= per_process[r].get("fds_base", 0)
            for r in PRODUCT),
        "no_missed_steps": miss["missed"] == 0,
        "all_flights_completed": bool(flights) and all(f["ok"] for f in flights),
        "flew_the_whole_time": sim_end >= sim_minutes * 60.0,
        "no_process_died": all(rc is None for rc in exited.values()),
    }  # fmt: skip
    return {
        "mission": mission,
        "airframe": airframe,
        "estimator": estimator,
        "instance": instance,
        "sim_minutes_target": sim_minutes,
        "sim_s": sim_end,
        "wall_s": fly_wall,
        "total_wall_s": time.monotonic() - wall0,
        "real_time_factor": sim_end / fly_wall if fly_wall > 0 else 0.0,
        "flights": len(flights),
        "flights_completed": sum(f["ok"] for f in flights),
        "crashed_at_sim_s": telemetry.crashed_t if telemetry is not None else None,
        "flight_log": flights,
        "warmup_sim_s": warmup_s,
        "window_sim_s": window_s,
        "processes": per_process,
        "missed_steps": miss,
        "vehicle_stats": vstats,
        "telemetry_messages": dict(telemetry.counts) if telemetry is not None else {},
        "samples": len(samples),
        "checks": checks,
        "passed": all(checks.values()),
        "load_average_1min": os.getloadavg()[0],
        "out": str(out),
    }


def _print(r: dict) -> None:
    print(f"soak: {r['flights_completed']}/{r['flights']} x {r['mission']} flown, "
          f"{r['sim_s'] / 60:.1f} simulated min in {r['wall_s']:.0f} s wall "
          f"({r['real_time_factor']:.1f}x real time), load average {r['load_average_1min']:.1f}")
    print(f"  baseline after {r['warmup_sim_s'] / 60:g} sim min, windows of "
          f"{r['window_sim_s'] / 60:g} sim min (largest value in each)")
    print(f"  {'process':<10}{'RSS base':>10}{'RSS end':>10}{'growth':>9}{'MB/sim h':>10}"
          f"{'FDs base':>10}{'FDs end':>9}{'threads':>9}")
    for role, g in r["processes"].items():
        if not g:
            print(f"  {role:<10} (no samples)")
            continue
        print(f"  {role:<10}{g['rss_base_mb']:>8.1f}MB{g['rss_end_mb']:>8.1f}MB"
              f"{100 * g['rss_growth']:>8.1f}%{g['rss_slope_mb_per_sim_h']:>10.2f}"
              f"{g['fds_base']:>10}{g['fds_end']:>9}{g['threads_base']:>5}->{g['threads_end']}")
    m = r["missed_steps"]
    print(f"  lockstep: {m['vehicle_steps']} steps, {m['vehicle_answers']} answers, "
          f"{m['stalls']} stalls, {m['held_boot_steps']} held boot steps, "
          f"{m['unanswered_steps']} unanswered, {m['offboard_lockstep_misses']} offboard "
          f"misses -> {m['missed']} missed")
    total = sum(r["telemetry_messages"].values())
    print(f"  telemetry received: {total} messages "
          + ", ".join(f"{k} {v}" for k, v in sorted(r["telemetry_messages"].items())))
    for check, ok in r["checks"].items():
        print(f"  {'PASS' if ok else 'FAIL'} {check.replace('_', ' ')}")
    print(f"soak: {'PASSED' if r['passed'] else 'FAILED'}")


def run(args: argparse.Namespace) -> int:
    if not args.sim_minutes > 0:
        raise UsageError("--sim-minutes must be positive")
    if args.warmup_sim_minutes < 0 or not args.window_sim_minutes > 0:
        raise UsageError("--warmup-sim-minutes must be >= 0 and --window-sim-minutes > 0")
    if args.warmup_sim_minutes + args.window_sim_minutes > args.sim_minutes:
        raise UsageError("--sim-minutes must cover the warm-up and one window")
    if not args.sample_s > 0:
        raise UsageError("--sample-s must be positive")
    from quadsil.model.reference_layout import mission_from_name
    from quadsil.vehicle.flight_vehicle import FLIGHT_AIRFRAMES

    try:
        mission_from_name(args.mission)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if args.airframe not in FLIGHT_AIRFRAMES:
        raise UsageError(f"unknown airframe {args.airframe!r}")
    instance = args.instance
    if instance is None:
        instance = next((i for i in range(9, -1, -1) if _instance_free(i)), None)
        if instance is None:
            raise UsageError("no free instance (ports 4560+i, 18570+i, 14580+i, 14540+i)")
    elif not 0 <= instance <= 9:
        raise UsageError("--instance must be between 0 and 9")
    elif not _instance_free(instance):
        raise UsageError(f"instance {instance}: a port is in use; try another --instance")
    with contextlib.ExitStack() as stack:
        out = args.out or Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="soak-")))
        print(f"soak: {args.sim_minutes:g} simulated minutes of {args.mission} at --speed max "
              f"with telemetry, instance {instance}, estimator {args.estimator}", flush=True)
        result = soak(args.sim_minutes, args.mission.lower(), Path(out), instance, args.airframe,
                      60.0 * args.warmup_sim_minutes, 60.0 * args.window_sim_minutes,
                      args.sample_s, args.estimator)  # fmt: skip
        if args.out is None:
            result["out"] = None
    _print(result)
    if args.json:
        write_json_atomic(args.json, result)
    return 0 if result["passed"] else 1
