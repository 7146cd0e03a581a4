"""The compiled offline loop: the paper model, a controller and an observer in one ODE.

The augmented state ``[x (12), controller (N_CONTROLLER_STATES), observer
(N_OBSERVER_STATES)]`` is integrated by fixed-step RK4 (the paper's controller is
continuous-time). The loop runs a batch of N vehicles (a single run is N = 1) in blocks of
:data:`BLOCK` rows as structure of arrays; each step is a loop over the block's vehicles
calling the scalar functions of control/ and model/, with no calls to libm (sin, cos from
control/vector_math.py), allocations or branches on the vehicle, so it vectorises, and
blocks run in parallel (``prange``). Every row goes through the same IEEE operations in the
same order (no fastmath): row i of a batch equals the same run alone, bit for bit.

Per step, the reference is computed once per RK4 stage time, the disturbance once per
distinct stage time. Optional measurement noise (``noise_std`` per group, SplitMix64 +
Box-Muller per row from ``noise_seed``, held over the step) reaches the controller and
observer only. Indices accumulate online (control/indices.py); logs every ``log_every``.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from quadsil.control.attitude_setpoint import roll_pitch_of
from quadsil.control.cascade import (
    C_PHI_F,
    C_PHID_F,
    C_THETA_F,
    C_THETAD_F,
    angle_filter_of,
    thrust_of,
    torques_of,
    virtual_inputs_of,
)
from quadsil.control.ftdo import F_L, F_LAMBDA, ftdo_axis_derivative
from quadsil.control.ftstc import G_BETA, G_GAMMA, ftstc_core
from quadsil.control.indices import (
    A_BAND,
    A_IAE,
    A_ISE,
    A_ITAE,
    A_ITSE,
    A_MAX,
    A_N,
    A_OUTSIDE,
    A_PREV_ABS,
    A_PREV_T,
    A_TS,
    N_ACC,
    SETTLING_BAND,
    indices_start,
    indices_step,
)
from quadsil.control.ismc import G_C1, G_C2, G_K, ismc_core
from quadsil.control.laws import (
    N_CONTROLLER_STATES,
    N_GAINS_MAX,
    N_OBSERVER_STATES,
    ControllerKind,
    ObserverKind,
)
from quadsil.control.nhdo import nhdo_axis_derivative
from quadsil.control.options import (
    N_OPTIONS,
    O_ACC_H_MAX,
    O_ANGLE_FILTER,
    O_FEEDFORWARD,
    O_THRUST_MAX,
    O_THRUST_MIN,
    O_TILT_MAX,
)
from quadsil.control.rfbl import G_AB, G_C, G_K1, G_K2, G_KB, G_KD, G_KP, rfbl_core, rfbl_of
from quadsil.control.tsc import G_P1, G_P2, G_Q1, G_Q2, G_T, G_W1, G_W2, tsc_core
from quadsil.control.vector_math import sincos, vsin, vwrap_pi
from quadsil.missions.references import reference_at
from quadsil.model.airframe import (
    N_PARAMS,
    P_G,
    P_IR,
    P_IX,
    P_IY,
    P_IZ,
    P_KF,
    P_KM,
    P_L,
    P_M,
    P_XI_PHI,
    P_XI_PSI,
    P_XI_THETA,
    P_XI_X,
    P_XI_Y,
    P_XI_Z,
)
from quadsil.model.paper_model import (
    AXIS_VEL_SLOT,
    D_PHI,
    D_PSI,
    D_THETA,
    D_X,
    D_Y,
    D_Z,
    N_AXES,
    N_INPUT,
    N_STATE,
    S_PHI,
    S_PHID,
    S_PSI,
    S_PSID,
    S_THETA,
    S_THETAD,
    S_X,
    S_XD,
    S_Y,
    S_YD,
    S_Z,
    S_ZD,
    U_FX,
    U_FY,
    U_FZ,
    U_TPHI,
    U_TPSI,
    U_TTHETA,
    residual_rotor_speed_of,
    rotational_accelerations_of,
    translational_accelerations_of,
)
from quadsil.model.reference_layout import (
    N_REF,
    R_AX,
    R_AY,
    R_AZ,
    R_VX,
    R_VY,
    R_VZ,
    R_X,
    R_Y,
    R_YAW,
    R_YAWD,
    R_YAWDD,
    R_Z,
    TRACKED_AXES,
)
from quadsil.vehicle.disturbances import KIND_CONST, KIND_HARMONIC, KIND_STEP, MAX_TERMS

N_AUG = N_STATE + N_CONTROLLER_STATES + N_OBSERVER_STATES
_C0 = N_STATE
_O0 = N_STATE + N_CONTROLLER_STATES
N_TRACKED = len(TRACKED_AXES)
# peaks[...] slots
K_TILT, K_THRUST_MAX, K_THRUST_MIN, K_TAU_PHI, K_TAU_THETA, K_TAU_PSI = range(6)
N_PEAKS = 6
STATUS_COMPLETED, STATUS_DIVERGED = 0, 1
_DIVERGED_POS_M = 1.0e4
_DIVERGED_RATE = 1.0e4
#: Measurement-noise groups (std per group), and the group of each plant state.
NOISE_GROUPS = ("pos_m", "vel_m_s", "att_rad", "rate_rad_s")
N_NOISE = 4
_NOISE_GROUP_OF = np.array([0, 1, 2, 3, 2, 3, 2, 3, 0, 1, 0, 1])  # S_* order
N_OBS_GAINS = 18
N_DIST = N_AXES * MAX_TERMS * 4
# The kinds as plain ints (control/laws.py's enums), frozen by numba as constants.
_KIND_RFBL = int(ControllerKind.RFBL)
_KIND_PDFL = int(ControllerKind.PDFL)
_KIND_ISMC = int(ControllerKind.ISMC)
_KIND_TSC = int(ControllerKind.TSC)
_KIND_FTSTC = int(ControllerKind.FTSTC)
_OBS_NHDO = int(ObserverKind.NHDO)
_OBS_FTDO = int(ObserverKind.FTDO)
_OUTER_AXES = np.array([D_Z, D_X, D_Y])  # cascade.py step 1 order
_ATTITUDE_AXES = np.array([D_PHI, D_THETA, D_PSI])  # step 5

#: Vehicles per block: one row of the work array holds one quantity of BLOCK vehicles.
BLOCK = 16
B = BLOCK
# Rows of the block work array (each BLOCK doubles long).
_Y = 0  # augmented state at t
_YT = _Y + N_AUG  # the state a stage evaluates
_KO = _YT + N_AUG  # the derivative a stage gives
_KS = _KO + N_AUG  # RK4 sum k1 + 2 k2 + 2 k3 + k4
_PP = _KS + N_AUG  # plant parameters (P_*)
_PM = _PP + N_PARAMS  # the controller's and observer's model parameters
_GG = _PM + N_PARAMS  # gains
_OO = _GG + N_GAINS_MAX  # options (O_*)
_OG = _OO + N_OPTIONS  # observer gains
_DT = _OG + N_OBS_GAINS  # disturbance table [axis, term, (kind, a, b, c)]
_D = _DT + N_DIST  # disturbance at the stage time (D_*)
_TR = _D + N_AXES  # cos phi, sin phi, cos theta, sin theta, cos psi, sin psi (true state)
_TM = _TR + 6  # the same of the measured state
_DH = _TM + 6  # disturbance estimate (D_*)
_U = _DH + N_AXES  # inputs (U_*)
_XM = _U + N_INPUT  # measured plant state (S_*)
_E = _XM + N_STATE  # per-axis error, rate error, reference acceleration (D_*) ...
_ED = _E + N_AXES
_AR = _ED + N_AXES
_V = _AR + N_AXES  # ... and the law's output v (D_*)
_AM = _V + N_AXES  # model accelerations the observer subtracts (D_*)
_ST = _AM + N_AXES  # sin(tilt_max)
_IX = _ST + 1  # index accumulators [tracked axis, N_ACC]
_EF = _IX + N_TRACKED * N_ACC  # control effort int u^2 dt (4)
_UP = _EF + 4  # u^2 at the previous step (4)
_PK = _UP + 4  # peaks (K_TILT holds the smallest cos phi cos theta until the end)
_NS = _PK + N_PEAKS  # noise std per group
_NV = _NS + N_NOISE  # noise of each plant state this step
_AL = _NV + N_STATE  # 1 while the vehicle flies, 0 once diverged
_WB = _AL + 1  # omega_bar with the plant's parameters (0 unless I_r != 0)
_WBM = _WB + 1  # the same with the model's
_BAD = _WBM + 1  # scratch of the divergence check
N_SLOTS = _BAD + 1

#: Order of the three tuples :func:`simulate_batch` takes.
SETUP_FIELDS = ("kind", "obs_kind", "reading", "mission", "printed_circle", "dt", "n_steps",
                "log_every")
INPUT_FIELDS = ("x0", "p", "p_model", "gains", "opts", "obs_gains", "dist", "noise_std",
                "noise_seed")
OUTPUT_FIELDS = ("log_y", "log_r", "log_u", "log_d", "log_dhat", "acc_out", "effort_out",
                 "peaks_out", "status_out", "t_end_out")

_JIT = {"cache": True, "error_model": "numpy"}


@numba.njit(**_JIT, inline="always")
def _u32(k: int) -> int:
    """k through uint32: LLVM then knows 0 <= k < 2^32, so indices built from it are not
    negative and numba's negative-index wraparound folds away (else it blocks SIMD)."""
    return np.int64(np.uint32(k))


