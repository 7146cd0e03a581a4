"""``quadsil bench hil``: HIL steps per second in lockstep against a minimal answering peer.

The vehicle's HIL server runs in this process; the peer
(``quadsil.bridge.simulator_link.hil_peer``, a pymavlink TCP client that answers every
HIL_SENSOR with a HIL_ACTUATOR_CONTROLS, as PX4 does) runs in a second interpreter, so the
figure includes both MAVLink ends, the loopback TCP round trip and the physics and sensors of
every step (the vehicle hovers at 10 m). By default the peer is "lean": it reads only the
framing and HIL_SENSOR's time_usec, as PX4's C parser costs next to nothing; ``--peer full``
decodes everything. Every step carries HIL_SENSOR and HIL_STATE_QUATERNION, plus HIL_GPS at
10 Hz and HEARTBEAT at 1 Hz. Target: >= 4,000 steps/s (16x real time at 250 Hz).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time

from quadsil.benchmarks.common import add_json_option, write_json_atomic
from quadsil.runtime.errors import UsageError

STEP_S = 0.004  # one HIL step at 250 Hz


def _peer_main(port: int, hover: float, lean: bool = True) -> None:
    from quadsil.bridge.simulator_link.hil_peer import (
        HilPeer,
        constant_policy,
    )

    peer = HilPeer(port, constant_policy([hover] * 4, True))
    try:
        run = peer.run_lean if lean else peer.run
        run(max_answers=10**12, timeout_s=30.0)
    finally:
        peer.close()


def measure(steps: int, airframe: str = "iris", seed: int = 0, peer_kind: str = "lean") -> dict:
    """Run ``steps`` lockstep HIL steps against a peer process; returns the figures."""
    from quadsil.bridge.simulator_link.hil_server import (
        HilConfig,
        HilServer,
    )
    from quadsil.vehicle.flight_vehicle import FlightVehicle, FlightVehicleConfig, flight_airframe

    af = flight_airframe(airframe)
    vehicle = FlightVehicle(FlightVehicleConfig(airframe=af, seed=seed))
    # Hovering at 10 m, so that every step integrates the rigid body (on the ground it is
    # held and the integration is skipped).
    vehicle.set_pose((0.0, 0.0, 10.0), (1.0, 0.0, 0.0, 0.0),
                     rotor_speed_rad_s=[af.hover_speed_rad_s()] * len(af.rotors))
    server = HilServer(vehicle, HilConfig(port=0, max_steps=steps))
    server.bind()
    cpu0 = time.process_time()
    # The peer is its own interpreter (not multiprocessing: no dependence on __main__).
    code = (
        "from quadsil.benchmarks.hil import _peer_main; "
        f"_peer_main({server.port}, {af.hover_command()!r}, {peer_kind == 'lean'})"
    )
    children0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    peer = subprocess.Popen([sys.executable, "-c", code])
    try:
        server.run()
        elapsed = time.perf_counter() - server.connected_at
        cpu = time.process_time()
    finally:
        server.stop()
        server.close()
        try:
            peer.wait(timeout=10)
        except subprocess.TimeoutExpired:
            peer.kill()
            peer.wait(timeout=5)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    peer_cpu = (children.ru_utime + children.ru_stime) - (children0.ru_utime + children0.ru_stime)
    st = server.stats
    sim_s = vehicle.time_s
    return {
        "steps": st.steps,
        "elapsed_s": elapsed,
        "steps_per_s": st.steps / elapsed,
        "real_time_factor": sim_s / elapsed,  # = steps/s * 4 ms
        "airframe": airframe,
        "peer": peer_kind,
        "answers": st.answers,
        "stalls": st.stalls,
        "final_altitude_m": vehicle.body.x[2],
        # CPU per step: the server's whole process (setup included) and the peer's (its
        # interpreter start-up included); the machine's other load does not change these.
        "vehicle_cpu_us_per_step": (cpu - cpu0) / st.steps * 1e6,
        "peer_cpu_us_per_step": peer_cpu / st.steps * 1e6,
        "load_average_1min": os.getloadavg()[0],
    }


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hil", help="HIL server steps/s in lockstep against an answering peer")
    p.add_argument("--steps", type=int, default=20000, help="lockstep steps to run")
    p.add_argument("--airframe", default="iris", choices=("iris", "x500", "mambo"),
                   help="airframe (default iris)")
    p.add_argument("--peer", choices=("lean", "full"), default="lean",
                   help="lean: the peer only reads the framing and HIL_SENSOR time (as cheap as "
                        "a C autopilot); full: it decodes every message with pymavlink")
    p.add_argument("--repeat", type=int, default=3, help="runs; the median is reported")
    add_json_option(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.steps < 100:
        raise UsageError("--steps must be at least 100")
    if args.repeat < 1:
        raise UsageError("--repeat must be at least 1")
    runs = []
    for _ in range(args.repeat):
        r = measure(args.steps, args.airframe, peer_kind=args.peer)
        runs.append(r)
        print(f"hil: {r['steps']} lockstep steps in {r['elapsed_s']:.2f} s = "
              f"{r['steps_per_s']:.0f} steps/s ({r['real_time_factor']:.1f}x real time at "
              f"250 Hz, {r['airframe']}, {r['peer']} peer); "
              f"CPU/step vehicle {r['vehicle_cpu_us_per_step']:.0f} us, "
              f"peer {r['peer_cpu_us_per_step']:.0f} us; load average "
              f"{r['load_average_1min']:.1f}")
    rates = sorted(r["steps_per_s"] for r in runs)
    result = dict(sorted(runs, key=lambda r: r["steps_per_s"])[len(runs) // 2])  # median run
    result["steps_per_s"] = statistics.median(rates)
    result["real_time_factor"] = result["steps_per_s"] * STEP_S
    result["best_steps_per_s"] = rates[-1]
    result["runs"] = runs
    if args.repeat > 1:
        print(f"hil: median {result['steps_per_s']:.0f} steps/s, best {rates[-1]:.0f} "
              f"over {args.repeat} runs")
    if args.json:
        write_json_atomic(args.json, result)
    return 0
