"""The flight vehicle's physics step in the air, compiled: rotors -> disturbance -> RK4 ->
ground check, in one call on preallocated arrays.

:func:`air_step` chains the compiled functions that hold each equation once:
:func:`~quadsil.vehicle.rotors.rotor_step` (rotor lag, thrust, wrench),
:func:`~quadsil.vehicle.disturbances.disturbance_at` (the paper's per-axis disturbance),
:func:`~quadsil.vehicle.rigid_body.rk4_free_step` (the free-flight RK4 of eq. (1)) and the
ground's checks (:func:`~quadsil.vehicle.ground.gear_may_touch`,
:func:`~quadsil.vehicle.ground.state_diverged`, :func:`~quadsil.vehicle.ground.lowest_foot_m`).
Where the ground may act it stops after the rotors and the disturbance and hands the inputs
back: the contact step, the rest and the crash state machine stay in
:class:`~quadsil.vehicle.ground.Ground` (interpreted; they run around take-off and landing
only). The arithmetic is that of the interpreted chain, in the same order: the same inputs
give the same bits (tests/test_vehicle_flight.py).
"""

from __future__ import annotations

import numba
import numpy as np

from quadsil.model.paper_model import D_PHI, D_PSI, D_THETA, D_X, D_Y, D_Z
from quadsil.vehicle.disturbances import disturbance_at
from quadsil.vehicle.ground import gear_may_touch, lowest_foot_m, state_diverged
from quadsil.vehicle.rigid_body import rk4_free_step, rotate_world_to_body
from quadsil.vehicle.rotors import W_FX, W_FY, W_FZ, W_H, W_TX, W_TY, W_TZ, rotor_step

#: What :func:`air_step` returns.
AIR_DONE = 0  # integrated in the air, nothing left to do
NEEDS_GROUND = 1  # not integrated: the ground may act (inputs in ``out``)
NEEDS_CLASSIFY = 2  # integrated; the ground must classify the new state (touchdown, ...)

#: Slots of ``out``: the new state (13), the mean world acceleration (3), the body force,
#: external acceleration and body torque applied (3 each), the rotors' momentum, vz before.
O_STATE, O_ACCEL, O_FORCE, O_A_EXT, O_TORQUE, O_H, O_VZ0 = 0, 13, 16, 19, 22, 25, 26
OUT_SIZE = 27
#: Slots of ``params``: gravity, inertia, the ground's touch height, feet reach, plane
#: height and distance limit, 1.0 when a disturbance table applies.
(P_G, P_IX, P_IY, P_IZ, P_Z_TOUCH, P_REACH, P_HEIGHT, P_MAX_DISTANCE,
 P_DISTURBED) = range(9)  # fmt: skip
PARAMS_SIZE = 9

_rotate_world_to_body = numba.njit(cache=True)(rotate_world_to_body)


@numba.njit(cache=True)
def air_step(px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, t_s, h, airborne,
             commands, armed, rotor_consts, rotor_geometry, rotor_state, rotor_wrench,
             body_consts, params, feet, disturbance_table, disturbance_out, out):  # fmt: skip
    """One physics (sub)step of h seconds at time t_s from the state (13 scalars);
    ``airborne``: the ground's state is AIRBORNE. Writes ``out`` (slots above) and returns
    AIR_DONE, NEEDS_GROUND or NEEDS_CLASSIFY."""
    vbx, vby, vbz = _rotate_world_to_body((qw, qx, qy, qz), (vx, vy, vz))
    rotor_step(commands, armed, vbx, vby, vbz, rotor_consts, rotor_geometry, rotor_state,
               rotor_wrench)
    fx, fy, fz = rotor_wrench[W_FX], rotor_wrench[W_FY], rotor_wrench[W_FZ]
    tx, ty, tz = rotor_wrench[W_TX], rotor_wrench[W_TY], rotor_wrench[W_TZ]
    hz = rotor_wrench[W_H]
    ax = ay = az = 0.0
    if params[P_DISTURBED] != 0.0:
        disturbance_at(t_s, disturbance_table, disturbance_out)
        d = disturbance_out
        ax += d[D_X]
        ay += d[D_Y]
        az += d[D_Z]
        tx += params[P_IX] * d[D_PHI]
        ty += params[P_IY] * d[D_THETA]
        tz += params[P_IZ] * d[D_PSI]
    out[O_FORCE], out[O_FORCE + 1], out[O_FORCE + 2] = fx, fy, fz
    out[O_A_EXT], out[O_A_EXT + 1], out[O_A_EXT + 2] = ax, ay, az
    out[O_TORQUE], out[O_TORQUE + 1], out[O_TORQUE + 2] = tx, ty, tz
    out[O_H] = hz
    out[O_VZ0] = vz
    if not airborne or gear_may_touch(pz, vz, wx, wy, wz, params[P_REACH], params[P_Z_TOUCH],
                                      h):
        return NEEDS_GROUND
    r = rk4_free_step(px, py, pz, vx, vy, vz, qw, qx, qy, qz, wx, wy, wz, fx, fy, fz, ax, ay,
                      az - params[P_G], tx, ty, tz, hz, h, body_consts)  # fmt: skip
    for i in range(16):
        out[O_STATE + i] = r[i]
    if state_diverged(r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[10], r[11], r[12],
                      params[P_MAX_DISTANCE]):
        return NEEDS_CLASSIFY
    if r[2] + lowest_foot_m(r[6], r[7], r[8], r[9], feet) >= params[P_Z_TOUCH] \
            and r[2] >= params[P_HEIGHT]:
        return AIR_DONE
    return NEEDS_CLASSIFY


def new_buffers() -> tuple[np.ndarray, np.ndarray]:
    """Zeroed ``params`` and ``out`` arrays for :func:`air_step`."""
    return np.zeros(PARAMS_SIZE), np.zeros(OUT_SIZE)
