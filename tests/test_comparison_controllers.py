"""The comparison controllers (ISMC, TSC, the [20] baseline FTSTC) and the FTDO.

Offline runs on the paper's model (control/ismc.py, tsc.py, ftstc.py, ftdo.py): every
controller flies every mission on both model readings without diverging; the ISMC z cells
and TSC x/y cells reproduce the published Tables 1-16; the FTDO converges on the paper's
disturbance. A run takes about 0.1 s once the kernel is compiled (about 20 s, once).
"""

from __future__ import annotations

import json
import math
from importlib import resources

import numpy as np
import pytest

from quadsil.control.comparison import default_gains, ftdo_gains_array
from quadsil.control.ftdo import FtdoGains
from quadsil.control.ftstc import FtstcGains, ftstc_axis_law
from quadsil.control.ismc import ISMC_TABLE19_AS_PRINTED, IsmcGains, ismc_axis_law
from quadsil.control.laws import ControllerKind, ObserverKind
from quadsil.control.options import ControlOptions
from quadsil.control.rfbl import RfblGains, pdfl_gains
from quadsil.control.tsc import TscGains, odd_power, tsc_axis_law
from quadsil.model.paper_model import AXIS_NAMES, S_PSI, S_X, S_Y, S_Z, ModelReading
from quadsil.model.reference_layout import Mission
from quadsil.sim.runner import (
    RunConfig,
    run_offline,
)

INDICES = ("iae", "itae", "ise", "itse", "ts")
COMPARISON = (ControllerKind.ISMC, ControllerKind.TSC, ControllerKind.FTSTC)


def _published() -> dict:
    text = resources.files("quadsil").joinpath("data/paper_tables.json").read_text()
    return json.loads(text)["tables"]


def _run(mission: Mission, kind: ControllerKind, observer: ObserverKind, **kw):
    return run_offline(
        RunConfig(mission=mission, controller=kind, observer=observer, log_every=0, **kw)
    )


def _check_cells(ours: dict, published: dict, tolerance: float, indices=INDICES) -> list[str]:
    bad = []
    for index in indices:
        want = published.get(index)
        if want is None:
            continue
        got = ours[index]
        if got is None or not math.isfinite(got) or abs(got / want - 1.0) > tolerance:
            bad.append(f"{index}: ours {got} vs published {want}")
    return bad


@pytest.mark.parametrize("reading", [ModelReading.PAPER, ModelReading.PHYSICAL])
@pytest.mark.parametrize("kind", COMPARISON, ids=lambda k: k.name.lower())
def test_tracks_every_mission_without_diverging(kind, reading):
    options = ControlOptions(feedforward=reading == ModelReading.PHYSICAL)
    observers = (
        (ObserverKind.NONE, ObserverKind.FTDO)
        if kind == ControllerKind.FTSTC
        else (ObserverKind.NONE, ObserverKind.NHDO)
    )
    for observer in observers:
        for mission in Mission:
            r = _run(mission, kind, observer, reading=reading, options=options)
            label = f"{kind.name} {observer.name} {mission.name} {reading.name}"
            assert r.status == "completed", label
            for axis, cells in r.axes.items():
                # bounded tracking: no error beyond the largest reference step (3 m) or the
                # spiral's ramp lag; the published ISMC spiral z lags by about 1.3 m
                assert math.isfinite(cells["max"]) and cells["max"] < 3.5, (label, axis, cells)
                assert cells["rms"] < 1.5, (label, axis, cells)


@pytest.mark.parametrize("mission", [Mission.STEP, Mission.CIRCLE, Mission.EIGHT, Mission.SQUARE])
def test_ismc_z_reproduces_tables_3_7_10_13(mission):
    published = _published()["ismc"][mission.name.lower()]["z"]
    r = _run(mission, ControllerKind.ISMC, ObserverKind.NHDO)
    assert _check_cells(r.axes["z"], published, 0.02) == []


@pytest.mark.parametrize("mission", list(Mission), ids=lambda m: m.name.lower())
def test_ismc_xy_reproduces_tables_with_k_xy_4(mission):
    tables = _published()["ismc"][mission.name.lower()]
    r = _run(mission, ControllerKind.ISMC, ObserverKind.NHDO)
    bad = {ax: _check_cells(r.axes[ax], tables[ax], 0.03) for ax in ("x", "y")}
    assert bad == {"x": [], "y": []}


