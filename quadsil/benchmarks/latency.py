"""``quadsil bench latency``: Zenoh telemetry latency between two processes.

A publisher interpreter plays ``--vehicles`` vehicles (default 4) whose ``truth`` topic is
published through :class:`~quadsil.bridge.zenoh.telemetry.TelemetryPublisher` at ``--rate``
Hz (default 250) of simulated time, paced on the wall clock (real time, as ``quadsil up``
runs); every message carries, for this benchmark only, ``wall_ns``: the wall clock
(``time.time_ns``, one clock for every process of the host) when the sample was produced,
just before it is serialised. This process subscribes to ``quadsil/**`` through a loopback
peer session and takes the wall clock first thing in the callback. The figures are the
distribution of receipt minus production over all vehicles, the messages lost, and the
rate received per vehicle. Target: p99 < 5 ms at 250 Hz with 4 vehicles. With ``--tls`` the
link is ``tls/127.0.0.1`` with mutual TLS (a throwaway CA and a certificate per side, made
with openssl by quadsil.bridge.zenoh.certs), what a link between two hosts costs.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from quadsil.benchmarks.common import add_json_option, write_json_atomic
from quadsil.runtime.errors import UsageError

TARGET_P99_MS = 5.0


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("latency", help="Zenoh telemetry latency, publisher -> other process")
    p.add_argument("--vehicles", type=int, default=4, help="vehicles published (default 4)")
    p.add_argument("--rate", type=float, default=250.0, help="Hz per vehicle")
    p.add_argument("--duration", type=float, default=20.0, help="seconds (real time)")
    p.add_argument("--tls", action="store_true", help="over tls/127.0.0.1 with mutual TLS")
    add_json_option(p)
    p.set_defaults(func=run)


def _truth_payload(k: int, vehicle: int) -> dict:
    from quadsil.bridge.zenoh import telemetry_schema as ts

    a = 0.5 * k * 0.004
    v3 = (math.cos(a) + vehicle, math.sin(a), 1.0)
    truth = ts.Truth(
        pos_enu_m=v3,
        vel_enu_m_s=(-0.5 * math.sin(a), 0.5 * math.cos(a), 0.0),
        acc_enu_m_s2=(-0.25 * math.cos(a), -0.25 * math.sin(a), 0.0),
        q_enu_flu=(0.999, 0.01, -0.02, 0.03),
        euler_rad=(0.02, -0.04, 0.06),
        rate_flu_rad_s=(0.01, 0.02, 0.03),
        rotor_speed_rad_s=(600.1, 601.2, 599.3, 600.4),
        rotor_thrust_n=(3.71, 3.72, 3.70, 3.71),
        contact="airborne",
    )
    return ts.payload_dict(truth)


def _publisher_main(
    endpoint: str, vehicles: int, rate_hz: float, duration_s: float, security: str | None = None
) -> None:
    """The publishing process (run by :func:`measure` in its own interpreter); ``security``:
    the path of its security file (tls)."""
    from quadsil.bridge.zenoh import telemetry_schema as ts
    from quadsil.bridge.zenoh.security import load_security
    from quadsil.bridge.zenoh.session import (
        ANY_LOOPBACK_PORT,
        open_session,
    )
    from quadsil.bridge.zenoh.telemetry import TelemetryPublisher

    sec = None if security is None else load_security(security)
    session = open_session(listen=[ANY_LOOPBACK_PORT], connect=[endpoint], security=sec)
    try:
        pubs = [
            TelemetryPublisher(session, ts.vehicle_name(i), {ts.Topic.TRUTH: rate_hz})
            for i in range(vehicles)
        ]
        deadline = time.monotonic() + 30.0
        while not all(p.listened(ts.Topic.TRUTH) for p in pubs):
            if time.monotonic() > deadline:
                raise SystemExit("no subscriber matched within 30 s")
            time.sleep(0.01)
        time.sleep(0.2)
        dt = 1.0 / rate_hz
        n = int(round(duration_s * rate_hz))
        start = time.perf_counter()
        for k in range(1, n + 1):
            wake = start + k * dt
            lag = wake - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
            t = k * dt
            for i, p in enumerate(pubs):
                base = _truth_payload(k, i)

                def build(base=base) -> dict:
                    base["wall_ns"] = time.time_ns()
                    return base

                p.publish(ts.Topic.TRUTH, t, build)
        for p in pubs:
            p.event(n * dt, "end")
        time.sleep(0.5)
        for p in pubs:
            p.close()
    finally:
        session.close()


def measure(
    vehicles: int = 4, rate_hz: float = 250.0, duration_s: float = 20.0, tls: bool = False
) -> dict:
    """The figures (module doc); ``tls``: over mutual TLS with throwaway certificates."""
    if not tls:
        return _measure(vehicles, rate_hz, duration_s, None)
    from quadsil.bridge.zenoh import certs
    from quadsil.bridge.zenoh.security import load_security

    with tempfile.TemporaryDirectory(prefix="quadsil-latency-tls-") as tmp:
        d = Path(tmp)
        ca = certs.make_ca(d)
        files = {}
        for side in ("subscriber", "publisher"):
            cert = certs.make_cert(d, ca, side)
            files[side] = certs.write_security_file(d / f"{side}.toml", ca[0], cert)
        return _measure(vehicles, rate_hz, duration_s, (load_security(files["subscriber"]),
                                                         str(files["publisher"])))  # fmt: skip


def _measure(vehicles: int, rate_hz: float, duration_s: float, tls) -> dict:
    """:func:`measure`; ``tls``: (subscriber's ZenohSecurity, publisher's security file)."""
    from quadsil.bridge.zenoh.session import (
        free_tcp_port,
        loopback_endpoint,
        open_session,
    )

    endpoint = loopback_endpoint(free_tcp_port())
    security, publisher_security = (None, None) if tls is None else tls
    if tls is not None:
        endpoint = endpoint.replace("tcp/", "tls/", 1)
    session = open_session(listen=[endpoint], security=security)
    latencies: dict[str, list[int]] = {}
    times: dict[str, list[float]] = {}
    ended: set[str] = set()
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(sample) -> None:
        now = time.time_ns()
        key = str(sample.key_expr)
        msg = json.loads(sample.payload.to_bytes())
        vehicle = key.split("/")[1]
        with lock:
            if key.endswith("/events"):
                ended.add(vehicle)
                if len(ended) == vehicles:
                    done.set()
                return
            latencies.setdefault(vehicle, []).append(now - int(msg["wall_ns"]))
            times.setdefault(vehicle, []).append(float(msg["t"]))

    code = (
        "from quadsil.benchmarks.latency import _publisher_main; "
        f"_publisher_main({endpoint!r}, {vehicles}, {rate_hz!r}, {duration_s!r}, "
        f"{publisher_security!r})"
    )
    try:
        sub = session.declare_subscriber("quadsil/**", on_sample)
        pub = subprocess.Popen([sys.executable, "-c", code])
        try:
            finished = done.wait(duration_s + 60.0)
            pub.wait(30.0)
        finally:
            if pub.poll() is None:
                pub.kill()
                pub.wait(5.0)
        sub.undeclare()
    finally:
        session.close()
    if not finished or pub.returncode != 0:
        raise RuntimeError(f"publisher failed (exit {pub.returncode}, ended {sorted(ended)})")
    expected = int(round(duration_s * rate_hz))
    all_ms = np.concatenate([np.array(v, dtype=float) * 1e-6 for v in latencies.values()])
    per_vehicle = {}
    for vehicle in sorted(latencies):
        t = np.array(times[vehicle])
        lat = np.array(latencies[vehicle], dtype=float) * 1e-6
        per_vehicle[vehicle] = {
            "received": int(len(t)),
            "lost": int(expected - len(t)),
            "rate_hz": float((len(t) - 1) / (t[-1] - t[0])) if len(t) > 1 else 0.0,
            "t_increasing": bool(np.all(np.diff(t) > 0)),
            "p99_ms": float(np.percentile(lat, 99)),
        }
    pct = {f"p{q:g}_ms": float(np.percentile(all_ms, q)) for q in (50, 90, 99, 99.9)}
    return {
        "vehicles": vehicles,
        "rate_hz": rate_hz,
        "link": "tls (mutual)" if tls is not None else "tcp",
        "duration_s": duration_s,
        "messages": int(len(all_ms)),
        "expected": expected * vehicles,
        **pct,
        "max_ms": float(all_ms.max()),
        "mean_ms": float(all_ms.mean()),
        "target_p99_ms": TARGET_P99_MS,
        "meets_target": pct["p99_ms"] < TARGET_P99_MS,
        "per_vehicle": per_vehicle,
        "load_average": list(os.getloadavg()),
    }


def run(args: argparse.Namespace) -> int:
    if not 1 <= args.vehicles <= 10:
        raise UsageError("--vehicles must be between 1 and 10")
    if not (math.isfinite(args.rate) and 0 < args.rate <= 2000):
        raise UsageError("--rate must be in (0, 2000] Hz")
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UsageError("--duration must be positive")
    r = measure(args.vehicles, args.rate, args.duration, tls=args.tls)
    print(
        f"zenoh latency over {r['link']}, {r['vehicles']} vehicles x {r['rate_hz']:g} Hz for "
        f"{r['duration_s']:g} s: {r['messages']}/{r['expected']} messages"
    )
    print(
        f"  p50 {r['p50_ms']:.3f} ms  p90 {r['p90_ms']:.3f} ms  p99 {r['p99_ms']:.3f} ms  "
        f"p99.9 {r['p99.9_ms']:.3f} ms  max {r['max_ms']:.3f} ms  "
        f"(target p99 < {TARGET_P99_MS:g} ms: {'met' if r['meets_target'] else 'NOT met'})"
    )
    for name, v in r["per_vehicle"].items():
        print(
            f"  {name}: {v['received']} received, {v['lost']} lost, {v['rate_hz']:.2f} Hz, "
            f"p99 {v['p99_ms']:.3f} ms, t increasing: {v['t_increasing']}"
        )
    print(f"  load average {r['load_average'][0]:.2f}")
    if args.json:
        write_json_atomic(args.json, r)
    return 0