@numba.njit(**_JIT)
def _disturbance(w: np.ndarray, nb: int, t: float, active: np.ndarray) -> None:
    """d at t of every vehicle (vehicle/disturbances.py's terms). Terms no vehicle of the
    block has are skipped; an axis whose terms equal the previous axis' for every vehicle
    (``all=...``) copies its values (``active[axis, MAX_TERMS]``)."""
    nb = _u32(nb)
    for a in range(N_AXES):
        row = (_D + a) * B
        if active[a, MAX_TERMS]:
            for i in range(nb):
                w[row + i] = w[row - B + i]
            continue
        for i in range(nb):
            w[row + i] = 0.0
        for k in range(MAX_TERMS):
            if not active[a, k]:
                continue
            base = (_DT + (a * MAX_TERMS + k) * 4) * B
            for i in range(nb):
                kind = w[base + i]
                c1 = w[base + B + i]
                c2 = w[base + 2 * B + i]
                total = w[row + i]
                harmonic = c1 * vsin(c2 * t + w[base + 3 * B + i])
                if kind == KIND_CONST:
                    total += c1
                elif kind == KIND_STEP:
                    if t > c2:
                        total += c1
                elif kind == KIND_HARMONIC:
                    total += harmonic
                w[row + i] = total


@numba.njit(**_JIT)
def _disturbance_plan(w: np.ndarray, nb: int) -> np.ndarray:
    """``[axis, term]``: some vehicle has this term; ``[axis, MAX_TERMS]``: every vehicle's
    terms on this axis equal those on the previous axis."""
    plan = np.zeros((N_AXES, MAX_TERMS + 1), dtype=np.bool_)
    for a in range(N_AXES):
        same = a > 0
        for k in range(MAX_TERMS):
            for c in range(4):
                row = (_DT + (a * MAX_TERMS + k) * 4 + c) * B
                for i in range(nb):
                    if c == 0 and w[row + i] != 0.0:
                        plan[a, k] = True
                    if a > 0 and w[row + i] != w[row - MAX_TERMS * 4 * B + i]:
                        same = False
        plan[a, MAX_TERMS] = same
    return plan


