"""``quadsil bench fly``: the wall time of ``quadsil fly <mission> --speed max``.

Runs the real command (``python -m quadsil fly <mission> --speed max --no-plot``)
``--repeat`` times and reports per run, best and median: ``wall_s`` (the flight phase as the
node measures it), ``sim_s``, ``rtf``; ``startup_s`` (``connect_s`` + ``premission_s``, from
the run's link.tlog) and ``after_s``; each process's CPU per 4 ms step in flight and their
sum; each main thread's wait on the run queue and involuntary switches per step (Linux's
/proc files, cpu_sampler.py);
``host_loop_s`` (the host's speed before the run), ``wall_per_loop`` = wall_s / host_loop_s,
``sampler_cpu_pct`` (the sampler's own CPU); the circle's medians against the ``TARGET_*``.
Extra ``quadsil fly`` options go in ``--fly-args`` (with the ``=``: ``--fly-args=--no-zenoh``);
``--json FILE`` writes ``{"runs": [...], "best": {...}, "median": {...}, ...}``.

``--against PYTHON`` compares two builds on a host whose speed moves within minutes: each
repeat runs ``quadsil fly`` with that interpreter (A: another quadsil installed, e.g. a
baseline checkout's venv) and with this one (B), A and B going first in turn so that a drift
of the host's speed or an edge of going second falls on both; the report adds per figure the
median over the pairs of B / A and in how many pairs B was lower (``"pairs"``, ``"against"``,
``"ratios"`` in the JSON; ``runs``, ``best`` and ``median`` are B's); ``--against-fly-args
ARGS`` pairs runs with other ``quadsil fly`` options (A) the same way. Use an even ``--repeat``.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import statistics
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from quadsil.benchmarks.common import (
    add_json_option,
    command_words,
    host_loop_s,
    work_directory,
    write_json_atomic,
)
from quadsil.benchmarks.cpu_sampler import CpuSampler
from quadsil.runtime.errors import UsageError

TARGET_WALL_S = 1.0  # the 20 s circle's flight in at most 1 s of wall time (20x), median
TARGET_TOTAL_WALL_S = 4.0  # the whole command, warm cache, median
TARGET_CPU_US_PER_STEP = 250.0  # the three processes' CPU per 4 ms step, summed, median
STEP_S = 0.004  # one lockstep step (250 Hz)
SAMPLE_S = 0.02  # CPU counters' sampling period (cpu_sampler.py)
_ODOMETRY_ID = 331
_PROCESSES = ("fly", "autopilot", "vehicle")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("fly", help="wall time of quadsil fly --speed max (flight phase, start-up)")
    p.add_argument("--mission", default="circle", help="mission flown (default circle)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="fly only the first S seconds (default: the whole mission)")
    p.add_argument("--repeat", type=int, default=3, help="runs (best and median reported)")
    p.add_argument("--instance", type=int, default=None, help="default: the first free one")
    p.add_argument("--fly-args", default="", metavar="ARGS",
                   help="more quadsil fly options, one string (e.g. --fly-args=--no-zenoh)")
    p.add_argument("--keep", type=Path, default=None, metavar="DIR",
                   help="keep the run directories under DIR")
    p.add_argument("--against", default=None, metavar="PYTHON",
                   help="alternate each run with one by this interpreter (another quadsil "
                   "installed) and report B/A per pair (module doc)")
    p.add_argument("--against-fly-args", default=None, metavar="ARGS",
                   help="alternate each run with one whose quadsil fly options are ARGS instead "
                   "of --fly-args (A; by --against's interpreter if given), e.g. "
                   "--fly-args=--pin-cpus --against-fly-args=")
    add_json_option(p)
    p.set_defaults(func=run)


def tlog_odometry(path: Path) -> tuple[int | None, list[tuple[int, int]]]:
    """The Unix time (us) of a .tlog's first frame, and (Unix time of the frame in us,
    ODOMETRY time_usec) of every ODOMETRY in it.

    A .tlog is a sequence of [u64 big-endian Unix us][MAVLink frame]; ODOMETRY's time_usec is
    its first payload field (uint64, little-endian; MAVLink orders fields by size).
    """
    data = path.read_bytes()
    out: list[tuple[int, int]] = []
    first = struct.unpack_from(">Q", data, 0)[0] if len(data) >= 8 else None
    i, n = 0, len(data)
    while i + 8 < n:
        stamp = struct.unpack_from(">Q", data, i)[0]
        j = i + 8
        stx = data[j]
        if stx == 0xFD and j + 10 <= n:
            plen = data[j + 1]
            signed = data[j + 2] & 0x01
            msgid = data[j + 7] | (data[j + 8] << 8) | (data[j + 9] << 16)
            total = 10 + plen + 2 + (13 if signed else 0)
            payload = data[j + 10 : j + 10 + plen]
        elif stx == 0xFE and j + 6 <= n:
            plen = data[j + 1]
            msgid = data[j + 5]
            total = 6 + plen + 2
            payload = data[j + 6 : j + 6 + plen]
        else:
            break  # not a frame boundary: stop rather than guess
        if msgid == _ODOMETRY_ID:
            t = int.from_bytes(payload[:8].ljust(8, b"\0"), "little")
            out.append((stamp, t))
        i = j + total
    return first, out


def _kind(pid: int) -> str | None:
    """The kind of a process ``quadsil fly`` started ("autopilot", "vehicle"), else None."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            raw = fh.read()
    except OSError:
        return None
    cmd = command_words(raw.replace(b"\0", b" ").decode(errors="replace").split())
    return next((name for name in ("autopilot", "vehicle") if name in cmd), None)


