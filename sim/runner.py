"""The offline runner: a mission flown by a controller on the paper's model, no network.

``RunConfig`` says everything needed to rerun a flight (it is what the manifest records);
``run_offline`` flies one, ``run_batch`` flies many configurations that share a mission,
controller kind and step (one compiled loop, rows in parallel). Both return ``RunResult``s;
so does sim/plugin_runner.py ``run_plugin``, which flies a control/plugin.py controller.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from quadsil.control.comparison import default_gains
from quadsil.control.indices import A_BAND, indices_result
from quadsil.control.laws import N_GAINS_MAX, ControllerKind, ObserverKind
from quadsil.control.nhdo import N_NHDO_GAINS, NhdoGains
from quadsil.control.options import ControlOptions
from quadsil.model.airframe import PaperParams
from quadsil.model.paper_model import N_STATE, ModelReading
from quadsil.model.reference_layout import CONSTANT_AXES, DURATION_S, Mission
from quadsil.sim.offline_kernel import (
    K_TAU_PHI,
    K_TAU_PSI,
    K_TAU_THETA,
    K_THRUST_MAX,
    K_THRUST_MIN,
    K_TILT,
    N_NOISE,
    OUTPUT_FIELDS,
    STATUS_COMPLETED,
    TRACKED_AXES,
    allocate_outputs,
    run_simulate_batch,
)
from quadsil.vehicle.airframes.mambo import MAMBO
from quadsil.vehicle.disturbances import DisturbanceSpec, parse_disturbance_spec


@dataclass(frozen=True)
class RunConfig:
    """One offline flight; every field is recorded in the run's manifest."""

    mission: Mission = Mission.CIRCLE
    controller: ControllerKind = ControllerKind.RFBL
    observer: ObserverKind = ObserverKind.NHDO
    reading: ModelReading = ModelReading.PAPER
    gains: object | None = None  # None = the paper's table for the controller
    gains_label: str = "paper"
    nhdo: NhdoGains = field(default_factory=NhdoGains)
    options: ControlOptions = field(default_factory=ControlOptions)
    airframe: PaperParams = MAMBO  # what the controller and observer believe (their model)
    plant: PaperParams | None = None  # what actually flies (None = the airframe itself)
    disturbance: str = "paper"
    dt_s: float = 1e-3
    duration_s: float | None = None  # None = the mission's duration
    x0: tuple[float, ...] = (0.0,) * N_STATE
    printed_circle: bool = False
    log_every: int = 1  # 0 = no time series
    # Measurement noise on the controller's and observer's state feedback: std per group
    # (offline_kernel.NOISE_GROUPS: position m, velocity m/s, attitude rad, rate rad/s),
    # white, drawn once per step from the stream seeded by noise_seed, held over the step.
    noise_std: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    noise_seed: int = 0
    # A plug-in controller (sim/plugin_runner.py): its --controller spec as written and its
    # resolved parameters as (name, value) pairs; None = the built-in ``controller`` flies
    # (the kernel's controller, observer, gains and options then apply).
    plugin: str | None = None
    plugin_params: tuple[tuple[str, object], ...] = ()

    @property
    def duration(self) -> float:
        return self.duration_s if self.duration_s is not None else DURATION_S[self.mission]

    @property
    def n_steps(self) -> int:
        return int(round(self.duration / self.dt_s))

    def resolved_gains(self) -> object:
        return self.gains if self.gains is not None else default_gains(self.controller)

    def validate(self) -> None:
        if not (self.dt_s > 0 and math.isfinite(self.dt_s)):
            raise ValueError(f"step must be positive, got {self.dt_s!r}")
        if not (self.duration > 0 and math.isfinite(self.duration)):
            raise ValueError(f"duration must be positive, got {self.duration!r}")
        if len(self.x0) != N_STATE:
            raise ValueError(f"x0 needs {N_STATE} values, got {len(self.x0)}")
        if len(self.noise_std) != N_NOISE or not all(
            math.isfinite(v) and v >= 0.0 for v in self.noise_std
        ):
            raise ValueError(f"noise_std needs {N_NOISE} finite values >= 0, "
                             f"got {self.noise_std!r}")
        if not 0 <= self.noise_seed < 2**64:
            raise ValueError(f"noise_seed must be in [0, 2^64), got {self.noise_seed!r}")

    def observer_gains_array(self) -> np.ndarray:
        out = np.zeros(max(N_NHDO_GAINS, 18))
        if self.observer == ObserverKind.NHDO:
            out[:N_NHDO_GAINS] = self.nhdo.to_array()
        elif self.observer == ObserverKind.FTDO:
            from quadsil.control import comparison

            out[:] = comparison.ftdo_gains_array(out.shape[0])
        return out


@dataclass
class RunResult:
    """What one flight produced: indices per tracked axis, peaks, status, time series."""

    config: RunConfig
    axes: dict[str, dict]
    peaks: dict[str, float]
    effort: dict[str, float]
    status: str
    t_end_s: float
    wall_s: float
    t: np.ndarray | None = None
    y: np.ndarray | None = None  # augmented state (plant first: N_STATE columns)
    reference: np.ndarray | None = None
    u: np.ndarray | None = None
    d: np.ndarray | None = None
    d_hat: np.ndarray | None = None
    reason: str = ""  # why a run ended early (a controller's misbehaviour), else empty

    @property
    def state(self) -> np.ndarray | None:
        return None if self.y is None else self.y[:, :N_STATE]

    @property
    def diverged(self) -> bool:
        return self.status != "completed"