@numba.njit(**_JIT, inline="always")
def _attitude_trig(w: np.ndarray, nb: int, state: int, trig: int) -> None:
    """cos/sin of roll, pitch and yaw of the state rows at ``state`` into the six rows at
    ``trig`` (cos phi, sin phi, cos theta, sin theta, cos psi, sin psi)."""
    for i in range(nb):
        sp, cp = sincos(w[(state + S_PHI) * B + i])
        st, ct = sincos(w[(state + S_THETA) * B + i])
        ss, cs = sincos(w[(state + S_PSI) * B + i])
        w[trig * B + i] = cp
        w[(trig + 1) * B + i] = sp
        w[(trig + 2) * B + i] = ct
        w[(trig + 3) * B + i] = st
        w[(trig + 4) * B + i] = cs
        w[(trig + 5) * B + i] = ss


@numba.njit(**_JIT)
def _measure(w: np.ndarray, nb: int, noisy: bool) -> None:
    """The measured state (with this step's noise) and the trigonometry of both states."""
    nb = _u32(nb)
    if noisy:
        for k in range(N_STATE):
            std, noise = (_NS + _u32(_NOISE_GROUP_OF[k])) * B, (_NV + k) * B
            for i in range(nb):
                x = w[(_YT + k) * B + i]
                w[(_XM + k) * B + i] = x + w[noise + i] if w[std + i] > 0.0 else x
    else:
        for k in range(N_STATE):
            for i in range(nb):
                w[(_XM + k) * B + i] = w[(_YT + k) * B + i]
    _attitude_trig(w, nb, _XM, _TM)
    if noisy:
        _attitude_trig(w, nb, _YT, _TR)
    else:
        for k in range(6):
            for i in range(nb):
                w[(_TR + k) * B + i] = w[(_TM + k) * B + i]


@numba.njit(**_JIT)
def _observer_estimate(w: np.ndarray, nb: int, obs_kind: int) -> None:
    """d_hat from the observer state (nhdo.py / ftdo.py), zero without an observer."""
    nb = _u32(nb)
    for a in range(N_AXES):
        row = (_DH + a) * B
        if obs_kind == _OBS_NHDO:
            z0 = (_YT + _O0 + 2 * a) * B
            vel = (_XM + _u32(AXIS_VEL_SLOT[a])) * B
            l1 = (_OG + 3 * a + 1) * B
            for i in range(nb):
                w[row + i] = w[z0 + i] + w[l1 + i] * w[vel + i]
        elif obs_kind == _OBS_FTDO:
            z1 = (_YT + _O0 + 3 * a + 1) * B
            for i in range(nb):
                w[row + i] = w[z1 + i]
        else:
            for i in range(nb):
                w[row + i] = 0.0


@numba.njit(**_JIT)
def _law(w: np.ndarray, nb: int, kind: int, brake: bool, a: int) -> None:
    """v of axis ``a`` (before d_hat) and the law's state derivatives, for every vehicle:
    rows _E, _ED, _AR in, _V and the controller-state rows of _KO out (laws.py dispatch)."""
    nb = _u32(nb)
    a = _u32(a)
    e_r, ed_r, ar_r, v_r = (_E + a) * B, (_ED + a) * B, (_AR + a) * B, (_V + a) * B
    g = _GG * B
    if kind == _KIND_ISMC:
        cs, csd = (_YT + _C0 + 3 * a) * B, (_KO + _C0 + 3 * a) * B
        for i in range(nb):
            e, ed = w[e_r + i], w[ed_r + i]
            w[v_r + i] = ismc_core(e, ed, w[ar_r + i], w[g + (G_K + a) * B + i],
                                   w[g + (G_C1 + a) * B + i], w[g + (G_C2 + a) * B + i],
                                   w[cs + i], w[cs + B + i])
            w[csd + i] = e
            w[csd + B + i] = ed
    elif kind == _KIND_TSC:
        cs, csd = (_YT + _C0 + 3 * a) * B, (_KO + _C0 + 3 * a) * B
        for i in range(nb):
            e, ed = w[e_r + i], w[ed_r + i]
            w[v_r + i] = tsc_core(
                e, ed, w[ar_r + i], w[g + (G_W1 + a) * B + i], w[g + (G_W2 + a) * B + i],
                w[g + (G_T + a) * B + i], w[g + (G_P1 + a) * B + i] / w[g + (G_Q1 + a) * B + i],
                w[g + (G_P2 + a) * B + i] / w[g + (G_Q2 + a) * B + i], w[cs + i], w[cs + B + i],
            )
            w[csd + i] = e
            w[csd + B + i] = ed
    elif kind == _KIND_FTSTC:
        cs, csd = (_YT + _C0 + 3 * a) * B, (_KO + _C0 + 3 * a) * B
        for i in range(nb):
            w[v_r + i], w[csd + i] = ftstc_core(
                w[e_r + i], w[ed_r + i], w[ar_r + i], w[g + (G_BETA + a) * B + i],
                w[g + (G_GAMMA + a) * B + i], w[g + (G_K1 + a) * B + i],
                w[g + (G_K2 + a) * B + i], w[cs + i],
            )
    else:  # RFBL, PDFL (rfbl.py)
        cs, csd = (_YT + _C0 + a) * B, (_KO + _C0 + a) * B
        if brake:
            for i in range(nb):
                w[v_r + i], w[csd + i] = rfbl_of(
                    w[e_r + i], w[ed_r + i], w[ar_r + i], w[g + (G_KP + a) * B + i],
                    w[g + (G_KD + a) * B + i], w[g + (G_K1 + a) * B + i],
                    w[g + (G_K2 + a) * B + i], w[g + (G_C + a) * B + i],
                    w[g + (G_AB + a) * B + i], w[g + (G_KB + a) * B + i], w[cs + i],
                )
        else:
            for i in range(nb):
                w[v_r + i], w[csd + i] = rfbl_core(
                    w[e_r + i], w[ed_r + i], w[ar_r + i], w[g + (G_KP + a) * B + i],
                    w[g + (G_KD + a) * B + i], w[g + (G_K1 + a) * B + i],
                    w[g + (G_K2 + a) * B + i], w[g + (G_C + a) * B + i], w[cs + i],
                )
    for i in range(nb):
        w[v_r + i] -= w[(_DH + a) * B + i]


