"""``quadsil bench sim``: simulated seconds per wall second of the offline runner.

The 20 s circle with RFBL+NHDO, RK4 at 1 kHz, physical model (eq. 1) with feed-forward,
no time-series logging. Compilation and thread start-up are excluded by a warm-up run; the
figure is the median of ``--repeat`` timed runs.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

from quadsil.benchmarks.common import add_json_option, write_json_atomic
from quadsil.runtime.offline_runs import make_config
from quadsil.sim.runner import run_offline

TARGET_RTF = 50.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("sim", help="offline runner speed (simulated s per wall s)")
    parser.add_argument("--repeat", type=int, default=5,
                        help="runs; the median is reported (default 5)")
    parser.add_argument("--dt", type=float, default=1e-3, help="RK4 step, s (default 0.001)")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the interpreted baseline (the same loop with numba disabled)")
    add_json_option(parser)
    parser.set_defaults(func=run)


def measure(repeat: int = 5, dt_s: float = 1e-3) -> dict:
    config = make_config("circle", model="physical", feedforward=True, dt_s=dt_s, log_every=0)
    run_offline(config)  # warm-up: compile (or load the cache) and start the thread pool
    walls = []
    for _ in range(max(1, repeat)):
        start = time.perf_counter()
        result = run_offline(config)
        walls.append(time.perf_counter() - start)
    wall = statistics.median(walls)
    return {"rtf": config.duration / wall, "sim_s": config.duration, "wall_s": wall,
            "dt": dt_s, "status": result.status}


_BASELINE_SCRIPT = """
import json, time
from quadsil.runtime.offline_runs import make_config
from quadsil.sim.runner import run_offline
c = make_config("circle", model="physical", feedforward=True, duration_s=%r, dt_s=%r, log_every=0)
start = time.perf_counter(); run_offline(c); wall = time.perf_counter() - start
print(json.dumps({"rtf": c.duration / wall}))
"""


def interpreted_baseline(sim_s: float = 1.0, dt_s: float = 1e-3) -> float:
    """Real-time factor of the same loop interpreted by CPython (NUMBA_DISABLE_JIT=1).

    numba reads that variable at import, so the baseline runs in a child process.
    """
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    proc = subprocess.run([sys.executable, "-c", _BASELINE_SCRIPT % (sim_s, dt_s)], env=env,
                          capture_output=True, text=True, timeout=600, check=True)
    return float(json.loads(proc.stdout.strip().splitlines()[-1])["rtf"])


def run(args: argparse.Namespace) -> int:
    figures = measure(args.repeat, args.dt)
    print(f"offline runner, circle 20 s, RFBL+NHDO, physical model, RK4 dt = {args.dt:g} s")
    print(f"  {figures['sim_s']:.1f} simulated s in {figures['wall_s'] * 1e3:.1f} ms wall "
          f"(median of {args.repeat}) -> {figures['rtf']:.0f}x real time "
          f"({figures['rtf'] / TARGET_RTF:.1f}x the 50x target)")
    out = {k: figures[k] for k in ("rtf", "sim_s", "wall_s", "dt")}
    if not args.no_baseline:
        base = interpreted_baseline(1.0, args.dt)
        out["interpreted_rtf"] = base
        print(f"  interpreted baseline (numba disabled, 1 s simulated): {base:.2f}x real time "
              f"-> compiled is {figures['rtf'] / base:.0f}x faster")
    if args.json:
        write_json_atomic(args.json, out)
    return 0
