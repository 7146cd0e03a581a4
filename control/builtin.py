"""The paper's five controllers through the controller interface (control/plugin.py).

:class:`PaperController` is a :class:`~quadsil.control.plugin.ContinuousController` whose
state is the law's and the observer's (``z = [controller state, observer state]``) and whose
derivative is control/discrete.py's evaluation (the cascade of eqs. 11, 22 and 3, the
observer of eqs. 24-25). So the interface flies exactly the numbers the built-in paths fly:
``quadsil sim`` integrates ``z`` by RK4 with the plant as the compiled kernel does, and
``update`` is :class:`~quadsil.control.discrete.DiscreteController`'s sample-and-Euler step.
Its commands carry the law's Fx, Fy (eq. 22) as ``virtual_inputs``: the paper reading flies
those, which the tilt-clipped attitude does not reproduce when the clip acts.
Reachable as ``quadsil.control.builtin:Rfbl`` (``Pdfl``, ``Ismc``, ``Tsc``, ``Ftstc``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import ClassVar

import numpy as np

from quadsil.control.comparison import default_gains
from quadsil.control.discrete import FLIGHT_ESTIMATED_AXES, DiscreteController
from quadsil.control.laws import (
    N_CONTROLLER_STATES,
    N_OBSERVER_STATES,
    ControllerKind,
    ObserverKind,
)
from quadsil.control.nhdo import NhdoGains
from quadsil.control.options import ControlOptions
from quadsil.control.plugin import (
    Command,
    ContinuousController,
    Reference,
    State,
    VehicleModel,
)
from quadsil.model.paper_model import U_FX, U_FY, U_FZ, U_TPHI, U_TPSI, U_TTHETA
from quadsil.model.reference_layout import R_YAW

OBSERVER_CHOICES = ("auto", "nhdo", "ftdo", "none")


@dataclass(frozen=True)
class PaperLawParams:
    """``observer``: auto (the paper's pairing: FTDO for ftstc, else NHDO), nhdo, ftdo or
    none; ``feedforward``: feed the reference's velocity and acceleration forward."""

    observer: str = "auto"
    feedforward: bool = False


def paired_observer(kind: ControllerKind) -> ObserverKind:
    """The observer each controller is patched with in the paper: the NHDO, except the
    baseline of reference [20], which brings its own finite-time observer."""
    return ObserverKind.FTDO if kind == ControllerKind.FTSTC else ObserverKind.NHDO


def observer_gains_for(observer: ObserverKind, nhdo: NhdoGains | None = None) -> np.ndarray:
    """Packed observer gains: the NHDO's (``nhdo`` or its defaults), the FTDO defaults."""
    from quadsil.control.comparison import ftdo_gains_array

    if observer == ObserverKind.FTDO:
        return ftdo_gains_array(N_OBSERVER_STATES)
    return (nhdo or NhdoGains()).to_array()


class PaperController(ContinuousController):
    """One of the paper's laws with its observer (module doc). ``gains`` (None: the paper's
    table), ``options`` and ``observer_gains`` as control/discrete.py takes them; the vehicle
    given to :meth:`reset` sets the model parameters, thrust and tilt limits, reading and the
    observed axes (all six when torques are flown, else z, x, y)."""

    kind: ClassVar[ControllerKind] = ControllerKind.RFBL
    Params: ClassVar[type] = PaperLawParams

    def __init__(self, params: PaperLawParams | None = None, *, gains: object | None = None,
                 options: ControlOptions | None = None,
                 observer_gains: np.ndarray | None = None) -> None:
        super().__init__(params)
        p = self.params
        if p.observer not in OBSERVER_CHOICES:
            raise ValueError(f"observer must be one of {', '.join(OBSERVER_CHOICES)}, "
                             f"got {p.observer!r}")
        self.observer = (paired_observer(self.kind) if p.observer == "auto"
                         else ObserverKind[p.observer.upper()])  # fmt: skip
        self.gains = gains if gains is not None else default_gains(self.kind)
        base = options or ControlOptions()
        self.options = replace(base, feedforward=base.feedforward or p.feedforward)
        self.observer_gains = (observer_gains if observer_gains is not None
                               else observer_gains_for(self.observer))  # fmt: skip
        self.law: DiscreteController | None = None

    def reset(self, vehicle: VehicleModel) -> None:
        o = self.options
        options = replace(
            o, thrust_min_n=max(o.thrust_min_n, vehicle.thrust_min_n),
            thrust_max_n=min(o.thrust_max_n, vehicle.thrust_max_n),
            tilt_max_rad=min(o.tilt_max_rad, vehicle.tilt_max_rad),
        )  # fmt: skip
        axes = None if vehicle.flies_torques else FLIGHT_ESTIMATED_AXES
        self.law = DiscreteController(self.kind, self.gains, options, self.observer,
                                      self.observer_gains, vehicle.airframe.to_array(),
                                      vehicle.reading, axes)  # fmt: skip
        super().reset(vehicle)

    def n_states(self) -> int:
        return N_CONTROLLER_STATES + N_OBSERVER_STATES

    def derivative(self, t_s: float, state: State, ref: Reference,
                   z: np.ndarray) -> tuple[Command, np.ndarray]:
        law = self.law
        law.evaluate(state.x12, ref.r12, z[:N_CONTROLLER_STATES], z[N_CONTROLLER_STATES:])
        u, ang = law.u, law.desired_roll_pitch
        command = Command(float(u[U_FZ]), (float(ang[0]), float(ang[1]), float(ref.r12[R_YAW])),
                          (float(u[U_TPHI]), float(u[U_TTHETA]), float(u[U_TPSI])),
                          (float(u[U_FX]), float(u[U_FY])))
        return command, np.concatenate((law.cs_dot, law.ob_dot))

    def update(self, t_s: float, state: State, ref: Reference) -> Command:
        return self.sample(t_s, state.x12, ref.r12)

    def sample(self, t_s: float, x12: np.ndarray, r12: np.ndarray) -> Command:
        """:meth:`update` on the arrays a State and a Reference are made of: the Euler step
        of ``z`` and the derivative's evaluation in one compiled call
        (control/discrete.py ``euler_and_evaluate``), the numbers ContinuousController's
        ``update`` with :meth:`derivative` gives; a subclass's own ``derivative`` is flown
        through that ``update``."""
        if type(self).derivative is not PaperController.derivative:
            return super().update(t_s, State.from_x12(x12), Reference.from_r12(r12))
        h = self.euler_interval(t_s)
        r = np.ascontiguousarray(r12, dtype=float)
        law = self.law
        law.euler_and_evaluate(h, np.ascontiguousarray(x12, dtype=float), r, self.z,
                               self._zdot)
        u, ang = law.u.tolist(), law.desired_roll_pitch.tolist()
        return Command(u[U_FZ], (ang[0], ang[1], float(r[R_YAW])),
                       (u[U_TPHI], u[U_TTHETA], u[U_TPSI]), (u[U_FX], u[U_FY]))

    def disturbance_estimate(self) -> np.ndarray | None:
        if self.law is None or self.observer == ObserverKind.NONE:
            return None
        return self.law.d_hat.copy()


def _builtin(kind: ControllerKind, doc: str) -> type[PaperController]:
    cls = type(kind.name.capitalize(), (PaperController,),
               {"kind": kind, "name": kind.name.lower(), "__doc__": doc,
                "__module__": __name__})  # fmt: skip
    return cls


Rfbl = _builtin(ControllerKind.RFBL, "RFBL: robust feedback linearisation (eqs. 11-14, 21-23).")
Pdfl = _builtin(ControllerKind.PDFL, "PDFL: feedback linearisation with PD (RFBL, k1 = k2 = 0).")
Ismc = _builtin(ControllerKind.ISMC, "ISMC: integral sliding mode (Table 19).")
Tsc = _builtin(ControllerKind.TSC, "TSC: the paper's super-twisting comparison (Table 20).")
Ftstc = _builtin(ControllerKind.FTSTC, "FTSTC: the baseline of reference [20] with its FTDO.")

BUILTIN_CLASSES: dict[str, type[PaperController]] = {
    c.name: c for c in (Rfbl, Pdfl, Ismc, Tsc, Ftstc)
}