@numba.njit(**_JIT)
def _outer_errors(w: np.ndarray, nb: int, r: np.ndarray) -> None:
    """Errors, rate errors and reference accelerations of z, x, y (cascade.py step 1)."""
    nb = _u32(nb)
    for i in range(nb):
        ff = w[(_OO + O_FEEDFORWARD) * B + i] > 0.5
        w[(_E + D_Z) * B + i] = w[(_XM + S_Z) * B + i] - r[R_Z]
        w[(_E + D_X) * B + i] = w[(_XM + S_X) * B + i] - r[R_X]
        w[(_E + D_Y) * B + i] = w[(_XM + S_Y) * B + i] - r[R_Y]
        w[(_ED + D_Z) * B + i] = w[(_XM + S_ZD) * B + i] - (r[R_VZ] if ff else 0.0)
        w[(_ED + D_X) * B + i] = w[(_XM + S_XD) * B + i] - (r[R_VX] if ff else 0.0)
        w[(_ED + D_Y) * B + i] = w[(_XM + S_YD) * B + i] - (r[R_VY] if ff else 0.0)
        w[(_AR + D_Z) * B + i] = r[R_AZ] if ff else 0.0
        w[(_AR + D_X) * B + i] = r[R_AX] if ff else 0.0
        w[(_AR + D_Y) * B + i] = r[R_AY] if ff else 0.0


@numba.njit(**_JIT)
def _thrust_and_attitude_errors(w: np.ndarray, nb: int, r: np.ndarray) -> None:
    """Thrust, virtual inputs, desired roll/pitch, the attitude-reference filter and the
    attitude errors (cascade.py steps 2-4)."""
    nb = _u32(nb)
    for i in range(nb):
        pm = _PM * B + i
        m = w[pm + P_M * B]
        ff = w[(_OO + O_FEEDFORWARD) * B + i] > 0.5
        fz = thrust_of(m, w[pm + P_G * B], w[pm + P_XI_Z * B], w[(_XM + S_ZD) * B + i],
                       w[(_V + D_Z) * B + i], w[_TM * B + i] * w[(_TM + 2) * B + i],
                       w[(_OO + O_THRUST_MIN) * B + i], w[(_OO + O_THRUST_MAX) * B + i])
        fx, fy = virtual_inputs_of(m, fz, w[pm + P_XI_X * B], w[(_XM + S_XD) * B + i],
                                   w[(_V + D_X) * B + i], w[pm + P_XI_Y * B],
                                   w[(_XM + S_YD) * B + i], w[(_V + D_Y) * B + i],
                                   w[(_OO + O_ACC_H_MAX) * B + i])
        phi_des, theta_des = roll_pitch_of(fx, fy, w[(_TM + 5) * B + i], w[(_TM + 4) * B + i],
                                           w[_ST * B + i])
        w[(_U + U_FZ) * B + i] = fz
        w[(_U + U_FX) * B + i] = fx
        w[(_U + U_FY) * B + i] = fy
        wn = w[(_OO + O_ANGLE_FILTER) * B + i]
        phi_f, phid_f = w[(_YT + _C0 + C_PHI_F) * B + i], w[(_YT + _C0 + C_PHID_F) * B + i]
        theta_f = w[(_YT + _C0 + C_THETA_F) * B + i]
        thetad_f = w[(_YT + _C0 + C_THETAD_F) * B + i]
        phidd_f = angle_filter_of(wn, phi_des, phi_f, phid_f)
        thetadd_f = angle_filter_of(wn, theta_des, theta_f, thetad_f)
        w[(_KO + _C0 + C_PHI_F) * B + i] = phid_f if ff else 0.0
        w[(_KO + _C0 + C_PHID_F) * B + i] = phidd_f if ff else 0.0
        w[(_KO + _C0 + C_THETA_F) * B + i] = thetad_f if ff else 0.0
        w[(_KO + _C0 + C_THETAD_F) * B + i] = thetadd_f if ff else 0.0
        phi_ref = phi_f if ff else phi_des
        theta_ref = theta_f if ff else theta_des
        w[(_E + D_PHI) * B + i] = w[(_XM + S_PHI) * B + i] - phi_ref
        w[(_E + D_THETA) * B + i] = w[(_XM + S_THETA) * B + i] - theta_ref
        w[(_E + D_PSI) * B + i] = vwrap_pi(w[(_XM + S_PSI) * B + i] - r[R_YAW])
        w[(_ED + D_PHI) * B + i] = w[(_XM + S_PHID) * B + i] - (phid_f if ff else 0.0)
        w[(_ED + D_THETA) * B + i] = w[(_XM + S_THETAD) * B + i] - (thetad_f if ff else 0.0)
        w[(_ED + D_PSI) * B + i] = w[(_XM + S_PSID) * B + i] - (r[R_YAWD] if ff else 0.0)
        w[(_AR + D_PHI) * B + i] = phidd_f if ff else 0.0
        w[(_AR + D_THETA) * B + i] = thetadd_f if ff else 0.0
        w[(_AR + D_PSI) * B + i] = r[R_YAWDD] if ff else 0.0


@numba.njit(**_JIT)
def _rotor_speed_residuals(w: np.ndarray, nb: int) -> None:
    """omega_bar of eq. (1) (paper_model.residual_rotor_speed) with the plant's and the
    model's parameters, where I_r is not zero (rows _WB, _WBM)."""
    u = _U * B
    for i in range(nb):
        for row, p0 in ((_WB, _PP), (_WBM, _PM)):
            p = p0 * B + i
            wbar = 0.0
            if w[p + P_IR * B] != 0.0:
                wbar = residual_rotor_speed_of(
                    w[u + U_FZ * B + i], w[u + U_TPHI * B + i], w[u + U_TTHETA * B + i],
                    w[u + U_TPSI * B + i], w[p + P_KF * B], w[p + P_KM * B], w[p + P_L * B],
                )
            w[row * B + i] = wbar