def test_ismc_table19_as_printed_does_not_reproduce_xy():
    published = _published()["ismc"]["step"]["x"]
    r = _run(Mission.STEP, ControllerKind.ISMC, ObserverKind.NHDO, gains=ISMC_TABLE19_AS_PRINTED)
    assert r.axes["x"]["iae"] > 1.3 * published["iae"]


@pytest.mark.parametrize("mission", list(Mission), ids=lambda m: m.name.lower())
def test_tsc_xy_reproduces_tables(mission):
    tables = _published()["tsc"][mission.name.lower()]
    r = _run(mission, ControllerKind.TSC, ObserverKind.NHDO)
    bad = {ax: _check_cells(r.axes[ax], tables[ax], 0.10) for ax in ("x", "y")}
    assert bad == {"x": [], "y": []}


@pytest.mark.parametrize("mission", list(Mission), ids=lambda m: m.name.lower())
def test_ftstc_ftdo_reproduces_the_rows_of_reference_20(mission):
    tables = _published()["ftstc"][mission.name.lower()]
    r = _run(mission, ControllerKind.FTSTC, ObserverKind.FTDO)
    # Table 3's z row does not settle (ts N/A) and cannot be reproduced (see ftstc.py)
    axes = [ax for ax in tables if not (mission == Mission.STEP and ax == "z")]
    bad = {ax: _check_cells(r.axes[ax], tables[ax], 0.15) for ax in axes}
    assert bad == {ax: [] for ax in axes}


def test_ftdo_converges_on_the_paper_disturbance():
    r = run_offline(
        RunConfig(
            mission=Mission.CIRCLE, controller=ControllerKind.FTSTC, observer=ObserverKind.FTDO,
            log_every=10,
        )
    )
    assert r.status == "completed"
    late = r.t > 0.5
    err = np.abs(r.d_hat[late] - r.d[late]).max(axis=0)
    # finite-time: within 2 % of the 0.1 amplitude by about 0.07 s, exact (to the 1 ms RK4
    # step's chattering, about 1e-6) afterwards
    assert np.all(err < 1e-3), dict(zip(AXIS_NAMES, err))
    early = np.abs(r.d_hat[r.t < 0.05] - r.d[r.t < 0.05]).max()
    assert early > 0.0  # it starts from zero, so it did have to converge


def _deviation_from_undisturbed(observer: ObserverKind, spec: str) -> np.ndarray:
    """Largest |position/yaw change| a disturbance causes after 2 s (FTSTC, circle)."""
    kw = {"mission": Mission.CIRCLE, "controller": ControllerKind.FTSTC, "observer": observer,
          "log_every": 10}
    hit = run_offline(RunConfig(disturbance=spec, **kw))
    calm = run_offline(RunConfig(disturbance="none", **kw))
    cols = [S_X, S_Y, S_Z, S_PSI]
    return np.abs(hit.y[:, cols] - calm.y[:, cols])[hit.t > 2.0].max(axis=0)


def test_ftdo_rejects_a_larger_disturbance():
    # amplitude 1 m/s^2 (10x the paper's) at 1 rad/s: |dddot| = 1 is within L = 2
    spec = "all=harmonic:1.0:1"
    with_ftdo = _deviation_from_undisturbed(ObserverKind.FTDO, spec)
    without = _deviation_from_undisturbed(ObserverKind.NONE, spec)
    assert np.all(with_ftdo < 0.01), with_ftdo
    assert without[0] > 0.05 and without[1] > 0.05, without  # x, y need the observer


def test_default_gains_are_the_tables():
    assert default_gains(ControllerKind.ISMC) == IsmcGains()
    ismc = IsmcGains()
    assert ismc.c1[1] == 8.0 and ismc.c2[1] == 3.0 and ismc.c2[3] == 1.0
    assert ismc.k == (2.0, 4.0, 4.0, 2.0, 4.0, 4.0)  # k_px = k_py = 4 reproduces x/y
    tsc = default_gains(ControllerKind.TSC)
    assert tsc == TscGains() and tsc.w2[0] == 5.0 and tsc.t == (1000.0,) * 6
    assert isinstance(default_gains(ControllerKind.FTSTC), FtstcGains)
    assert default_gains(ControllerKind.RFBL) == RfblGains()
    assert default_gains(ControllerKind.PDFL) == pdfl_gains()
    assert ftdo_gains_array(18).shape == (18,)
    with pytest.raises(ValueError):
        FtdoGains().to_array(5)
    with pytest.raises(ValueError):
        TscGains(p1=(3.0,) * 6).to_array()  # p/q = 1 violates 1 < p/q < 2
    with pytest.raises(ValueError):
        IsmcGains(k=(1.0,)).to_array()


