"""``--attitude-controller rfbl``: the paper's RFBL+NHDO attitude loop as the inner loop.

Only PX4's attitude/rate stage is replaced. Per attitude axis (phi, theta, psi: ENU/FLU ZYX)
the RFBL law of ``quadsil.control.rfbl`` (the paper's eqs. 13/22: PD plus super-twisting on
s = c e + edot) gives a desired angular acceleration, the NHDO of ``quadsil.control.nhdo``
(eqs. 24-27) estimates the lumped disturbance, subtracted once (eqs. 28/29, see
docs/paper-reading.md), and feedback linearisation of eq. (1)'s attitude rows gives the torques:

    tau_phi   = Ix (v_phi   - d_phi   - (Iy - Iz)/Ix theta' psi' + xi_phi/Ix phi')
    tau_theta = Iy (v_theta - d_theta - (Iz - Ix)/Iy phi' psi'   + xi_theta/Iy theta')
    tau_psi   = Iz (v_psi   - d_psi   - (Ix - Iy)/Iz phi' theta' + xi_psi/Iz psi')

The torques (N m, FLU) go to FRD (bridge/frames.py) and to the allocator's normalised units via
the rotor geometry and thrust slope at hover. Gains: Table 18's k1, k2, c; the PD part as a
critically damped 10 rad/s (roll, pitch) / 5 rad/s (yaw) loop. Anti-windup: the NHDO's model
uses the torque the motors were given (:meth:`RfblAttitude.applied`), and on an axis saturated
in the last step the super-twisting integral is held (as PX4 mc_rate_control holds its own).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from quadsil.autopilot.flight.control_allocator import (
    RotorGeometry,
    mix_matrix,
)
from quadsil.bridge import frames
from quadsil.control.nhdo import NhdoGains, nhdo_derivative, nhdo_estimate
from quadsil.control.rfbl import RfblGains, rfbl_axis_law
from quadsil.model.paper_model import (
    D_PHI,
    D_PSI,
    D_THETA,
    N_AXES,
    S_PHI,
    S_PHID,
    S_PSI,
    S_PSID,
    S_THETA,
    S_THETAD,
)

ATT_AXES = (D_PHI, D_THETA, D_PSI)
ANGLE_SLOTS = (S_PHI, S_THETA, S_PSI)
RATE_SLOTS = (S_PHID, S_THETAD, S_PSID)
OMEGA_RP, OMEGA_YAW = 10.0, 5.0  # rad/s, inner attitude bandwidth


def default_gains() -> RfblGains:
    g = RfblGains()
    kp = list(g.kp)
    kd = list(g.kd)
    for axis, w in ((D_PHI, OMEGA_RP), (D_THETA, OMEGA_RP), (D_PSI, OMEGA_YAW)):
        kp[axis] = w * w
        kd[axis] = 2.0 * w
    return replace(g, kp=tuple(kp), kd=tuple(kd))


class RfblAttitude:
    """Attitude + rate stage computing normalised FRD torques (see module doc)."""

    def __init__(self, airframe: str, geometry: RotorGeometry | None = None,
                 gains: RfblGains | None = None,
                 observer: NhdoGains | None = None) -> None:  # fmt: skip
        """``geometry``: the CA geometry the allocator mixes with (default: the airframe's own
        rotor positions); the torque scale uses it for the mix and the airframe's rotors for
        the physics."""
        from quadsil.vehicle.flight_vehicle import flight_airframe

        af = flight_airframe(airframe)
        self.inertia = af.inertia_kg_m2
        self.damping = af.angular_damping_n_m_s_rad
        self.gains = (gains or default_gains()).to_array()
        self.obs_gains = (observer or NhdoGains()).to_array()
        # torque (N m, FRD) per unit of normalised command, per axis, around hover
        m = af.motor
        w_h = af.hover_speed_rad_s()
        u_h = m.command_for_speed(w_h)
        du = 1e-3
        w2 = m.reference_speed(min(1.0, u_h + du))
        dthrust_du = m.motor_constant_n_s2_rad2 * (w2 * w2 - w_h * w_h) / du
        pos_frd = [frames.flu_to_frd(r.position_flu_m) for r in af.rotors]
        geom = geometry or RotorGeometry(
            tuple(float(p[0]) for p in pos_frd),
            tuple(float(p[1]) for p in pos_frd),
            tuple(0.05 * int(r.spin) for r in af.rotors),
        )
        mix = mix_matrix(geom)
        # motors = mix @ (roll, pitch, yaw, thrust): its inverse gives the torque of motor commands
        self._unmix = np.linalg.pinv(mix)
        scale = []
        for axis in range(3):
            d_t = mix[:, axis] * dthrust_du  # thrust change per rotor for a unit command
            if axis == 0:
                tau = float(np.sum(-np.array([p[1] for p in pos_frd]) * d_t))
            elif axis == 1:
                tau = float(np.sum(np.array([p[0] for p in pos_frd]) * d_t))
            else:
                spins = np.array([int(r.spin) for r in af.rotors], dtype=float)
                tau = float(np.sum(spins * m.moment_constant_m * d_t))
            scale.append(tau)
        self.torque_per_unit = tuple(scale)
        self.x = np.zeros(12)
        self.cs = np.zeros(N_AXES)
        self.csdot = np.zeros(N_AXES)
        self.ob = np.zeros(2 * N_AXES)
        self.obdot = np.zeros(2 * N_AXES)
        self.dhat = np.zeros(N_AXES)
        self.acc_model = np.zeros(N_AXES)
        self._tau_flu = (0.0, 0.0, 0.0)  # torque applied in the last step (N m, FLU)
        self._request_frd = (0.0, 0.0, 0.0)  # normalised torque asked for in the last step
        self._saturated = [False, False, False]  # per attitude axis, in the last step
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load) the numba kernels now: the first call takes seconds (more on a
        loaded machine or with a cold cache), which in the first control step stalled the
        lockstep so long that the offboard node declared the autopilot lost."""

        class _Level:
            q = (1.0, 0.0, 0.0, 0.0)
            rate_frd = (0.0, 0.0, 0.0)

        self.torque(_Level, (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.004, False)
        self.applied((0.5, 0.5, 0.5, 0.5))
        self.reset()
        self.x[:] = 0.0

    def reset(self) -> None:
        self.cs[:] = 0.0
        self.ob[:] = 0.0
        self.dhat[:] = 0.0
        self._tau_flu = (0.0, 0.0, 0.0)
        self._request_frd = (0.0, 0.0, 0.0)
        self._saturated = [False, False, False]

    def _set_applied(self, norm_frd) -> None:
        s = self.torque_per_unit
        t_frd = np.array([float(norm_frd[k]) * s[k] for k in range(3)])
        self._tau_flu = tuple(float(v) for v in frames.frd_to_flu(t_frd))

    def applied(self, motors) -> None:
        """The allocator's motor commands for the torque of the last :meth:`torque` call:
        the NHDO's next model acceleration uses the torque they give, and an axis whose torque
        fell short is marked saturated (its super-twisting integral is held next step)."""
        u = np.asarray(motors, dtype=float)
        if u.shape != (self._unmix.shape[1],) or not np.all(np.isfinite(u)):
            return
        got = self._unmix @ u
        norm = [float(got[k]) for k in range(3)]
        req = self._request_frd
        self._saturated = [abs(norm[k] - req[k]) > 1e-3 for k in range(3)]
        self._set_applied(norm)

    def torque(self, est, q_sp_ned_frd, rate_sp_frd, dt: float, landed: bool):
        """Normalised FRD torques for the allocator."""
        q_enu = frames.quat_ned_frd_to_enu_flu(np.asarray(est.q))
        phi, theta, psi = frames.euler_zyx_from_quat(q_enu)
        qd_enu = frames.quat_ned_frd_to_enu_flu(np.asarray(q_sp_ned_frd))
        phi_d, theta_d, psi_d = frames.euler_zyx_from_quat(qd_enu)
        p, q, r = frames.frd_to_flu(np.asarray(est.rate_frd))
        ct = max(0.2, math.cos(theta))
        sp, cp = math.sin(phi), math.cos(phi)
        phid = p + (sp * q + cp * r) * math.tan(theta)
        thetad = cp * q - sp * r
        psid = (sp * q + cp * r) / ct
        x = self.x
        x[S_PHI], x[S_THETA], x[S_PSI] = phi, theta, psi
        x[S_PHID], x[S_THETAD], x[S_PSID] = phid, thetad, psid
        ix, iy, iz = self.inertia
        xp, xt, xs = self.damping
        f = (
            (iy - iz) / ix * thetad * psid - xp / ix * phid,
            (iz - ix) / iy * phid * psid - xt / iy * thetad,
            (ix - iy) / iz * phid * thetad - xs / iz * psid,
        )
        # NHDO: model acceleration with the torque applied in the last step
        am = self.acc_model
        tau = self._tau_flu
        am[D_PHI] = f[0] + tau[0] / ix
        am[D_THETA] = f[1] + tau[1] / iy
        am[D_PSI] = f[2] + tau[2] / iz
        if landed:
            self.reset()
        else:
            nhdo_derivative(x, self.ob, am, self.obs_gains, self.obdot)
            self.ob += self.obdot * dt
            nhdo_estimate(x, self.ob, self.obs_gains, self.dhat)
        errs = (phi - phi_d, theta - theta_d, frames.wrap_pi(psi - psi_d))
        rates = (phid, thetad, psid)
        out = []
        for k, axis in enumerate(ATT_AXES):
            v = rfbl_axis_law(axis, errs[k], rates[k], 0.0, self.gains, self.cs, self.csdot)
            out.append(v - self.dhat[axis])
        if not landed:
            for k, axis in enumerate(ATT_AXES):
                if not self._saturated[k]:  # anti-windup: hold on a saturated axis
                    self.cs[axis] += self.csdot[axis] * dt
        tau_flu = (ix * (out[0] - f[0]), iy * (out[1] - f[1]), iz * (out[2] - f[2]))
        t_frd = frames.flu_to_frd(np.asarray(tau_flu))
        s = self.torque_per_unit
        demand = [float(t_frd[k]) / s[k] for k in range(3)]
        cmd = tuple(max(-1.0, min(1.0, v)) if math.isfinite(v) else 0.0 for v in demand)
        self._request_frd = cmd
        # until the allocator reports (applied), the model assumes the clamped torque
        self._saturated = [cmd[k] != demand[k] for k in range(3)]
        self._set_applied(cmd)
        return cmd