@numba.njit(**_JIT, inline="always")
def _accelerations(w: np.ndarray, i: int, x0: int, tr: int, p0: int, wb: int,
                   reading: int) -> tuple[float, float, float, float, float, float]:
    """f(x) + g(x) u of every axis (paper_model.py, D_* order) for vehicle i: state rows from
    x0, trigonometry from tr, parameters from p0, omega_bar from row wb."""
    p = p0 * B + i
    u = _U * B + i
    wbar = w[wb * B + i]
    ir = w[p + P_IR * B]
    a_phi, a_theta, a_psi = rotational_accelerations_of(
        w[(x0 + S_PHID) * B + i], w[(x0 + S_THETAD) * B + i], w[(x0 + S_PSID) * B + i],
        w[u + U_TPHI * B], w[u + U_TTHETA * B], w[u + U_TPSI * B], w[p + P_IX * B],
        w[p + P_IY * B], w[p + P_IZ * B], ir, w[p + P_XI_PHI * B], w[p + P_XI_THETA * B],
        w[p + P_XI_PSI * B], wbar,
    )
    a_z, a_x, a_y = translational_accelerations_of(
        w[tr * B + i], w[(tr + 1) * B + i], w[(tr + 2) * B + i], w[(tr + 3) * B + i],
        w[(tr + 4) * B + i], w[(tr + 5) * B + i], w[(x0 + S_ZD) * B + i],
        w[(x0 + S_XD) * B + i], w[(x0 + S_YD) * B + i], w[u + U_FZ * B], w[u + U_FX * B],
        w[u + U_FY * B], w[p + P_M * B], w[p + P_G * B], w[p + P_XI_X * B], w[p + P_XI_Y * B],
        w[p + P_XI_Z * B], reading,
    )
    return a_z, a_phi, a_theta, a_psi, a_x, a_y


@numba.njit(**_JIT)
def _torques(w: np.ndarray, nb: int) -> None:
    """Torques by feedback linearisation (cascade.py step 5)."""
    nb = _u32(nb)
    for i in range(nb):
        pm = _PM * B + i
        tphi, ttheta, tpsi = torques_of(
            w[pm + P_IX * B], w[pm + P_IY * B], w[pm + P_IZ * B], w[pm + P_XI_PHI * B],
            w[pm + P_XI_THETA * B], w[pm + P_XI_PSI * B], w[(_XM + S_PHID) * B + i],
            w[(_XM + S_THETAD) * B + i], w[(_XM + S_PSID) * B + i], w[(_V + D_PHI) * B + i],
            w[(_V + D_THETA) * B + i], w[(_V + D_PSI) * B + i],
        )
        w[(_U + U_TPHI) * B + i] = tphi
        w[(_U + U_TTHETA) * B + i] = ttheta
        w[(_U + U_TPSI) * B + i] = tpsi


@numba.njit(**_JIT)
def _plant(w: np.ndarray, nb: int, reading: int, model_differs: bool) -> None:
    """The plant's derivative (paper_model.py: the true state, the plant's parameters, plus
    d) and the model accelerations the observer subtracts (the measured state, the model's
    parameters)."""
    nb = _u32(nb)
    for i in range(nb):
        a_z, a_phi, a_theta, a_psi, a_x, a_y = _accelerations(w, i, _YT, _TR, _PP, _WB,
                                                              reading)
        w[(_KO + S_Z) * B + i] = w[(_YT + S_ZD) * B + i]
        w[(_KO + S_PHI) * B + i] = w[(_YT + S_PHID) * B + i]
        w[(_KO + S_THETA) * B + i] = w[(_YT + S_THETAD) * B + i]
        w[(_KO + S_PSI) * B + i] = w[(_YT + S_PSID) * B + i]
        w[(_KO + S_X) * B + i] = w[(_YT + S_XD) * B + i]
        w[(_KO + S_Y) * B + i] = w[(_YT + S_YD) * B + i]
        w[(_KO + S_ZD) * B + i] = a_z + w[(_D + D_Z) * B + i]
        w[(_KO + S_PHID) * B + i] = a_phi + w[(_D + D_PHI) * B + i]
        w[(_KO + S_THETAD) * B + i] = a_theta + w[(_D + D_THETA) * B + i]
        w[(_KO + S_PSID) * B + i] = a_psi + w[(_D + D_PSI) * B + i]
        w[(_KO + S_XD) * B + i] = a_x + w[(_D + D_X) * B + i]
        w[(_KO + S_YD) * B + i] = a_y + w[(_D + D_Y) * B + i]
        if model_differs:
            a_z, a_phi, a_theta, a_psi, a_x, a_y = _accelerations(w, i, _XM, _TM, _PM, _WBM,
                                                                  reading)
        w[(_AM + D_Z) * B + i] = a_z
        w[(_AM + D_PHI) * B + i] = a_phi
        w[(_AM + D_THETA) * B + i] = a_theta
        w[(_AM + D_PSI) * B + i] = a_psi
        w[(_AM + D_X) * B + i] = a_x
        w[(_AM + D_Y) * B + i] = a_y


@numba.njit(**_JIT)
def _observer_derivative(w: np.ndarray, nb: int, obs_kind: int) -> None:
    """The observer-state derivative (nhdo.py / ftdo.py) from the measured state."""
    nb = _u32(nb)
    for a in range(N_AXES):
        vel, am = (_XM + _u32(AXIS_VEL_SLOT[a])) * B, (_AM + a) * B
        if obs_kind == _OBS_NHDO:
            z, zd, g = (_YT + _O0 + 2 * a) * B, (_KO + _O0 + 2 * a) * B, (_OG + 3 * a) * B
            for i in range(nb):
                w[zd + i], w[zd + B + i] = nhdo_axis_derivative(
                    w[g + i], w[g + B + i], w[g + 2 * B + i], w[vel + i], w[z + i],
                    w[z + B + i], w[am + i],
                )
        elif obs_kind == _OBS_FTDO:
            z, zd, g = (_YT + _O0 + 3 * a) * B, (_KO + _O0 + 3 * a) * B, _OG * B
            for i in range(nb):
                w[zd + i], w[zd + B + i], w[zd + 2 * B + i] = ftdo_axis_derivative(
                    w[g + F_LAMBDA * B + i], w[g + (F_LAMBDA + 1) * B + i],
                    w[g + (F_LAMBDA + 2) * B + i], w[g + (F_L + a) * B + i], w[z + i],
                    w[z + B + i], w[z + 2 * B + i], w[vel + i], w[am + i],
                )