def test_odd_power_is_the_real_odd_root():
    assert odd_power(-8.0, 1.0 / 3.0) == pytest.approx(-2.0)
    assert odd_power(-1.0, 5.0 / 3.0) == pytest.approx(-1.0)
    assert odd_power(0.0, 2.0 / 3.0) == 0.0


def _law_samples(seed: int, n: int = 200):
    """Random (axis, e, edot, acc_ref, I1, I2) samples, both signs of every integral."""
    rng = np.random.default_rng(seed)
    for _ in range(n):
        axis = int(rng.integers(0, 6))
        e, edot, acc_ref, i1, i2 = rng.uniform(-2.0, 2.0, 5)
        yield axis, e, edot, acc_ref, i1, i2


def _call(law, gains: np.ndarray, axis, e, edot, acc_ref, i1, i2):
    cs = np.zeros(24)
    cs[3 * axis], cs[3 * axis + 1] = i1, i2
    csdot = np.zeros(24)
    v = law(axis, e, edot, acc_ref, gains, cs, csdot)
    return v, csdot


def test_ismc_law_imposes_the_reaching_law_of_eq_32():
    g = IsmcGains()
    packed = g.to_array()
    for axis, e, edot, acc_ref, i1, i2 in _law_samples(1):
        v, csdot = _call(ismc_axis_law, packed, axis, e, edot, acc_ref, i1, i2)
        c1, c2, k = g.c1[axis], g.c2[axis], g.k[axis]
        s = c1 * e + edot + c2 * i1 + i2
        eddot = v - acc_ref  # the feedback-linearised axis: qddot = v
        sdot = c1 * edot + eddot + c2 * e + edot  # eq. (31)
        assert sdot == pytest.approx(-k * math.sqrt(abs(s)) * np.sign(s), abs=1e-9)
        assert (csdot[3 * axis], csdot[3 * axis + 1]) == (e, edot)


def test_tsc_law_imposes_eq_42():
    g = TscGains()
    packed = g.to_array()
    r = 5.0 / 3.0
    for axis, e, edot, acc_ref, i1, i2 in _law_samples(2):
        v, csdot = _call(tsc_axis_law, packed, axis, e, edot, acc_ref, i1, i2)
        w1, w2, t = g.w1[axis], g.w2[axis], g.t[axis]
        zeta = e + w1 * odd_power(i1, r) + edot + w2 * odd_power(i2, r)  # eq. (39)
        eddot = v - acc_ref
        zetadot = (edot + w1 * r * e * abs(i1) ** (r - 1.0) + eddot
                   + w2 * r * edot * abs(i2) ** (r - 1.0))  # eq. (40), e1dot = e2
        assert t * zetadot + zeta == pytest.approx(0.0, abs=1e-6 * (1.0 + abs(zeta)))
    # finite at the start, where both integrals are zero
    v, _ = _call(tsc_axis_law, packed, 0, -1.0, 0.0, 0.0, 0.0, 0.0)
    assert math.isfinite(v)


def test_ftstc_law_makes_s_follow_the_super_twisting_term():
    g = FtstcGains(gamma=(0.657, 1.0, 1.2, 1.5, 5.0 / 3.0, 1.9))
    packed = g.to_array()
    for axis, e, edot, acc_ref, i1, _ in _law_samples(3):
        v, csdot = _call(ftstc_axis_law, packed, axis, e, edot, acc_ref, i1, 0.0)
        beta, gamma, k1, k2 = g.beta[axis], g.gamma[axis], g.k1[axis], g.k2[axis]
        s = e + math.copysign(abs(edot) ** gamma, edot) / beta
        eddot = v - acc_ref
        sdot = edot + gamma / beta * abs(edot) ** (gamma - 1.0) * eddot
        st = -k1 * math.sqrt(abs(s)) * np.sign(s) - k2 * i1
        assert sdot == pytest.approx(gamma / beta * abs(edot) ** (gamma - 1.0) * st, abs=1e-9)
        assert csdot[3 * axis] == np.sign(s)