def _pad(values: np.ndarray, size: int) -> np.ndarray:
    out = np.zeros(size)
    out[: values.shape[0]] = values
    return out


def run_batch(configs: list[RunConfig]) -> list[RunResult]:
    """Fly several configurations in one compiled loop.

    All must share mission, controller, observer kind, reading, step, duration and logging;
    gains, airframe, disturbance, options and initial state may differ per row.
    """
    if not configs:
        return []
    first = configs[0]
    for c in configs:
        c.validate()
        if c.plugin is not None:
            raise ValueError(f"run_batch flies the built-in controllers; plug-in {c.plugin!r} "
                             "flies by sim/plugin_runner.py run_plugin")
        shared = (c.mission, c.controller, c.observer, c.reading, c.dt_s, c.duration,
                  c.log_every, c.printed_circle)
        if shared != (first.mission, first.controller, first.observer, first.reading,
                      first.dt_s, first.duration, first.log_every, first.printed_circle):
            raise ValueError("run_batch needs configurations sharing mission, controller, "
                             "observer, reading, step, duration and logging")
    n = len(configs)
    specs: list[DisturbanceSpec] = [parse_disturbance_spec(c.disturbance) for c in configs]
    x0 = np.array([c.x0 for c in configs], dtype=float)
    p = np.array([(c.plant or c.airframe).to_array() for c in configs])
    if any(c.plant is not None for c in configs):
        p_model = np.array([c.airframe.to_array() for c in configs])
    else:
        p_model = np.zeros((0, p.shape[1]))
    gains = np.array([_pad(c.resolved_gains().to_array(), N_GAINS_MAX) for c in configs])
    opts = np.array(
        [ControlOptions(**{**c.options.__dict__, "reading": int(c.reading)}).to_array()
         for c in configs]
    )
    obs_gains = np.array([c.observer_gains_array() for c in configs])
    dist = np.array([s.table for s in specs])
    noise_std = np.array([c.noise_std for c in configs], dtype=float)
    noise_seed = np.array([c.noise_seed for c in configs], dtype=np.uint64)
    n_steps = first.n_steps
    out = allocate_outputs(n, n_steps, first.log_every)
    start = time.perf_counter()
    setup = (int(first.controller), int(first.observer), int(first.reading), int(first.mission),
             bool(first.printed_circle), float(first.dt_s), n_steps, int(first.log_every))
    run_simulate_batch(setup, (x0, p, p_model, gains, opts, obs_gains, dist, noise_std, noise_seed),
                   tuple(out[name] for name in OUTPUT_FIELDS))
    wall = time.perf_counter() - start
    return [result_from_outputs(c, out, i, wall / n) for i, c in enumerate(configs)]


def result_from_outputs(c: RunConfig, out: dict[str, np.ndarray], i: int,
                        wall_s: float) -> RunResult:
    """The RunResult of row ``i`` of the loop's output arrays (offline_kernel OUTPUT_FIELDS):
    indices over the flown time, peaks, effort, status and the logged rows."""
    status = "completed" if out["status_out"][i] == STATUS_COMPLETED else "diverged"
    t_end = float(out["t_end_out"][i])
    duration = t_end if status != "completed" else c.duration
    constant_axes = CONSTANT_AXES[c.mission]
    axes = {
        name: indices_result(
            out["acc_out"][i, a],
            duration,
            name in constant_axes and out["acc_out"][i, a, A_BAND] > 0.0,
        )
        for a, name in enumerate(TRACKED_AXES)
    }
    pk = out["peaks_out"][i]
    hover = c.airframe.hover_thrust_n
    peaks = {
        "tilt_deg": math.degrees(pk[K_TILT]),
        "thrust_max_n": float(pk[K_THRUST_MAX]),
        "thrust_min_n": float(pk[K_THRUST_MIN]),
        "thrust_max_hover": float(pk[K_THRUST_MAX] / hover),
        "thrust_min_hover": float(pk[K_THRUST_MIN] / hover),
        "torque_max_nm": float(max(pk[K_TAU_PHI], pk[K_TAU_THETA], pk[K_TAU_PSI])),
    }
    effort = {
        name: float(v)
        for name, v in zip(("thrust", "tau_phi", "tau_theta", "tau_psi"), out["effort_out"][i])
    }
    result = RunResult(c, axes, peaks, effort, status, t_end, wall_s)
    if c.log_every > 0:
        n_log = int(math.floor(t_end / (c.dt_s * c.log_every) + 1e-9)) + 1
        n_log = min(n_log, out["log_y"].shape[1])
        result.t = np.arange(n_log) * c.dt_s * c.log_every
        result.y = out["log_y"][i, :n_log]
        result.reference = out["log_r"][i, :n_log]
        result.u = out["log_u"][i, :n_log]
        result.d = out["log_d"][i, :n_log]
        result.d_hat = out["log_dhat"][i, :n_log]
    return result


def run_offline(config: RunConfig) -> RunResult:
    """Fly one configuration (a batch of one)."""
    return run_batch([config])[0]

