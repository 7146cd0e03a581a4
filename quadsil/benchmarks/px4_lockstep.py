"""``quadsil bench px4-lockstep``: PX4 SITL flights in full lockstep, their indices and latency.

Runs ``quadsil fly <mission> --autopilot px4 --speed S`` (needs ``QUADSIL_PX4_BUILD``) for each
``--speeds`` value, ``--repeat`` times, with PX4's high-rate log profile
(``SDLOG_PROFILE=17``), and reports per run: the SIL IAE per axis and its ratio to the bound
``1.5 * offline + floor``, the real-time factor of the flight, the vehicle's holds and misses
for the offboard node (its manifest's ``lockstep_participants``), and the setpoint latency
from PX4's own ulog: each ``vehicle_attitude_setpoint`` is matched by its thrust to the node's
setpoint for a state sample (timeseries.csv), and latency = the setpoint's timestamp - the
sample's ``time_usec`` (p50, p99, max; needs ``pip install pyulog``). A setpoint stamped at most
one estimator period after its sample was inside PX4 before the control step that uses it.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from quadsil.benchmarks.common import add_json_option, work_directory, write_json_atomic
from quadsil.runtime.errors import UsageError

AXES = ("x", "y", "z")
WALL_TIMEOUT_S = 600.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("px4-lockstep",
                       help="PX4 SITL flights in full lockstep: indices, rtf, setpoint latency")
    p.add_argument("--mission", default="circle", help="mission flown (default circle)")
    p.add_argument("--speeds", default="max", help="comma-separated --speed values (default max)")
    p.add_argument("--repeat", type=int, default=1, help="runs per speed (default 1)")
    p.add_argument("--seed", type=int, default=0, help="vehicle seed (default 0)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="fly only the first S seconds (default: the whole mission)")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="keep the run directories under DIR")
    add_json_option(p)
    p.set_defaults(func=run)


def setpoint_latency_us(ulog_path: Path, timeseries: Path) -> np.ndarray:
    """Latency (us) of each attitude setpoint PX4 published in OFFBOARD after the mission's
    start, from the state sample whose answer it carries (matched by thrust)."""
    from pyulog import ULog

    log = ULog(str(ulog_path), ["vehicle_attitude_setpoint"])
    sp = log.get_dataset("vehicle_attitude_setpoint").data
    t_pub = sp["timestamp"].astype(np.int64)
    thrust = -sp["thrust_body[2]"].astype(np.float64)
    data = np.genfromtxt(timeseries, delimiter=",", names=True)
    mission = data[(data["phase"] == 2) & np.isfinite(data["sp_thrust_norm"])]
    t_sample = mission["time_usec"].astype(np.int64)
    sample_thrust = mission["sp_thrust_norm"].astype(np.float32).astype(np.float64)
    keep = (t_pub >= t_sample[0]) & (t_pub <= t_sample[-1])
    out = []
    for tp, th in zip(t_pub[keep], thrust[keep], strict=True):
        hi = np.searchsorted(t_sample, tp, side="right")  # samples at or before tp
        lo = max(0, hi - 50)
        cand = np.nonzero(np.abs(sample_thrust[lo:hi] - th) < 1e-6)[0]
        if len(cand):
            out.append(tp - t_sample[lo + cand[-1]])
    return np.asarray(out, dtype=np.int64)


def ulog_start_s(ulog_path: Path) -> float:
    """The simulated time PX4's logger started (the ULog header's timestamp, near the end of
    PX4's startup script), in seconds."""
    with open(ulog_path, "rb") as f:
        header = f.read(16)
    return int.from_bytes(header[8:16], "little") * 1e-6


def mission_start_s(timeseries: Path) -> float | None:
    """The autopilot time of the mission's t = 0 (the node moves it on when arming is late)."""
    data = np.genfromtxt(timeseries, delimiter=",", names=True)
    mission = data[data["phase"] == 2]
    if not len(mission):
        return None
    return round(float(mission["time_usec"][0]) * 1e-6 - float(mission["t_s"][0]), 3)


def _one(args: argparse.Namespace, speed: str, k: int, work: Path) -> dict:
    out = work / f"{args.mission}-{speed}-{k}"
    summary = work / f"{args.mission}-{speed}-{k}.json"
    cmd = [sys.executable, "-m", "quadsil", "fly", args.mission, "--autopilot", "px4",
           "--speed", speed, "--seed", str(args.seed), "--param", "SDLOG_PROFILE=17",
           "--no-plot", "--no-zenoh", "--quiet", "--out", str(out), "--json", str(summary)]
    if args.duration is not None:
        cmd += ["--duration", f"{args.duration:g}"]
    load0 = os.getloadavg()[0]
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        stdout, stderr = proc.communicate(timeout=WALL_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGTERM)  # quadsil fly stops PX4 and the vehicle on SIGTERM
        stdout, stderr = proc.communicate()
        stderr = f"no end within {WALL_TIMEOUT_S:g} s\n{stderr}"
    if proc.returncode != 0 or not summary.exists():
        return {"speed": speed, "run": k, "failed": (stderr or stdout)[-400:]}
    res = json.loads(summary.read_text())
    veh = json.loads((out / "vehicle" / "manifest.json").read_text())
    row = {"speed": speed, "run": k, "status": res["status"], "load": round(load0, 2),
           "rtf": round(res["sim_s"] / res["wall_s"], 2) if res.get("wall_s") else None}
    for a in AXES:
        sil, off = res["sil"][a]["iae"], res["offline"][a]["iae"]
        floor = res["sensor_floor"][a]
        row[f"iae_{a}"] = round(sil, 4)
        row[f"bound_{a}"] = round(sil / (1.5 * off + floor), 3)
    gate = veh.get("lockstep_participants") or {}
    row.update(holds=gate.get("holds"), misses=gate.get("misses"),
               max_hold_s=gate.get("max_hold_s"))
    ulogs = sorted(out.glob("px4-*/log/*/*.ulg"))
    if ulogs:  # PX4's boot must end inside the vehicle's quiet boot
        row["px4_boot_s"] = round(ulog_start_s(ulogs[-1]), 3)
    row["mission_start_s"] = mission_start_s(out / "timeseries.csv")
    try:
        lat = setpoint_latency_us(ulogs[-1], out / "timeseries.csv") if ulogs else None
    except ImportError:
        lat = None
        row["latency"] = "pip install pyulog for the setpoint latency"
    if lat is not None and len(lat):
        row.update(latency_n=int(len(lat)), latency_p50_us=int(np.percentile(lat, 50)),
                   latency_p99_us=int(np.percentile(lat, 99)), latency_max_us=int(lat.max()))
    return row


def run(args: argparse.Namespace) -> int:
    if not os.environ.get("QUADSIL_PX4_BUILD", "").strip():
        raise UsageError("QUADSIL_PX4_BUILD is not set: point it at a PX4 SITL build directory")
    if args.repeat < 1:
        raise UsageError("--repeat must be at least 1")
    rows = []
    work, tmp = work_directory(args.keep, "quadsil-bench-px4-")
    try:
        for speed in [s.strip() for s in args.speeds.split(",") if s.strip()]:
            for k in range(args.repeat):
                row = _one(args, speed, k, work)
                rows.append(row)
                print(json.dumps(row), flush=True)
    finally:
        if tmp is not None:
            tmp.cleanup()
    if args.json is not None:
        write_json_atomic(args.json, {"mission": args.mission, "seed": args.seed, "runs": rows})
    return 0 if all("failed" not in r for r in rows) else 1