def cpu_at(samples: list[tuple[float, dict[str, float]]], name: str,
           when: float) -> float | None:
    """Counter ``name`` of :class:`CpuSampler` ``samples`` (a process's CPU seconds, or its
    main thread's ``:runq`` wait and ``:preempted`` count) at Unix time ``when`` (linear
    between samples)."""
    pts = [(t, c[name]) for t, c in samples if name in c]
    if len(pts) < 2 or when < pts[0][0] or when > pts[-1][0]:
        return None
    for (t0, c0), (t1, c1) in zip(pts, pts[1:], strict=False):
        if t0 <= when <= t1:
            return c0 if t1 == t0 else c0 + (c1 - c0) * (when - t0) / (t1 - t0)
    return None


def _free_instance() -> int | None:
    import socket

    from quadsil.autopilot.process import (
        free_instance,
        port_free,
    )
    from quadsil.model.port_layout import api_remote_port

    first = 0
    while first <= 9:
        i = free_instance(first)
        if i is None:
            return None
        if port_free(api_remote_port(i), socket.SOCK_DGRAM):
            return i
        first = i + 1
    return None


#: The figures ``--against`` compares, pair by pair (B / A).
PAIRED = ("wall_s", "total_wall_s", "connect_s", "premission_s", "after_s",
          "fly_cpu_us_per_step", "autopilot_cpu_us_per_step", "vehicle_cpu_us_per_step",
          "cpu_us_per_step")


def pair_ratios(pairs: list[tuple[dict, dict]]) -> dict[str, dict[str, float]]:
    """Per figure of :data:`PAIRED` that both runs of a pair have: the median over the pairs
    of B / A, and how many pairs had B lower and had both."""
    out: dict[str, dict[str, float]] = {}
    for key in PAIRED:
        both = [(a[key], b[key]) for a, b in pairs
                if isinstance(a.get(key), (int, float)) and isinstance(b.get(key), (int, float))
                and a[key] > 0]  # fmt: skip
        if both:
            out[key] = {"median_ratio": statistics.median(b / a for a, b in both),
                        "b_lower": sum(b < a for a, b in both), "pairs": len(both)}
    return out


