"""The physical lower bound on the x/y IAE of the step missions (multi-step and square).

No controller on the physical model (eq. 1) with the tilt limited to ``tilt_max`` and
altitude held beats a point mass whose horizontal acceleration is bounded by
``g tan(tilt_max)``, with the true drag (Table 17) and the paper's disturbance. Minimising
IAE over the mission is then a linear program on a time grid: input held per interval,
drag and harmonic disturbance integrated exactly, |e| by epigraph variables, the disc
|a| <= a_max relaxed to a circumscribed polygon. The mass has no preview of the reference:
it is at rest on the previous target at every switch (``at_rest_before_steps``).

Two formulations: ``per_axis`` (the whole budget on one axis) and ``joint`` (x and y share
one tilt budget, as on the vehicle: the bound for a real vehicle). :func:`climb_bound`
solves the first multi-step segment, which also climbs, in 3-D. The values are cached in
quadsil/data/lower_bounds.json by ``python -m quadsil.analysis.lower_bound --write``; the
derivation and the figures are in docs/paper-reading.md.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse as sp

from quadsil.missions.references import Reference
from quadsil.model.reference_layout import (
    DURATION_S,
    R_X,
    R_Y,
    R_Z,
    Mission,
)
from quadsil.vehicle.airframes.mambo import MAMBO

log = logging.getLogger(__name__)

#: Missions whose x/y references are steps.
STEP_MISSIONS = (Mission.STEP, Mission.SQUARE)
#: Where the cached results live (package data).
CACHE_NAME = "lower_bounds.json"


@dataclass(frozen=True)
class BoundProblem:
    """Everything the bound depends on (SI units)."""

    tilt_max_rad: float = math.radians(60.0)
    gravity_m_s2: float = MAMBO.gravity_m_s2
    drag_x_1_s: float = MAMBO.xi_x_n_s_m / MAMBO.mass_kg  # xi_x / m
    drag_y_1_s: float = MAMBO.xi_y_n_s_m / MAMBO.mass_kg
    drag_z_1_s: float = MAMBO.xi_z_n_s_m / MAMBO.mass_kg
    #: Thrust limit of the 3-D problem (:func:`climb_bound`), in multiples of hover.
    thrust_max_hover: float = 4.0
    dist_amp_m_s2: float = 0.1  # the paper's d = 0.1 sin(2t) on x and y
    dist_freq_rad_s: float = 2.0
    dt_s: float = 1e-2
    polygon_sides: int = 64
    #: No preview of the reference: at rest on the previous target at every switch.
    at_rest_before_steps: bool = True

    @property
    def a_max_m_s2(self) -> float:
        """Horizontal acceleration of a vehicle that holds altitude at the tilt limit."""
        return self.gravity_m_s2 * math.tan(self.tilt_max_rad)


def _discretise(drag: float, amp: float, w: float, h: float) -> tuple[np.ndarray, ...]:
    """Exact one-step map of [q, qdot] for a held input a and d = amp sin(w t).

    Returns (Phi (2x2), Gamma (2,), Dsin (2,), Dcos (2,)) with
    s_{k+1} = Phi s_k + Gamma a_k + Dsin sin(w t_k) + Dcos cos(w t_k).
    """
    # augmented state [q, qdot, sin wt, cos wt, a]
    m = np.zeros((5, 5))
    m[0, 1] = 1.0
    m[1, 1] = -drag
    m[1, 2] = amp
    m[1, 4] = 1.0
    m[2, 3] = w
    m[3, 2] = -w
    e = scipy.linalg.expm(m * h)
    return e[:2, :2], e[:2, 4], e[:2, 2], e[:2, 3]


def _references(mission: Mission, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ref = Reference(mission)
    r = np.array([ref.vector(tk) for tk in t])
    return r[:, R_X], r[:, R_Y]


def solve(mission: Mission, axes: tuple[str, ...], weights: tuple[float, ...],
          problem: BoundProblem = BoundProblem(), t_end_s: float | None = None) -> dict:
    """Minimise sum_j weights[j] IAE_{axes[j]} for the point mass; returns the IAE per axis.

    With one axis, |a| <= a_max is a bound on that axis' input; with x and y, the inputs
    share the circumscribed polygon of the disc |a| <= a_max. With ("x", "y", "z") the
    vertical axis is free too (:func:`climb_bound`): a_z is the net vertical acceleration,
    the thrust acceleration f = (a_x, a_y, a_z + g) lies in the tilt cone
    |f_xy| <= tan(tilt_max) f_z and in the ball |f| <= thrust_max_hover g (both replaced by
    circumscribing planes), and f_z >= 0. Over [0, t_end_s] (default: the mission).
    """
    duration = DURATION_S[mission] if t_end_s is None else t_end_s
    n = int(round(duration / problem.dt_s))
    h = duration / n
    t = np.arange(n + 1) * h
    rx, ry = _references(mission, t)
    rz = np.array([Reference(mission).vector(tk)[R_Z] for tk in t])
    refs = {"x": rx, "y": ry, "z": rz}
    drags = {"x": problem.drag_x_1_s, "y": problem.drag_y_1_s, "z": problem.drag_z_1_s}
    n_ax = len(axes)
    # The reference switches just after a listed time, so over the interval (t_k, t_{k+1}]
    # it holds r(t_k^+) = r(t_{k+1}): the trapezoid of interval k pairs
    # |q_k - r(t_{k+1})| with |q_{k+1} - r(t_{k+1})|. Epigraph variables: eL_k >= |q_k -
    # r_{k+1}| (k = 0..n-1) and eR_k >= |q_k - r_k| (k = 1..n), each weighted h/2.
    # variables per axis: q (n+1), v (n+1), a (n), eL (n), eR (n)
    nq = n + 1
    block = 2 * nq + 3 * n
    n_var = n_ax * block

    def idx(j: int, name: str) -> int:
        offsets = {"q": 0, "v": nq, "a": 2 * nq, "eL": 2 * nq + n, "eR": 2 * nq + 2 * n}
        return j * block + offsets[name]

    c = np.zeros(n_var)
    bounds = [(None, None)] * n_var
    eq_rows, eq_cols, eq_vals, b_eq = [], [], [], []
    ub_rows, ub_cols, ub_vals, b_ub = [], [], [], []
    row_eq = 0
    row_ub = 0
    ks = np.arange(n)
    for j, axis in enumerate(axes):
        phi, gam, dsin, dcos = _discretise(
            drags[axis], problem.dist_amp_m_s2, problem.dist_freq_rad_s, h
        )
        forcing = np.outer(np.sin(problem.dist_freq_rad_s * t[:-1]), dsin) + np.outer(
            np.cos(problem.dist_freq_rad_s * t[:-1]), dcos
        )
        q0, v0, a0 = idx(j, "q"), idx(j, "v"), idx(j, "a")
        el0, er0 = idx(j, "eL"), idx(j, "eR")
        # initial state: at rest at the origin
        for col in (q0, v0):
            eq_rows.append(row_eq)
            eq_cols.append(col)
            eq_vals.append(1.0)
            b_eq.append(0.0)
            row_eq += 1
        # no preview: at rest on the previous target just before each switch
        if problem.at_rest_before_steps:
            for k in np.flatnonzero(np.diff(refs[axis]) != 0.0):
                for col, value in ((q0 + k, refs[axis][k]), (v0 + k, 0.0)):
                    eq_rows.append(row_eq)
                    eq_cols.append(col)
                    eq_vals.append(1.0)
                    b_eq.append(value)
                    row_eq += 1
        # s_{k+1} - Phi s_k - Gamma a_k = forcing_k, for both rows of s
        for r_i, col_next in enumerate((q0, v0)):
            rows = row_eq + ks
            eq_rows += [rows, rows, rows, rows]
            eq_cols += [col_next + ks + 1, q0 + ks, v0 + ks, a0 + ks]
            eq_vals += [np.ones(n), np.full(n, -phi[r_i, 0]), np.full(n, -phi[r_i, 1]),
                        np.full(n, -gam[r_i])]
            b_eq.append(forcing[:, r_i])
            row_eq += n
        # eL_k >= +-(q_k - r_{k+1}), eR_k >= +-(q_{k+1} - r_{k+1})
        r_next = refs[axis][1:]
        for e_col, q_col in ((el0, q0), (er0, q0 + 1)):
            for sgn in (1.0, -1.0):
                rows = row_ub + ks
                ub_rows += [rows, rows]
                ub_cols += [q_col + ks, e_col + ks]
                ub_vals += [np.full(n, sgn), np.full(n, -1.0)]
                b_ub.append(sgn * r_next)
                row_ub += n
            c[e_col : e_col + n] = weights[j] * 0.5 * h
        if n_ax == 1:
            for k in range(n):
                bounds[a0 + k] = (-problem.a_max_m_s2, problem.a_max_m_s2)
    if n_ax == 3:
        _add_thrust_cone(problem, n, idx(0, "a"), idx(1, "a"), idx(2, "a"), bounds,
                         (ub_rows, ub_cols, ub_vals, b_ub), row_ub)
        row_ub += n * problem.polygon_sides * (1 + _BALL_ELEVATIONS)
    if n_ax >= 2:
        # circumscribed polygon: a . u_i <= a_max for N unit directions u_i
        ax0, ay0 = idx(0, "a"), idx(1, "a")
        for i in range(problem.polygon_sides):
            ang = 2.0 * math.pi * i / problem.polygon_sides
            rows = row_ub + ks
            ub_rows += [rows, rows]
            ub_cols += [ax0 + ks, ay0 + ks]
            ub_vals += [np.full(n, math.cos(ang)), np.full(n, math.sin(ang))]
            b_ub.append(np.full(n, problem.a_max_m_s2))
            row_ub += n
        for k in range(n):
            bounds[ax0 + k] = (-problem.a_max_m_s2, problem.a_max_m_s2)
            bounds[ay0 + k] = (-problem.a_max_m_s2, problem.a_max_m_s2)

    def _cat(parts: list) -> np.ndarray:
        return np.concatenate([np.atleast_1d(np.asarray(p, dtype=float)) for p in parts])

    a_eq = sp.csr_matrix(
        (_cat(eq_vals), (_cat(eq_rows).astype(int), _cat(eq_cols).astype(int))),
        shape=(row_eq, n_var),
    )
    a_ub = sp.csr_matrix(
        (_cat(ub_vals), (_cat(ub_rows).astype(int), _cat(ub_cols).astype(int))),
        shape=(row_ub, n_var),
    )
    start = time.perf_counter()
    res = scipy.optimize.linprog(
        c, A_ub=a_ub, b_ub=_cat(b_ub), A_eq=a_eq, b_eq=_cat(b_eq), bounds=bounds,
        method="highs",
    )
    wall = time.perf_counter() - start
    if res.status != 0:
        raise RuntimeError(f"lower-bound LP failed for {mission.name.lower()}: {res.message}")
    out = {"wall_s": wall, "dt_s": h}
    for j, axis in enumerate(axes):
        q = res.x[idx(j, "q") : idx(j, "q") + nq]
        r_next = refs[axis][1:]
        out[axis] = float(0.5 * h * np.sum(np.abs(q[:-1] - r_next) + np.abs(q[1:] - r_next)))
        out[f"a_{axis}"] = res.x[idx(j, "a") : idx(j, "a") + n]
    log.info("lower bound %s %s: %s (%.2f s)", mission.name.lower(), axes,
             {a: out[a] for a in axes}, wall)
    return out


_BALL_ELEVATIONS = 6


def _add_thrust_cone(problem: BoundProblem, n: int, ax0: int, ay0: int, az0: int,
                     bounds: list, ub: tuple, row0: int) -> None:
    """Rows of the tilt cone and the thrust ball (circumscribing planes) for n inputs."""
    rows_l, cols_l, vals_l, b_l = ub
    g = problem.gravity_m_s2
    f_max = problem.thrust_max_hover * g
    tan_t = math.tan(problem.tilt_max_rad)
    ks = np.arange(n)
    row = row0
    # cone: u . a_xy - tan(t) a_z <= tan(t) g
    planes = [(math.cos(a), math.sin(a), -tan_t, tan_t * g)
              for a in 2.0 * math.pi * np.arange(problem.polygon_sides) / problem.polygon_sides]
    # ball, upper hemisphere (f_z >= 0): n . (a_xy, a_z + g) <= f_max
    for j in range(_BALL_ELEVATIONS):
        el = 0.5 * math.pi * (j + 0.5) / _BALL_ELEVATIONS
        for i in range(problem.polygon_sides):
            az = 2.0 * math.pi * i / problem.polygon_sides
            nx, ny, nz = math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)
            planes.append((nx, ny, nz, f_max - nz * g))
    for px, py, pz, rhs in planes:
        rows = row + ks
        rows_l += [rows, rows, rows]
        cols_l += [ax0 + ks, ay0 + ks, az0 + ks]
        vals_l += [np.full(n, px), np.full(n, py), np.full(n, pz)]
        b_l.append(np.full(n, rhs))
        row += n
    for k in range(n):
        bounds[az0 + k] = (-g, f_max - g)


def climb_bound(mission: Mission = Mission.STEP, problem: BoundProblem = BoundProblem()) -> dict:
    """Joint x + y + z bound of the first segment of a mission whose z^d is reached from the
    ground at t = 0 while x and y move (multi-step: [0, 5] s), with the thrust limited to
    ``thrust_max_hover`` and the horizontal thrust acceleration to g tan(tilt_max) (the
    tuned controller's own limits). Altitude is not held here: braking the climb with
    thrust >= 0 takes horizontal authority away, which the altitude-holding bound ignores.
    """
    t_end = 5.0 if mission == Mission.STEP else 2.5
    res = solve(mission, ("x", "y", "z"), (1.0, 1.0, 1.0), problem, t_end_s=t_end)
    return {"t_end_s": t_end, "x": res["x"], "y": res["y"], "z": res["z"],
            "sum": res["x"] + res["y"] + res["z"]}


def compute_step_lower_bounds(mission: Mission, problem: BoundProblem = BoundProblem()) -> dict:
    """Per-axis and joint bounds for one step mission (solves three LPs)."""
    if mission not in STEP_MISSIONS:
        raise ValueError(f"the lower bound is for the step missions, not {mission.name.lower()}")
    per_x = solve(mission, ("x",), (1.0,), problem)
    per_y = solve(mission, ("y",), (1.0,), problem)
    joint = solve(mission, ("x", "y"), (1.0, 1.0), problem)
    return {
        "per_axis": {"x": per_x["x"], "y": per_y["y"]},
        "joint": {"x": joint["x"], "y": joint["y"], "sum": joint["x"] + joint["y"]},
        "tilt_max_deg": math.degrees(problem.tilt_max_rad),
        "a_max_m_s2": problem.a_max_m_s2,
        "dt_s": problem.dt_s,
        "polygon_sides": problem.polygon_sides,
    }


def step_lower_bounds(mission: Mission) -> dict:
    """The cached bounds of :func:`compute_step_lower_bounds` for the default problem.

    ``{"per_axis": {"x", "y"}, "joint": {"x", "y", "sum"}, ...}``; computed (a few seconds)
    when the cache has no entry for the mission.
    """
    name = mission.name.lower()
    try:
        text = resources.files("quadsil").joinpath("data", CACHE_NAME).read_text()
        cached = json.loads(text)
        if name in cached:
            return cached[name]
    except (FileNotFoundError, json.JSONDecodeError):
        log.warning("no cached lower bounds, computing them")
    return compute_step_lower_bounds(mission)


def _strip(result: dict) -> dict:
    return {k: v for k, v in result.items() if not k.startswith("a_")}


def main(argv: list[str] | None = None) -> int:
    """``python -m quadsil.analysis.lower_bound [--write]``: print (and cache) the bounds."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--write", action="store_true",
                        help=f"write quadsil/data/{CACHE_NAME} (package data)")
    args = parser.parse_args(argv)
    results = {m.name.lower(): compute_step_lower_bounds(m) for m in STEP_MISSIONS}
    text = json.dumps(results, indent=1, sort_keys=True) + "\n"
    print(text, end="")  # noqa: T201  (command entry point)
    if args.write:
        path = Path(str(resources.files("quadsil").joinpath("data", CACHE_NAME)))
        tmp = path.with_suffix(".tmp")
        tmp.write_text(text)
        tmp.replace(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
