"""Any controller of the interface (control/plugin.py) flown offline on the paper's model.

``run_plugin`` is the kernel's flight (sim/offline_kernel.py), controller in Python: lane 0 of
the kernel's work array, stepped by its functions: plant (eq. 1; eq. 2 for the paper reading;
disturbance at each RK4 stage time), noise (SplitMix64 + Box-Muller, held over the step, to
the controller only), indices, effort, peaks, divergence limits.

* ContinuousController: [x, z] integrated together by RK4, ``derivative`` at each of the 4
  stages on the stage's measured state, as the kernel integrates the paper's laws.
* Controller (sampled): ``update`` once per step at t_k; the inputs of its command are held
  over the step (zero-order hold) while RK4 integrates the plant.

A command gives the inputs U_*: Fz = thrust; the torques given, else control/attitude_loop.py's
on the measured state; Fx, Fy (eq. 22, flown by eq. 2) the command's ``virtual_inputs``, else
those of the commanded roll/pitch at the measured yaw (the exact inverse of
control/attitude_setpoint.py). Where the law's request exceeds the tilt limit (every paper
mission, in its first second) the clipped attitude does not give the law's Fx, Fy back, so
control/builtin.py sends them: rfbl here flies the kernel's numbers. Logged ``y``: the
plant's N_STATE columns, then a ContinuousController's z (the paper's: the kernel's layout),
NaN where there is none."""

from __future__ import annotations

import dataclasses
import math
import time

import numba
import numpy as np

from quadsil.control.attitude_loop import AttitudeLoopGains, attitude_torques_of
from quadsil.control.indices import N_ACC, SETTLING_BAND, indices_start, tracking_errors
from quadsil.control.plugin import (
    Command,
    ContinuousController,
    Controller,
    ControllerError,
    Reference,
    State,
    VehicleModel,
    check_command,
    checked_call,
    checked_update,
    disturbance_or_zero,
)
from quadsil.missions.references import reference_at
from quadsil.model.airframe import N_PARAMS, P_IR
from quadsil.model.paper_model import N_AXES, N_INPUT, N_STATE, S_PSI
from quadsil.model.reference_layout import N_REF
from quadsil.sim.offline_kernel import (
    _AL,
    _D,
    _DT,
    _EF,
    _IX,
    _NS,
    _PK,
    _PM,
    _PP,
    _U,
    _XM,
    _Y,
    _YT,
    K_THRUST_MIN,
    K_TILT,
    N_AUG,
    N_DIST,
    N_NOISE,
    N_PEAKS,
    N_SLOTS,
    N_TRACKED,
    STATUS_DIVERGED,
    B,
    _check_divergence,
    _disturbance,
    _disturbance_plan,
    _draw_noise,
    _measure,
    _plant,
    _record_step,
    _rotor_speed_residuals,
    _stage_update,
    allocate_outputs,
)
from quadsil.sim.runner import RunConfig, RunResult, result_from_outputs
from quadsil.vehicle.disturbances import parse_disturbance_spec

_JIT = {"cache": True, "error_model": "numpy"}
_PLANT_ROWS = np.arange(N_STATE)  # the augmented-state rows RK4 integrates here


def plugin_vehicle_model(config: RunConfig) -> VehicleModel:
    """What the controller is told: the airframe it believes, the thrust and tilt limits of
    ``config.options``, the reading, torques flown (the paper's model)."""
    o = config.options
    return VehicleModel(config.airframe, o.thrust_min_n, o.thrust_max_n, o.tilt_max_rad,
                        config.reading, flies_torques=True)  # fmt: skip


def plugin_params_of(controller: Controller) -> tuple[tuple[str, object], ...]:
    """The controller's parameter values as (name, value) pairs, for RunConfig.plugin_params."""
    p = controller.params
    if not dataclasses.is_dataclass(p):
        return ()
    return tuple((f.name, getattr(p, f.name)) for f in dataclasses.fields(p))


#: Slots of a packed command: thrust (N), roll, pitch, yaw (rad), 1 if torques are given and
#: the torques (N m), 1 if virtual inputs are given and Fx, Fy.
_C_FZ, _C_ATT, _C_HAS_TQ, _C_TQ, _C_HAS_VI, _C_VI = 0, 1, 4, 5, 8, 9
N_PACKED = 11
_KP = np.array(AttitudeLoopGains().kp, dtype=float)
_KD = np.array(AttitudeLoopGains().kd, dtype=float)


