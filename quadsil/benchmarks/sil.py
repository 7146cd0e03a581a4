"""``quadsil bench sil``: vehicle + embedded autopilot in lockstep, as fast as possible.

Starts ``quadsil vehicle --lockstep`` as its own process and runs the autopilot (HIL client,
flight core and MAVLink endpoint with its default telemetry streams on both links) in this
process, so the two share the machine's cores as in ``quadsil up``. The autopilot arms,
takes off to MIS_TAKEOFF_ALT and hovers; the real-time factor is simulated time over wall
time during the hover window (``--duration`` simulated seconds). Prints the figures and with
``--json FILE`` writes ``{"rtf", "steps_per_s", "sim_s", "wall_s", "hold_error_m", ...}``.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import time

import psutil

from quadsil.benchmarks.common import add_json_option, write_json_atomic
from quadsil.runtime.errors import UsageError


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sil", help="vehicle + embedded autopilot lockstep real-time factor")
    p.add_argument("--duration", type=float, default=60.0, help="hover window, simulated s")
    p.add_argument("--instance", type=int, default=None, help="default: the first free one")
    p.add_argument("--airframe", default="iris", help="airframe (default iris)")
    p.add_argument("--estimator", choices=("ekf", "truth"), default="ekf",
                   help="the autopilot's estimator (default ekf)")
    add_json_option(p)
    p.set_defaults(func=run)


def _cpu(p: psutil.Process) -> float:
    t = p.cpu_times()
    return t.user + t.system


def run(args: argparse.Namespace) -> int:
    if not args.duration > 0:
        raise UsageError("--duration must be positive")
    from quadsil.autopilot.process import (
        Autopilot,
        free_instance,
    )
    from quadsil.bridge.mavlink.px4_enums import Px4Mode

    if args.instance is None:
        args.instance = free_instance()
        if args.instance is None:
            raise UsageError("no free vehicle instance (ports 4560+i, 18570+i, 14580+i in use)")

    work = tempfile.TemporaryDirectory(prefix="quadsil-bench-sil-")
    veh_cmd = [sys.executable, "-m", "quadsil", "vehicle", "--lockstep", "--no-log"]
    veh_cmd += ["--out", os.path.join(work.name, "vehicle")]
    veh_cmd += ["--instance", str(args.instance), "--airframe", args.airframe]
    veh = subprocess.Popen(veh_cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    veh_ps = psutil.Process(veh.pid)
    st: dict = {"phase": "boot", "err2": 0.0, "n": 0, "max_err": 0.0}
    try:
        ap = Autopilot(
            args.instance,
            args.estimator,
            "px4",
            params_dir=os.path.join(work.name, "params"),
            airframe=args.airframe,
        )
        wall_start = time.monotonic()

        def on_step(a: Autopilot) -> None:
            c = a.core
            t = c.time_usec
            if st["phase"] == "boot":
                if time.monotonic() - wall_start > 120:
                    a.stop()
                if c.est.local_valid and c.home.valid:
                    c.arm(True, False)
                    c.takeoff(None)
                    st["phase"] = "takeoff"
            elif st["phase"] == "takeoff":
                if c.commander.mode == Px4Mode.AUTO_LOITER and not c.commander.landed:
                    st.update(phase="hover", t0=t, w0=time.monotonic(), s0=a.steps)
                    st.update(c0=time.process_time(), v0=_cpu(veh_ps))
            elif st["phase"] == "hover":
                sp = c.nav.sp.pos
                p = c.est.pos_ned
                e = math.sqrt(sum((p[i] - sp[i]) ** 2 for i in range(3)))
                st["err2"] += e * e
                st["n"] += 1
                st["max_err"] = max(st["max_err"], e)
                if t - st["t0"] >= args.duration * 1e6:
                    st.update(phase="done", t1=t, w1=time.monotonic(), s1=a.steps)
                    st.update(c1=time.process_time(), v1=_cpu(veh_ps))
                    a.stop()
            if not c.commander.armed and st["phase"] in ("takeoff", "hover"):
                st["phase"] = "failed"
                a.stop()

        ap.on_step = on_step
        ap.run()
    finally:
        with contextlib.suppress(ProcessLookupError):
            os.kill(veh.pid, signal.SIGTERM)
        try:
            veh.wait(10)
        except subprocess.TimeoutExpired:
            os.kill(veh.pid, signal.SIGKILL)
            veh.wait(5)
        work.cleanup()
    if st["phase"] != "done":
        print(f"bench sil: did not reach a steady hover (phase {st['phase']})", file=sys.stderr)
        return 1
    sim_s = (st["t1"] - st["t0"]) * 1e-6
    wall_s = st["w1"] - st["w0"]
    steps = st["s1"] - st["s0"]
    res = {
        "rtf": sim_s / wall_s,
        "steps_per_s": steps / wall_s,
        "sim_s": sim_s,
        "wall_s": wall_s,
        "rate_hz": steps / sim_s,
        "hold_rms_error_m": math.sqrt(st["err2"] / max(1, st["n"])),
        "hold_max_error_m": st["max_err"],
        # CPU time per step of each process: what the machine's load does not change
        "autopilot_cpu_us_per_step": (st["c1"] - st["c0"]) / steps * 1e6,
        "vehicle_cpu_us_per_step": (st["v1"] - st["v0"]) / steps * 1e6,
        "load_average_1min": os.getloadavg()[0],
        "estimator": args.estimator,
        "airframe": args.airframe,
        "cpus": os.cpu_count(),
    }
    print(
        f"sil: {res['rtf']:.1f}x real time ({res['steps_per_s']:.0f} steps/s at "
        f"{res['rate_hz']:.0f} Hz) over {sim_s:.0f} s of hover; hold error (estimate vs "
        f"setpoint) rms {res['hold_rms_error_m']:.3f} m, max {res['hold_max_error_m']:.3f} m"
    )
    print(
        f"cpu per step: autopilot {res['autopilot_cpu_us_per_step']:.0f} us, vehicle "
        f"{res['vehicle_cpu_us_per_step']:.0f} us (load average {res['load_average_1min']:.1f} "
        f"on {res['cpus']} cpus)"
    )
    if args.json:
        write_json_atomic(args.json, res)
    return 0
