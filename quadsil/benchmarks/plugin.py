"""``quadsil bench plugin``: what flying a controller through the plug-in interface costs.

(a) Offline: a sampled NumPy plug-in (:class:`NumpyLqr`) flies the 20 s circle on the paper's
model, RK4 at 1 kHz, no logging, by sim/plugin_runner.py; the figure is simulated seconds per
wall second (target 20x), next to the compiled kernel's built-in rfbl on the same flight in
the same process (the ratio says what the Python controller costs). Median of ``--repeat``
runs after a warm-up (compilation excluded).
(b) SIL: the interface's cost per control step, FlightSetpointLaw.update (State/Reference
built from the sample, checked_update, output_of, the thrust map) minus the bare
``controller.update`` on prebuilt State/Reference, for the built-in rfbl and the NumPy
plug-in, in microseconds per call (target < 50 us added), over the samples of a flown circle.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from dataclasses import dataclass, replace

import numpy as np

from quadsil.benchmarks.common import add_json_option, write_json_atomic
from quadsil.control.builtin import Rfbl
from quadsil.control.flight_setpoint import FlightSetpointLaw, flight_vehicle_model
from quadsil.control.plugin import Command, Controller, Reference, State, VehicleModel
from quadsil.model.reference_layout import Mission
from quadsil.sim.plugin_runner import run_plugin
from quadsil.sim.runner import RunConfig, run_offline
from quadsil.vehicle.flight_vehicle import flight_airframe
from quadsil.vehicle.thrust_model import ThrustModel, paper_params_for

TARGET_RTF = 20.0
TARGET_OVERHEAD_US = 50.0


@dataclass(frozen=True)
class LqrParams:
    """Weights of the per-axis double-integrator LQR (position error weight, 1/s^4; the
    acceleration's weight is 1)."""

    q_pos: float = 16.0


class NumpyLqr(Controller):
    """A sampled plug-in in plain NumPy: the acceleration a = -K [p - p_ref; v - v_ref] +
    a_ref + g e3 with the 3x6 LQR gain of a double integrator per axis (K = [sqrt(q) I,
    sqrt(2 sqrt(q)) I]), then the thrust m |a| along a (yaw from the reference, no torques)."""

    name = "numpy-lqr"
    Params = LqrParams

    def reset(self, vehicle: VehicleModel) -> None:
        super().reset(vehicle)
        kp = math.sqrt(self.params.q_pos)
        self.gain = np.hstack((kp * np.eye(3), math.sqrt(2.0 * kp) * np.eye(3)))
        self.g_enu = np.array([0.0, 0.0, vehicle.airframe.gravity_m_s2])

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        err = np.concatenate((state.pos_enu_m - ref.pos_enu_m, state.vel_enu_m_s
                              - ref.vel_enu_m_s))  # fmt: skip
        acc = ref.acc_enu_m_s2 + self.g_enu - self.gain @ err
        norm = math.sqrt(float(acc @ acc))
        s, c = math.sin(state.euler_rad[2]), math.cos(state.euler_rad[2])
        roll = math.asin(max(-1.0, min(1.0, (acc[0] * s - acc[1] * c) / norm)))
        pitch = math.atan2(acc[0] * c + acc[1] * s, acc[2])
        return Command(self.vehicle.airframe.mass_kg * norm, (roll, pitch, ref.yaw_rad))


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("plugin", help="plug-in interface cost (offline speed, SIL "
                                           "overhead per control step)")  # fmt: skip
    parser.add_argument("--repeat", type=int, default=5,
                        help="runs; the median is reported (default 5)")
    parser.add_argument("--samples", type=int, default=2000,
                        help="control steps timed per SIL figure")
    add_json_option(parser)
    parser.set_defaults(func=run)


def _median_wall(fn, repeat: int) -> tuple[float, object]:
    fn()  # warm-up: compile (or load the cache)
    walls, result = [], None
    for _ in range(max(1, repeat)):
        start = time.perf_counter()
        result = fn()
        walls.append(time.perf_counter() - start)
    return statistics.median(walls), result


def offline_figures(repeat: int = 5) -> dict:
    """(a): the NumPy plug-in's and the kernel's rfbl's real-time factors on the circle."""
    config = RunConfig(mission=Mission.CIRCLE, dt_s=1e-3, log_every=0, plugin="numpy-lqr")
    wall, result = _median_wall(lambda: run_plugin(config, NumpyLqr()), repeat)
    builtin = replace(config, plugin=None)
    wall_k, _ = _median_wall(lambda: run_offline(builtin), repeat)
    return {"sim_s": config.duration, "dt": config.dt_s, "plugin_wall_s": wall,
            "plugin_rtf": config.duration / wall, "builtin_wall_s": wall_k,
            "builtin_rtf": config.duration / wall_k, "builtin_over_plugin": wall / wall_k,
            "status": result.status, "x_iae": result.axes["x"]["iae"]}  # fmt: skip


def _per_call_us(fn, args: list[tuple], repeat: int) -> float:
    """Median over ``repeat`` passes of the mean wall time of ``fn(*a)`` per sample (us)."""
    walls = []
    for _ in range(max(1, repeat)):
        start = time.perf_counter()
        for a in args:
            fn(*a)
        walls.append((time.perf_counter() - start) / len(args))
    return statistics.median(walls) * 1e6


def sil_overhead(controller: Controller, samples: list[tuple], repeat: int) -> dict:
    """(b) for one controller: us per FlightSetpointLaw.update, per bare update, the
    difference. Each pass restarts the flight (reset) so both see the same samples."""
    af = flight_airframe("iris")
    tm = ThrustModel.from_airframe(af)
    law = FlightSetpointLaw(controller, flight_vehicle_model(paper_params_for(af),
                                                             *tm.limits_n()), tm.normalised)
    built = [(t, State.from_x12(x), Reference.from_r12(r)) for t, x, r in samples]

    law.start(samples[0][1])
    _per_call_us(law.update, samples[:100], 1)  # warm-up
    walls_law, walls_bare = [], []
    for _ in range(max(1, repeat)):
        law.start(samples[0][1])
        walls_law.append(_per_call_us(law.update, samples, 1))
        law.start(samples[0][1])
        walls_bare.append(_per_call_us(controller.update, built, 1))
    law_us, bare_us = statistics.median(walls_law), statistics.median(walls_bare)
    return {"law_update_us": law_us, "bare_update_us": bare_us, "overhead_us": law_us - bare_us}


def circle_samples(n: int) -> list[tuple]:
    """``n`` samples (t, x12, r12) of the circle flown by the kernel's rfbl at 125 Hz."""
    config = RunConfig(mission=Mission.CIRCLE, log_every=8)
    res = run_offline(config)
    n = min(n, len(res.t))
    return [(float(res.t[k]), res.state[k].copy(), res.reference[k].copy()) for k in range(n)]


def measure(repeat: int = 5, samples: int = 2000) -> dict:
    out = offline_figures(repeat)
    data = circle_samples(samples)
    out["sil"] = {"rfbl": sil_overhead(Rfbl(), data, repeat),
                  "numpy-lqr": sil_overhead(NumpyLqr(), data, repeat)}
    out["samples"] = len(data)
    return out


def run(args: argparse.Namespace) -> int:
    fig = measure(args.repeat, args.samples)
    print(f"plug-in offline: circle {fig['sim_s']:.0f} s, paper model, RK4 dt = {fig['dt']:g} s")
    print(f"  numpy-lqr (sampled, NumPy) by run_plugin: {fig['plugin_wall_s']:.3f} s wall "
          f"-> {fig['plugin_rtf']:.1f}x real time ({fig['plugin_rtf'] / TARGET_RTF:.1f}x the "
          f"{TARGET_RTF:.0f}x target), {fig['status']}")
    print(f"  built-in rfbl by the compiled kernel: {fig['builtin_wall_s'] * 1e3:.1f} ms -> "
          f"{fig['builtin_rtf']:.0f}x real time; the plug-in takes "
          f"{fig['builtin_over_plugin']:.0f}x its wall time")
    print(f"SIL interface per control step ({fig['samples']} circle samples, median of "
          f"{args.repeat}; target < {TARGET_OVERHEAD_US:.0f} us added):")
    for name, s in fig["sil"].items():
        print(f"  {name}: FlightSetpointLaw.update {s['law_update_us']:.1f} us, bare update "
              f"{s['bare_update_us']:.1f} us -> {s['overhead_us']:.1f} us added")
    if args.json:
        write_json_atomic(args.json, fig)
    return 0
