"""``quadsil bench batch``: vehicle-steps per second of the batched offline loop.

N vehicles (default 1,000) fly the 20 s circle with RFBL+NHDO, RK4 at 1 kHz, each with its
own disturbance amplitude, in one call of the compiled batch loop (sim/offline_kernel.py:
structure-of-arrays blocks of vehicles, SIMD over the vehicles of a block, blocks in parallel
on every core); the baseline is N = 1 in the same process. Compilation is excluded by a
warm-up. Besides the wall-clock rate it prints the rate per CPU-second of this process and
the load average, since other processes on the machine take cores away.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace

from quadsil.benchmarks.common import add_json_option, write_json_atomic
from quadsil.runtime.errors import UsageError
from quadsil.runtime.offline_runs import make_config
from quadsil.sim.runner import run_batch

TARGET = 2.0e6


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("batch", help="batched offline loop speed (vehicle-steps/s)")
    parser.add_argument("-n", type=int, default=1000, help="vehicles in the batch")
    parser.add_argument("--duration", type=float, default=20.0, help="simulated seconds")
    add_json_option(parser)
    parser.set_defaults(func=run)


def _rate(n: int, duration_s: float) -> tuple[float, float]:
    """(vehicle-steps per wall-clock second, per CPU-second of this process)."""
    base = make_config("circle", log_every=0, duration_s=duration_s)
    configs = [replace(base, disturbance=f"all=harmonic:{0.05 + 0.2 * k / max(n, 1)!r}:2")
               for k in range(n)]
    start, cpu = time.perf_counter(), time.process_time()
    run_batch(configs)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    steps = n * base.n_steps
    return steps / wall, steps / max(cpu, 1e-9)


def run(args: argparse.Namespace) -> int:
    if args.n < 1 or not args.duration > 0:
        raise UsageError("-n must be at least 1 and --duration positive")
    run_batch([make_config("circle", log_every=0, duration_s=0.1)] * 2)  # warm-up / compile
    load_before = os.getloadavg()[0]
    single, single_cpu = _rate(1, args.duration)
    batch, batch_cpu = _rate(args.n, args.duration)
    print(f"batched offline loop, circle {args.duration:g} s, RFBL+NHDO, RK4 at 1 kHz, "
          f"{os.cpu_count()} cores, load average {load_before:.1f} -> {os.getloadavg()[0]:.1f}")
    print(f"  N = 1:     {single:,.0f} vehicle-steps/s  ({single_cpu:,.0f} per CPU-second)")
    print(f"  N = {args.n}: {batch:,.0f} vehicle-steps/s  ({batch_cpu:,.0f} per CPU-second; "
          f"{batch / single:.1f}x N = 1; {batch / TARGET:.2f}x the 2M target)")
    if args.json:
        write_json_atomic(args.json, {"n": args.n, "vehicle_steps_per_s": batch,
                                      "ratio_to_single": batch / single})
    return 0