@numba.njit(**_JIT)
def _evaluate(w: np.ndarray, nb: int, r: np.ndarray, kind: int, obs_kind: int, reading: int,
              model_differs: bool, noisy: bool, brake: bool, with_rotor: bool) -> None:
    """d/dt of the augmented state in rows _YT into rows _KO (reference r, disturbance in
    rows _D); leaves u, d_hat in their rows. The order of cascade.cascade_eval."""
    _measure(w, nb, noisy)
    _observer_estimate(w, nb, obs_kind)
    _outer_errors(w, nb, r)
    for k in range(3):
        _law(w, nb, kind, brake, _OUTER_AXES[k])
    _thrust_and_attitude_errors(w, nb, r)
    for k in range(3):
        _law(w, nb, kind, brake, _ATTITUDE_AXES[k])
    _torques(w, nb)
    if with_rotor:
        _rotor_speed_residuals(w, nb)
    _plant(w, nb, reading, model_differs)
    _observer_derivative(w, nb, obs_kind)


@numba.njit(**_JIT)
def _splitmix64(state: np.ndarray, i: int) -> float:
    """A uniform double in (0, 1] from row i's SplitMix64 stream (advances it)."""
    s = state[i] + np.uint64(0x9E3779B97F4A7C15)
    state[i] = s
    z = (s ^ (s >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (float(z >> np.uint64(11)) + 1.0) * (1.0 / 9007199254740992.0)


@numba.njit(**_JIT)
def _draw_noise(w: np.ndarray, nb: int, rng: np.ndarray) -> None:
    """This step's measurement noise of every plant state (Box-Muller pairs)."""
    for i in range(nb):
        for k in range(0, N_STATE, 2):
            radius = math.sqrt(-2.0 * math.log(_splitmix64(rng, i)))
            angle = 2.0 * math.pi * _splitmix64(rng, i)
            w[(_NV + k) * B + i] = (w[(_NS + _NOISE_GROUP_OF[k]) * B + i] * radius
                                    * math.cos(angle))
            w[(_NV + k + 1) * B + i] = (w[(_NS + _NOISE_GROUP_OF[k + 1]) * B + i] * radius
                                        * math.sin(angle))


@numba.njit(**_JIT, inline="always")
def _tracking_error(w: np.ndarray, i: int, a: int, r: np.ndarray) -> float:
    """Error of tracked axis a (TRACKED_AXES order) of the true state."""
    if a == 0:
        return w[(_Y + S_X) * B + i] - r[R_X]
    if a == 1:
        return w[(_Y + S_Y) * B + i] - r[R_Y]
    if a == 2:
        return w[(_Y + S_Z) * B + i] - r[R_Z]
    return vwrap_pi(w[(_Y + S_PSI) * B + i] - r[R_YAW])


@numba.njit(**_JIT)
def _record_step(w: np.ndarray, nb: int, step: int, t: float, dt: float, r: np.ndarray) -> None:
    """Indices, effort and peaks of the flying vehicles at t (state rows _Y, inputs _U)."""
    nb = _u32(nb)
    for a in range(N_TRACKED):
        acc = (_IX + a * N_ACC) * B
        for i in range(nb):
            flying = w[_AL * B + i] > 0.0
            iae, itae, ise, itse, mx, ts, pt, pa, out, n = indices_step(
                w[acc + A_IAE * B + i], w[acc + A_ITAE * B + i], w[acc + A_ISE * B + i],
                w[acc + A_ITSE * B + i], w[acc + A_MAX * B + i], w[acc + A_TS * B + i],
                w[acc + A_PREV_T * B + i], w[acc + A_PREV_ABS * B + i],
                w[acc + A_BAND * B + i], w[acc + A_N * B + i], t, _tracking_error(w, i, a, r),
            )
            if flying:
                w[acc + A_IAE * B + i] = iae
                w[acc + A_ITAE * B + i] = itae
                w[acc + A_ISE * B + i] = ise
                w[acc + A_ITSE * B + i] = itse
                w[acc + A_MAX * B + i] = mx
                w[acc + A_TS * B + i] = ts
                w[acc + A_PREV_T * B + i] = pt
                w[acc + A_PREV_ABS * B + i] = pa
                w[acc + A_OUTSIDE * B + i] = out
                w[acc + A_N * B + i] = n
    for i in range(nb):
        flying = w[_AL * B + i] > 0.0
        for a in range(4):
            val = w[(_U + a) * B + i] * w[(_U + a) * B + i]
            effort = w[(_EF + a) * B + i]
            if step > 0:
                effort += 0.5 * dt * (w[(_UP + a) * B + i] + val)
            if flying:
                w[(_EF + a) * B + i] = effort
                w[(_UP + a) * B + i] = val
        pk = _PK * B + i
        fz = w[(_U + U_FZ) * B + i]
        tilt = min(w[pk + K_TILT * B], w[_TR * B + i] * w[(_TR + 2) * B + i])
        thrust_max = max(w[pk + K_THRUST_MAX * B], fz)
        thrust_min = min(w[pk + K_THRUST_MIN * B], fz)
        tau_phi = max(w[pk + K_TAU_PHI * B], abs(w[(_U + U_TPHI) * B + i]))
        tau_theta = max(w[pk + K_TAU_THETA * B], abs(w[(_U + U_TTHETA) * B + i]))
        tau_psi = max(w[pk + K_TAU_PSI * B], abs(w[(_U + U_TPSI) * B + i]))
        if flying:
            w[pk + K_TILT * B] = tilt
            w[pk + K_THRUST_MAX * B] = thrust_max
            w[pk + K_THRUST_MIN * B] = thrust_min
            w[pk + K_TAU_PHI * B] = tau_phi
            w[pk + K_TAU_THETA * B] = tau_theta
            w[pk + K_TAU_PSI * B] = tau_psi


@numba.njit(**_JIT)
def _check_divergence(w: np.ndarray, nb: int, lo: int, t: float, status_out: np.ndarray,
                      t_end_out: np.ndarray) -> int:
    """Stop vehicles whose state is not finite or out of bounds; returns how many fly on."""
    nbu = _u32(nb)
    bad = _BAD * B
    for i in range(nbu):
        w[bad + i] = 0.0
    for k in range(N_AUG):
        y = (_Y + k) * B
        limit = math.inf
        if k < N_STATE:
            limit = _DIVERGED_POS_M if k in (S_X, S_Y, S_Z) else _DIVERGED_RATE
        for i in range(nbu):
            v = abs(w[y + i])
            if not v <= limit or v == math.inf:  # NaN, infinite or out of bounds
                w[bad + i] = 1.0
    alive = 0
    for i in range(nb):
        if w[_AL * B + i] == 0.0:
            continue
        if w[bad + i] > 0.0:
            w[_AL * B + i] = 0.0
            status_out[lo + i] = STATUS_DIVERGED
            t_end_out[lo + i] = t
            for k in range(N_AUG):  # keep the lane finite and quiet from here on
                w[(_Y + k) * B + i] = 0.0
        else:
            alive += 1
    return alive


@numba.njit(**_JIT)
def _stage_update(w: np.ndarray, nb: int, stage: int, dt: float, rows: np.ndarray) -> None:
    """RK4 on the integrated rows: accumulate k_stage and form the next stage's state (or
    the step's result)."""
    nb = _u32(nb)
    h = 0.5 * dt
    for j in range(rows.shape[0]):
        k = _u32(rows[j])
        y, yt, ko, ks = (_Y + k) * B, (_YT + k) * B, (_KO + k) * B, (_KS + k) * B
        if stage == 1:
            for i in range(nb):
                w[ks + i] = w[ko + i]
                w[yt + i] = w[y + i] + h * w[ko + i]
        elif stage == 2:
            for i in range(nb):
                w[ks + i] = w[ks + i] + 2.0 * w[ko + i]
                w[yt + i] = w[y + i] + h * w[ko + i]
        elif stage == 3:
            for i in range(nb):
                w[ks + i] = w[ks + i] + 2.0 * w[ko + i]
                w[yt + i] = w[y + i] + dt * w[ko + i]
        else:
            for i in range(nb):
                w[y + i] += dt / 6.0 * (w[ks + i] + w[ko + i])
                w[yt + i] = w[y + i]


@numba.njit(**_JIT)
def _integrated_rows(w: np.ndarray, nb: int, kind: int, obs_kind: int) -> np.ndarray:
    """The augmented-state rows the block's controller and observer use. The others keep
    their initial zero (their derivative is zero), so RK4 skips them."""
    used = np.zeros(N_AUG, dtype=np.bool_)
    used[:N_STATE] = True
    for a in range(N_AXES):
        if kind in (_KIND_RFBL, _KIND_PDFL):
            used[_C0 + a] = True
        elif kind == _KIND_FTSTC:
            used[_C0 + 3 * a] = True
        else:  # ISMC, TSC
            used[_C0 + 3 * a] = used[_C0 + 3 * a + 1] = True
        if obs_kind == _OBS_NHDO:
            used[_O0 + 2 * a] = used[_O0 + 2 * a + 1] = True
        elif obs_kind == _OBS_FTDO:
            used[_O0 + 3 * a] = used[_O0 + 3 * a + 1] = used[_O0 + 3 * a + 2] = True
    for i in range(nb):
        if w[(_OO + O_FEEDFORWARD) * B + i] > 0.5:
            for k in (C_PHI_F, C_PHID_F, C_THETA_F, C_THETAD_F):
                used[_C0 + k] = True
    return np.nonzero(used)[0]


@numba.njit(**_JIT)
def _block_flags(w: np.ndarray, nb: int) -> tuple[bool, bool, bool]:
    """Which optional parts a block needs: the RFBL braking term, measurement noise, the
    rotor-inertia term (any vehicle of the block)."""
    brake = noisy = with_rotor = False
    for i in range(nb):
        for a in range(N_AXES):
            brake = brake or w[(_GG + G_AB + a) * B + i] > 0.0
        for g in range(N_NOISE):
            noisy = noisy or w[(_NS + g) * B + i] > 0.0
        with_rotor = with_rotor or w[(_PP + P_IR) * B + i] != 0.0 or w[(_PM + P_IR) * B + i] != 0.0
    return brake, noisy, with_rotor


@numba.njit(**_JIT)
def _simulate_block(lo: int, hi: int, setup: tuple, inputs: tuple, outputs: tuple) -> None:
    """Rows lo..hi-1 of the batch (hi - lo <= BLOCK), from t = 0 for n_steps steps."""
    kind, obs_kind, reading, mission, printed_circle, dt, n_steps, log_every = setup
    x0, p, p_model, gains, opts, obs_gains, dist, noise_std, noise_seed = inputs
    log_y, log_r, log_u, log_d, log_dhat, acc_out, effort_out, peaks_out, status_out = outputs[:9]
    t_end_out = outputs[9]
    nb = hi - lo
    w = np.zeros(N_SLOTS * B)
    mismatch = p_model.shape[0] != 0
    for i in range(nb):
        row = lo + i
        for k in range(N_STATE):
            w[(_Y + k) * B + i] = x0[row, k]
        for k in range(N_PARAMS):
            w[(_PP + k) * B + i] = p[row, k]
            w[(_PM + k) * B + i] = p_model[row, k] if mismatch else p[row, k]
        for k in range(N_GAINS_MAX):
            w[(_GG + k) * B + i] = gains[row, k]
        for k in range(N_OPTIONS):
            w[(_OO + k) * B + i] = opts[row, k]
        w[_ST * B + i] = math.sin(opts[row, O_TILT_MAX])
        for k in range(N_OBS_GAINS):
            w[(_OG + k) * B + i] = obs_gains[row, k]
        for a in range(N_AXES):
            for m in range(MAX_TERMS):
                for c in range(4):
                    w[(_DT + (a * MAX_TERMS + m) * 4 + c) * B + i] = dist[row, a, m, c]
        for g in range(N_NOISE):
            w[(_NS + g) * B + i] = noise_std[row, g]
        w[_AL * B + i] = 1.0
        w[(_PK + K_TILT) * B + i] = 1.0
        w[(_PK + K_THRUST_MIN) * B + i] = math.inf
        status_out[row] = STATUS_COMPLETED
    brake, noisy, with_rotor = _block_flags(w, nb)
    active = _disturbance_plan(w, nb)
    rows = _integrated_rows(w, nb, kind, obs_kind)
    rng = noise_seed[lo:hi].copy()
    model_differs = mismatch or noisy
    r = np.zeros(N_REF)
    # Settling bands: 2 % of each axis' initial step (meaningful where the reference holds).
    reference_at(mission, 0.0, printed_circle, r)
    acc0 = np.zeros(N_ACC)
    for a in range(N_TRACKED):
        for i in range(nb):
            indices_start(acc0, SETTLING_BAND * abs(_tracking_error(w, i, a, r)))
            for k in range(N_ACC):
                w[(_IX + a * N_ACC + k) * B + i] = acc0[k]
    for k in range(N_AUG):
        for i in range(nb):
            w[(_YT + k) * B + i] = w[(_Y + k) * B + i]
    _disturbance(w, nb, 0.0, active)
    n_log = 0
    t = 0.0
    for step in range(n_steps + 1):
        t = step * dt
        t_next = (step + 1) * dt
        if noisy:
            _draw_noise(w, nb, rng)
        reference_at(mission, t, printed_circle, r)
        _evaluate(w, nb, r, kind, obs_kind, reading, model_differs, noisy, brake, with_rotor)
        if _check_divergence(w, nb, lo, t, status_out, t_end_out) == 0:
            break
        _record_step(w, nb, step, t, dt, r)
        if log_every > 0 and step % log_every == 0 and n_log < log_y.shape[1]:
            for i in range(nb):
                if w[_AL * B + i] > 0.0:
                    row = lo + i
                    for k in range(N_AUG):
                        log_y[row, n_log, k] = w[(_Y + k) * B + i]
                    for k in range(N_REF):
                        log_r[row, n_log, k] = r[k]
                    for k in range(N_INPUT):
                        log_u[row, n_log, k] = w[(_U + k) * B + i]
                    for k in range(N_AXES):
                        log_d[row, n_log, k] = w[(_D + k) * B + i]
                        log_dhat[row, n_log, k] = w[(_DH + k) * B + i]
            n_log += 1
        if step == n_steps:
            break
        for stage in range(1, 4):  # stages 2..4 of RK4
            _stage_update(w, nb, stage, dt, rows)
            if stage == 1:
                reference_at(mission, t + 0.5 * dt, printed_circle, r)
                _disturbance(w, nb, t + 0.5 * dt, active)
            elif stage == 3:
                reference_at(mission, t_next, printed_circle, r)
                _disturbance(w, nb, t_next, active)  # also the next step's d(t)
            _evaluate(w, nb, r, kind, obs_kind, reading, model_differs, noisy, brake,
                      with_rotor)
        _stage_update(w, nb, stage + 1, dt, rows)
    for i in range(nb):
        row = lo + i
        if w[_AL * B + i] > 0.0:
            t_end_out[row] = t
        for a in range(N_TRACKED):
            for k in range(N_ACC):
                acc_out[row, a, k] = w[(_IX + a * N_ACC + k) * B + i]
        for a in range(4):
            effort_out[row, a] = w[(_EF + a) * B + i]
        for k in range(N_PEAKS):
            peaks_out[row, k] = w[(_PK + k) * B + i]
        peaks_out[row, K_TILT] = math.acos(max(-1.0, min(1.0, peaks_out[row, K_TILT])))


@numba.njit(cache=True, parallel=True)
def simulate_batch(setup: tuple, inputs: tuple, outputs: tuple) -> None:
    """Run every row of the batch: blocks of BLOCK rows in parallel (with
    :func:`run_simulate_batch`, each thread takes the next block when done with one).

    ``setup``, ``inputs`` and ``outputs`` hold the fields named by SETUP_FIELDS,
    INPUT_FIELDS and OUTPUT_FIELDS (inputs and outputs have one row per vehicle; an empty
    ``p_model`` means the controller's model is the plant).
    """
    n = inputs[0].shape[0]
    n_blocks = (n + B - 1) // B
    for b in numba.prange(n_blocks):
        _simulate_block(b * B, min(n, (b + 1) * B), setup, inputs, outputs)


def run_simulate_batch(setup: tuple, inputs: tuple, outputs: tuple) -> None:
    """:func:`simulate_batch` with one block per parallel chunk: a thread that the machine's
    load slows down takes fewer blocks instead of holding up the others."""
    previous = numba.get_parallel_chunksize()
    numba.set_parallel_chunksize(1)
    try:
        simulate_batch(setup, inputs, outputs)
    finally:
        numba.set_parallel_chunksize(previous)


def allocate_outputs(n: int, n_steps: int, log_every: int) -> dict[str, np.ndarray]:
    """Output arrays of :func:`simulate_batch` for n rows, by OUTPUT_FIELDS name."""
    n_log = (n_steps // log_every + 1) if log_every > 0 else 0
    return {
        "log_y": np.zeros((n, n_log, N_AUG)),
        "log_r": np.zeros((n, n_log, N_REF)),
        "log_u": np.zeros((n, n_log, N_INPUT)),
        "log_d": np.zeros((n, n_log, N_AXES)),
        "log_dhat": np.zeros((n, n_log, N_AXES)),
        "acc_out": np.zeros((n, N_TRACKED, N_ACC)),
        "effort_out": np.zeros((n, 4)),
        "peaks_out": np.zeros((n, N_PEAKS)),
        "status_out": np.zeros(n, dtype=np.int64),
        "t_end_out": np.zeros(n),
    }