def interpreter_path(python: str) -> str:
    """``python`` as an absolute path (a relative one from the current directory, a bare name
    from PATH): A's runs start in their work directory."""
    if os.sep in python:
        return os.path.abspath(python)
    return shutil.which(python) or python


def check_interpreter(python: str) -> str:
    """Where ``python`` imports quadsil from, run outside any checkout (and that checkout's
    commit when git knows it); UsageError if it cannot run quadsil."""
    try:
        done = subprocess.run([python, "-c", "import os, quadsil; "
                               "print(os.path.dirname(os.path.abspath(quadsil.__file__)))"],
                              capture_output=True, text=True, timeout=60,
                              cwd=tempfile.gettempdir())  # fmt: skip
    except OSError as exc:
        raise UsageError(f"--against {python}: cannot run it ({exc.strerror}); give the python "
                         "of a virtual environment with quadsil installed") from None
    if done.returncode != 0:
        raise UsageError(f"--against {python}: it cannot import quadsil; install quadsil into "
                         "that environment (pip install -e <checkout>)")
    where = done.stdout.strip()
    try:
        commit = subprocess.run(["git", "-C", where, "describe", "--always", "--dirty"],
                                capture_output=True, text=True, timeout=10).stdout.strip()
    except OSError:
        commit = ""
    return f"{where} ({commit})" if commit else where


def measure_once(args: argparse.Namespace, work: Path, k: int,
                 python: str | None = None, fly_args: str | None = None) -> dict:
    """One ``quadsil fly`` run, by this interpreter or by ``python`` (then from ``work``, so
    that a checkout in the current directory does not shadow what ``python`` has installed),
    with ``fly_args`` (default ``--fly-args``); its figures (see the module doc)."""
    work = work.resolve()
    out = work / f"run{k}"
    summary = work / f"run{k}.json"
    cmd = [python or sys.executable, "-m", "quadsil", "fly", args.mission, "--speed", "max",
           "--no-plot", "--instance", str(args.instance), "--out", str(out), "--json",
           str(summary)]  # fmt: skip
    if args.duration is not None:
        cmd += ["--duration", f"{args.duration:g}"]
    cmd += shlex.split(args.fly_args if fly_args is None else fly_args)
    loop_s = host_loop_s()
    launch = time.time()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True,
                            cwd=work if python is not None else None)
    sampler = CpuSampler(proc.pid, "fly", ("autopilot", "vehicle"), _kind, SAMPLE_S)
    sampler.start()
    try:
        _, err = proc.communicate(timeout=600)
    except subprocess.TimeoutExpired:
        proc.terminate()
        proc.communicate(timeout=30)
        raise
    finally:
        sampler.stop()
    exited = time.time()
    if proc.returncode != 0 or not summary.exists():
        tail = (err or "").strip().splitlines()[-1:] or ["no output"]
        raise RuntimeError(f"quadsil fly exited with code {proc.returncode}: {tail[0]}")
    res = json.loads(summary.read_text())
    manifest = json.loads((out / "manifest.json").read_text())
    t0_usec = int(round(float(manifest["config"]["mission_start_autopilot_s"]) * 1e6))
    end_usec = t0_usec + int(round(float(res["sim_s"]) * 1e6))
    first_frame, odo = tlog_odometry(out / "link.tlog")
    first = first_frame * 1e-6 if first_frame is not None else None
    start = next((s * 1e-6 for s, t in odo if t >= t0_usec), None)
    end = next((s * 1e-6 for s, t in odo if t >= end_usec), None)
    fig: dict = {
        "sim_s": res["sim_s"],
        "wall_s": res["wall_s"],
        "rtf": res["sim_s"] / res["wall_s"] if res["wall_s"] > 0 else None,
        "total_wall_s": exited - launch,
        "status": res.get("status"),
        "host_loop_s": loop_s,
        "wall_per_loop": res["wall_s"] / loop_s,
        "sampler_cpu_pct": 100.0 * sampler.cpu_s / (exited - launch),
    }
    if first is not None and start is not None:
        fig["startup_s"] = start - launch
        fig["connect_s"] = first - launch
        fig["premission_s"] = start - first
    if end is not None:
        fig["tlog_flight_wall_s"] = end - start if start is not None else None
        fig["after_s"] = exited - end
    steps = res["sim_s"] / STEP_S
    if start is not None and end is not None:
        def change(counter: str) -> float | None:
            c0 = cpu_at(sampler.samples, counter, start)
            c1 = cpu_at(sampler.samples, counter, end)
            return None if c0 is None or c1 is None else c1 - c0

        for name in _PROCESSES:
            if (cpu_s := change(name)) is not None:
                fig[f"{name}_cpu_s"] = cpu_s
                fig[f"{name}_cpu_us_per_step"] = cpu_s / steps * 1e6
            if (runq_s := change(f"{name}:runq")) is not None:
                fig[f"{name}_runq_us_per_step"] = runq_s / steps * 1e6
            if (preempted := change(f"{name}:preempted")) is not None:
                fig[f"{name}_preempted_per_step"] = preempted / steps
        per_step = [fig.get(f"{name}_cpu_us_per_step") for name in _PROCESSES]
        if all(v is not None for v in per_step):
            fig["cpu_us_per_step"] = sum(per_step)
    return fig