def pack_command(command: Command, out: np.ndarray) -> None:
    """``command`` into the packed slots ``_C_*`` of ``out`` (N_PACKED values)."""
    tq, vi = command.torque_nm, command.virtual_inputs
    out[:] = (command.thrust_n, *command.attitude_rad, 0.0 if tq is None else 1.0,
              *(tq or (0.0, 0.0, 0.0)), 0.0 if vi is None else 1.0, *(vi or (0.0, 0.0)))


@numba.njit(**_JIT)
def inputs_of(cmd: np.ndarray, x12: np.ndarray, p: np.ndarray, kp: np.ndarray,
              kd: np.ndarray) -> tuple[float, float, float, float, float, float]:
    """The inputs U_* (Fz N, torques N m, Fx, Fy of eq. 22) of the packed command ``cmd`` on
    the measured state ``x12`` (S_* slots), airframe ``p``, attitude-loop gains (module doc)."""
    phi_d, theta_d = cmd[_C_ATT], cmd[_C_ATT + 1]
    if cmd[_C_HAS_TQ] > 0.0:
        t0, t1, t2 = cmd[_C_TQ], cmd[_C_TQ + 1], cmd[_C_TQ + 2]
    else:
        t0, t1, t2 = attitude_torques_of(x12, phi_d, theta_d, cmd[_C_ATT + 2], p, kp, kd)
    if cmd[_C_HAS_VI] > 0.0:
        fx, fy = cmd[_C_VI], cmd[_C_VI + 1]
    else:  # R e3 of eq. (1) with the commanded roll, pitch and the measured yaw
        c_phi_s_theta, s_phi = math.cos(phi_d) * math.sin(theta_d), math.sin(phi_d)
        s_psi, c_psi = math.sin(x12[S_PSI]), math.cos(x12[S_PSI])
        fx = c_phi_s_theta * c_psi + s_phi * s_psi
        fy = c_phi_s_theta * s_psi - s_phi * c_psi
    return cmd[_C_FZ], t0, t1, t2, fx, fy


def paper_inputs(command: Command, x12: np.ndarray, p: np.ndarray, out: np.ndarray) -> None:
    """:func:`inputs_of` of ``command`` with the attitude loop's gains, into ``out`` (U_*)."""
    cmd = np.empty(N_PACKED)
    pack_command(command, cmd)
    out[:] = inputs_of(cmd, np.asarray(x12, dtype=float), np.asarray(p, dtype=float), _KP, _KD)


@numba.njit(**_JIT)
def _begin_step(w: np.ndarray, rng: np.ndarray, noisy: bool, mission: int, printed: bool,
                t: float, r: np.ndarray, status: np.ndarray, t_end: np.ndarray) -> bool:
    """The kernel's step start: this step's noise, the reference at t, the divergence check
    (False: stop) and the measured state (row _XM)."""
    if noisy:
        _draw_noise(w, 1, rng)
    reference_at(mission, t, printed, r)
    if _check_divergence(w, 1, 0, t, status, t_end) == 0:
        return False
    _measure(w, 1, noisy)
    return True


@numba.njit(**_JIT)
def _plant_derivative(w: np.ndarray, reading: int, with_rotor: bool) -> None:
    """The plant's derivative at the stage state for the inputs in rows _U."""
    if with_rotor:
        _rotor_speed_residuals(w, 1)
    _plant(w, 1, reading, False)


@numba.njit(**_JIT)
def _drive(w: np.ndarray, cmd: np.ndarray, reading: int, with_rotor: bool) -> None:
    """The inputs of the packed command (on the measured state) into rows _U, then the
    plant's derivative."""
    u = inputs_of(cmd, w[_XM * B:(_XM + N_STATE) * B:B], w[_PM * B:(_PM + N_PARAMS) * B:B],
                  _KP, _KD)
    for k in range(N_INPUT):
        w[(_U + k) * B] = u[k]
    _plant_derivative(w, reading, with_rotor)


@numba.njit(**_JIT)
def _next_stage(w: np.ndarray, stage: int, dt: float, t_stage: float, mission: int,
                printed: bool, r: np.ndarray, active: np.ndarray, noisy: bool) -> None:
    """RK4 stage ``stage`` (1..3) taken: the next stage's state, its reference and
    disturbance at ``t_stage`` (stages 1 and 3 start a new time) and measured state."""
    _stage_update(w, 1, stage, dt, _PLANT_ROWS)
    if stage != 2:
        reference_at(mission, t_stage, printed, r)
        _disturbance(w, 1, t_stage, active)
    _measure(w, 1, noisy)


@numba.njit(**_JIT)
def _sampled_step(w: np.ndarray, cmd: np.ndarray, step: int, n_steps: int, dt: float,
                  mission: int, printed: bool, r: np.ndarray, active: np.ndarray, noisy: bool,
                  reading: int, with_rotor: bool) -> None:
    """A sampled controller's step from its packed command: the inputs, the record at t, then
    (before the last sample) RK4's stages 2..4 and the step's result with the inputs held."""
    t = step * dt
    _drive(w, cmd, reading, with_rotor)
    _record_step(w, 1, step, t, dt, r)
    if step == n_steps:
        return
    for stage in range(1, 4):
        _next_stage(w, stage, dt, t + 0.5 * dt if stage == 1 else (step + 1) * dt, mission,
                    printed, r, active, noisy)
        _plant_derivative(w, reading, with_rotor)
    _stage_update(w, 1, 4, dt, _PLANT_ROWS)


def _lane(w: np.ndarray, row: int, n: int) -> np.ndarray:
    """Lane 0 of ``n`` rows of the work array from ``row`` (a view)."""
    return w[row * B:(row + n) * B:B]


def _derivative(controller: ContinuousController, name: str, t_s: float, x12: np.ndarray,
                r: np.ndarray, z: np.ndarray) -> tuple[Command, np.ndarray]:
    """``controller.derivative`` at one stage, checked: a finite Command and a finite dz/dt
    of z's shape, else ControllerError."""
    out = checked_call(controller, "derivative", t_s, controller.derivative, t_s,
                       State.from_x12(x12), Reference.from_r12(r), z)
    try:
        command, zdot = out
        zdot = np.asarray(zdot, dtype=float)
    except (TypeError, ValueError):
        raise ControllerError(f"controller {name} derivative returned {type(out).__name__}, "
                              f"not (Command, dz/dt) (at t = {t_s:.3f} s)") from None
    if zdot.shape != z.shape:
        raise ControllerError(f"controller {name} returned dz/dt of shape {zdot.shape} for a "
                              f"state of shape {z.shape} (at t = {t_s:.3f} s)")
    if not np.isfinite(zdot).all():
        raise ControllerError(f"controller {name} returned a dz/dt that is not finite "
                              f"(at t = {t_s:.3f} s)")
    return check_command(name, command, t_s), zdot