def _stats(runs: list[dict], fn) -> dict:
    keys = sorted({k for r in runs for k, v in r.items() if isinstance(v, (int, float))})
    out = {}
    for key in keys:
        vals = [r[key] for r in runs if isinstance(r.get(key), (int, float))]
        if vals:
            out[key] = fn(key, vals)
    return out


def run(args: argparse.Namespace) -> int:
    if args.repeat < 1:
        raise UsageError("--repeat must be at least 1")
    if args.duration is not None and not args.duration > 0:
        raise UsageError("--duration must be positive")
    if args.instance is None:
        args.instance = _free_instance()
        if args.instance is None:
            raise UsageError("no free vehicle instance (ports 4560+i, 18570+i, 14580+i, "
                             "14540+i in use)")
    against = None
    paired = args.against is not None or args.against_fly_args is not None
    if args.against is not None:
        args.against = interpreter_path(args.against)
        against = check_interpreter(args.against)
        print(f"A: {args.against} runs quadsil from {against}; B: this one", flush=True)
    if args.against_fly_args is not None:
        print(f"A: quadsil fly options {args.against_fly_args!r}; B: {args.fly_args!r}",
              flush=True)
    if paired and args.repeat % 2:
        print(f"bench fly: --repeat {args.repeat} is odd: A goes first once more than B "
              "(an even number balances the order)", file=sys.stderr)
    work, tmp = work_directory(args.keep, "quadsil-bench-fly-")
    runs: list[dict] = []
    pairs: list[tuple[dict, dict]] = []
    try:
        for k in range(args.repeat):
            try:
                if not paired:
                    fig = measure_once(args, work, k)
                    print(_line(f"run {k + 1}", fig), flush=True)
                else:  # A first in odd pairs, B first in even ones: the order's bias cancels
                    figs = {}
                    for side in ("AB" if k % 2 == 0 else "BA"):
                        a = side == "A"
                        figs[side] = measure_once(args, work, 2 * k + a,
                                                  args.against if a else None,
                                                  args.against_fly_args if a else None)
                        print(_line(f"run {k + 1} {side}", figs[side]), flush=True)
                    fig = figs["B"]
                    pairs.append((figs["A"], fig))
            except RuntimeError as exc:
                print(f"bench fly: run {k + 1}: {exc}", file=sys.stderr)
                return 1
            runs.append(fig)
    finally:
        if tmp is not None:
            tmp.cleanup()
    # best: the lowest of each time (the highest rtf); median of each figure
    best = _stats(runs, lambda key, v: max(v) if key == "rtf" else min(v))
    median = _stats(runs, lambda key, v: statistics.median(v))
    print(_line("best", best))
    print(_line("median", median))
    cpu = [f"{n} {median[f'{n}_cpu_us_per_step']:.0f}" for n in _PROCESSES
           if f"{n}_cpu_us_per_step" in median]
    if cpu:
        print("cpu per 4 ms step in flight (median, us): " + ", ".join(cpu))
    runq = [f"{n} {median[f'{n}_runq_us_per_step']:.0f} us, preempted "
            f"{median.get(f'{n}_preempted_per_step', float('nan')):.2f}" for n in _PROCESSES
            if f"{n}_runq_us_per_step" in median]
    if runq:
        print("main thread waiting on the run queue per step in flight (median): "
              + "; ".join(runq))
    print(f"host: a 3 M-iteration Python loop took {median['host_loop_s']:.3f} s before a run "
          f"(median; about 0.075 s at this host's usual speed); flight wall / loop "
          f"{median['wall_per_loop']:.1f} (median), {best['wall_per_loop']:.1f} (best)")
    print(f"the CPU counters' sampler itself: {median['sampler_cpu_pct']:.1f} % of a cpu "
          f"(median, over the whole command; {SAMPLE_S * 1e3:g} ms period)")
    load = os.getloadavg()[0]
    if args.mission == "circle" and args.duration in (None, 20.0):
        judged = "; ".join(
            f"{what} <= {limit:g} {unit}: {median[key]:{fmt}} {unit}, "
            + ("meets it" if median[key] <= limit else "misses it")
            for what, key, limit, unit, fmt in (
                ("flight", "wall_s", TARGET_WALL_S, "s", ".3f"),
                ("whole command", "total_wall_s", TARGET_TOTAL_WALL_S, "s", ".2f"),
                ("CPU per step", "cpu_us_per_step", TARGET_CPU_US_PER_STEP, "us", ".0f"))
            if key in median)  # fmt: skip
    else:  # another flight's wall time says nothing of the 20 s circle's
        flown = f"{args.duration:g} s of the" if args.duration else "the whole"
        judged = f"not judged: this run flew {flown} {args.mission}"
    print(f"targets, 20 s circle, medians: {judged} (load average {load:.1f} on "
          f"{os.cpu_count()} cpus)")
    ratios = pair_ratios(pairs) if pairs else {}
    if ratios:
        a_median = _stats([a for a, _ in pairs], lambda key, v: statistics.median(v))
        print(_line("A median", a_median))
        print("B / A, median over the pairs (B lower in): " + ", ".join(
            f"{key} {r['median_ratio']:.3f} ({r['b_lower']} of {r['pairs']})"
            for key, r in ratios.items()))
    if args.json:
        doc = {
            "mission": args.mission, "duration_s": args.duration, "fly_args": args.fly_args,
            "runs": runs, "best": best, "median": median, "target_wall_s": TARGET_WALL_S,
            "target_total_wall_s": TARGET_TOTAL_WALL_S,
            "target_cpu_us_per_step": TARGET_CPU_US_PER_STEP,
            "load_average_1min": load, "cpus": os.cpu_count(),
        }  # fmt: skip
        if pairs:
            doc.update(against={"python": args.against, "quadsil": against,
                                "fly_args": args.against_fly_args},
                       pairs=[{"a": a, "b": b} for a, b in pairs], ratios=ratios)
        write_json_atomic(args.json, doc)
    return 0


def _line(label: str, f: dict) -> str:
    def g(key: str, fmt: str) -> str:
        v = f.get(key)
        return format(v, fmt) if isinstance(v, (int, float)) else "-"

    return (f"{label}: {g('sim_s', '.2f')} s flown in {g('wall_s', '.3f')} s wall "
            f"({g('rtf', '.1f')}x real time); start-up {g('startup_s', '.2f')} s (connect "
            f"{g('connect_s', '.2f')} s + pre-mission {g('premission_s', '.2f')} s), landing "
            f"and offline runs {g('after_s', '.2f')} s; whole command {g('total_wall_s', '.2f')} s")