def run_plugin(config: RunConfig, controller: Controller) -> RunResult:
    """Fly ``config`` (mission, reading, airframe/plant, disturbance, noise, dt_s, x0, logging;
    not its built-in controller choices) with ``controller`` (module doc); ControllerError
    if the controller misbehaves, carrying the run up to then (status controller_error)."""
    config.validate()
    name = controller.name or type(controller).__name__
    continuous = isinstance(controller, ContinuousController)
    dt, n_steps, log_every = config.dt_s, config.n_steps, config.log_every
    mission, printed = int(config.mission), bool(config.printed_circle)
    reading = int(config.reading)
    p_model = config.airframe.to_array()
    plant = (config.plant or config.airframe).to_array()
    spec = parse_disturbance_spec(config.disturbance)
    noisy = any(s > 0.0 for s in config.noise_std)
    with_rotor = bool(plant[P_IR] != 0.0 or p_model[P_IR] != 0.0)  # as _block_flags
    # The kernel's block set-up, for lane 0.
    w = np.zeros(N_SLOTS * B)
    _lane(w, _Y, N_STATE)[:] = config.x0
    _lane(w, _PP, N_PARAMS)[:] = plant
    _lane(w, _PM, N_PARAMS)[:] = p_model
    _lane(w, _DT, N_DIST)[:] = spec.table.ravel()
    _lane(w, _NS, N_NOISE)[:] = config.noise_std
    w[_AL * B] = w[(_PK + K_TILT) * B] = 1.0
    w[(_PK + K_THRUST_MIN) * B] = math.inf
    active = _disturbance_plan(w, 1)
    rng = np.array([config.noise_seed], dtype=np.uint64)
    r = np.zeros(N_REF)
    reference_at(mission, 0.0, printed, r)
    acc0 = np.zeros(N_ACC)
    for a, e in enumerate(tracking_errors(np.asarray(config.x0, dtype=float), r)):
        indices_start(acc0, SETTLING_BAND * abs(e))
        _lane(w, _IX + a * N_ACC, N_ACC)[:] = acc0
    _lane(w, _YT, N_AUG)[:] = _lane(w, _Y, N_AUG)
    _disturbance(w, 1, 0.0, active)
    out = allocate_outputs(1, n_steps, log_every)
    out["log_y"][:, :, N_STATE:] = math.nan
    status, t_end = out["status_out"], out["t_end_out"]

    checked_call(controller, "reset", 0.0, controller.reset, plugin_vehicle_model(config))
    z = np.array(controller.initial_state(), dtype=float) if continuous else np.zeros(0)
    if continuous:
        controller.z = z  # the integrated state, live (updated in place)
    nz = z.shape[0] if z.shape[0] <= N_AUG - N_STATE else 0  # logged when it fits
    zt, ks, tmp = np.empty_like(z), np.empty_like(z), np.empty_like(z)
    xm, y_lane, d_lane = _lane(w, _XM, N_STATE), _lane(w, _Y, N_STATE), _lane(w, _D, N_AXES)
    u_lane, cmd = _lane(w, _U, N_INPUT), np.zeros(N_PACKED)
    h = 0.5 * dt
    n_log = 0
    t = 0.0
    start = time.perf_counter()
    failure: ControllerError | None = None
    t_done = 0.0
    try:
        for step in range(n_steps + 1):
            t = step * dt
            if not _begin_step(w, rng, noisy, mission, printed, t, r, status, t_end):
                break
            if continuous and not np.isfinite(z).all():  # the kernel checks z with the state
                status[0], t_end[0] = STATUS_DIVERGED, t
                break
            if continuous:
                command, k = _derivative(controller, name, t, xm, r, z)
            else:
                command = checked_update(controller, t, State.from_x12(xm),
                                         Reference.from_r12(r))
            pack_command(command, cmd)
            logged = log_every > 0 and step % log_every == 0 and n_log < out["log_y"].shape[1]
            if logged:  # the values at t (the inputs once computed, below)
                out["log_y"][0, n_log, :N_STATE] = y_lane
                out["log_y"][0, n_log, N_STATE:N_STATE + nz] = z[:nz]
                out["log_r"][0, n_log] = r
                out["log_d"][0, n_log] = d_lane
                out["log_dhat"][0, n_log] = disturbance_or_zero(controller)
            if not continuous:  # the inputs held over the step (rows _U keep them)
                _sampled_step(w, cmd, step, n_steps, dt, mission, printed, r, active, noisy,
                              reading, with_rotor)
            else:
                _drive(w, cmd, reading, with_rotor)
                _record_step(w, 1, step, t, dt, r)
            if logged:
                out["log_u"][0, n_log] = u_lane
                n_log += 1
            t_done = t  # recorded (indices, log row)
            if step == n_steps or not continuous:
                continue
            # RK4 on [x, z]: the plant's rows by the kernel's _stage_update, z by the same sums.
            for stage in range(1, 4):
                if stage == 1:
                    ks[:] = k
                else:
                    np.multiply(k, 2.0, out=tmp)
                    ks += tmp
                np.multiply(k, dt if stage == 3 else h, out=zt)
                zt += z
                t_stage = t + h if stage < 3 else (step + 1) * dt
                _next_stage(w, stage, dt, t_stage, mission, printed, r, active, noisy)
                command, k = _derivative(controller, name, t_stage, xm, r, zt)
                pack_command(command, cmd)
                _drive(w, cmd, reading, with_rotor)
            _stage_update(w, 1, 4, dt, _PLANT_ROWS)
            ks += k
            np.multiply(ks, dt / 6.0, out=tmp)
            z += tmp
    except ControllerError as exc:  # what was flown until then is kept (exc.result)
        failure = exc
        status[0], t_end[0] = STATUS_DIVERGED, t_done
    wall = time.perf_counter() - start
    if status[0] != STATUS_DIVERGED:
        t_end[0] = t
    out["acc_out"][0] = _lane(w, _IX, N_TRACKED * N_ACC).reshape(N_TRACKED, N_ACC)
    out["effort_out"][0] = _lane(w, _EF, 4)
    out["peaks_out"][0] = _lane(w, _PK, N_PEAKS)
    out["peaks_out"][0, K_TILT] = math.acos(max(-1.0, min(1.0, out["peaks_out"][0, K_TILT])))
    result = result_from_outputs(config, out, 0, wall)
    if failure is not None:
        result.status, result.reason = "controller_error", str(failure)
        failure.result = result
        raise failure
    return result
