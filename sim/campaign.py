"""Monte Carlo campaigns: what varies, how it is drawn, and the runs it makes.

A campaign flies one mission with one or more controllers ``n`` times each; run ``j`` draws
from its own stream (depending only on the seed and j), so a campaign is reproducible from
``(seed, spec)`` however it is split or resumed, and every controller meets the same draws.

Vary spec (terms separated by ``,``; each ``FIELD=DIST``): ``dist.amp``, ``dist.freq``
(rad/s), ``dist.phase`` (rad) of the harmonic disturbance on every axis; ``mass`` and
``inertia`` (relative errors of the plant; the controller keeps the nominal model);
``x0`` (m, per axis, z >= 0), ``yaw0`` (rad); measurement-noise std ``noise.pos_m``,
``noise.vel_m_s``, ``noise.att_rad``, ``noise.rate_rad_s`` (sim/offline_kernel.py: the
controller and observer see the noisy state, the plant and indices the true one).
DIST is ``uniform:LOW:HIGH``, ``normal:MEAN:STD`` or ``const:VALUE`` (noise: >= 0).
Example: ``dist.amp=uniform:0.05:0.3,mass=normal:0:0.1``. Fields not given keep the
paper's values (0.1 sin 2t, nominal Mambo, at rest at the origin, no noise).

A campaign's controllers are :class:`CampaignController`s: a built-in kind (flown in chunks by
the batched kernel) or a plug-in named by its spec and ``name=value`` parameters, strings only,
so that a worker process builds the controller itself (control/registry.py).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from quadsil.control.laws import ControllerKind
from quadsil.control.plugin import parameter_fields
from quadsil.control.registry import ControllerLookupError, params_for, parse_params, resolve
from quadsil.model.airframe import PaperParams
from quadsil.model.paper_model import N_STATE, S_PSI, S_X, S_Y, S_Z
from quadsil.model.reference_layout import Mission
from quadsil.sim.offline_kernel import NOISE_GROUPS
from quadsil.sim.runner import RunConfig
from quadsil.vehicle.disturbances import parse_finite

NOISE_FIELDS = tuple(f"noise.{group}" for group in NOISE_GROUPS)
FIELDS = ("dist.amp", "dist.freq", "dist.phase", "mass", "inertia", "x0", "yaw0") + NOISE_FIELDS
DISTRIBUTIONS = ("uniform", "normal", "const")
_DEFAULTS = {"dist.amp": 0.1, "dist.freq": 2.0, "dist.phase": 0.0, "mass": 0.0,
             "inertia": 0.0, "x0": 0.0, "yaw0": 0.0, **{f: 0.0 for f in NOISE_FIELDS}}
#: Stream of a run's noise seed: SeedSequence([seed, run index, _NOISE_STREAM]).
_NOISE_STREAM = 1


class VarySpecError(ValueError):
    """A vary spec that cannot be used; the message names the bad field."""


@dataclass(frozen=True)
class Draw:
    field: str
    distribution: str
    a: float
    b: float = 0.0

    def sample(self, rng: np.random.Generator, size: int | None = None) -> float | np.ndarray:
        if self.distribution == "uniform":
            return rng.uniform(self.a, self.b, size)
        if self.distribution == "normal":
            return rng.normal(self.a, self.b, size)
        return self.a if size is None else np.full(size, self.a)


@dataclass(frozen=True)
class VarySpec:
    text: str
    draws: tuple[Draw, ...]

    def as_dict(self) -> dict:
        return {d.field: f"{d.distribution}:{d.a:g}:{d.b:g}" for d in self.draws}


def _number(text: str, field: str) -> float:
    return parse_finite(text, f"vary field {field!r}", VarySpecError)


def parse_vary_spec(text: str | None) -> VarySpec:
    """Parse a vary spec; VarySpecError naming the first bad field otherwise."""
    draws: list[Draw] = []
    seen: set[str] = set()
    for raw in (text or "").split(","):
        term = raw.strip()
        if not term:
            continue
        field, sep, body = term.partition("=")
        field = field.strip()
        if not sep:
            raise VarySpecError(f"vary term {term!r} lacks FIELD=DIST")
        if field not in FIELDS:
            raise VarySpecError(f"unknown vary field {field!r} (choose from {', '.join(FIELDS)})")
        if field in seen:
            raise VarySpecError(f"vary field {field!r} given twice")
        seen.add(field)
        parts = [p.strip() for p in body.split(":")]
        dist = parts[0]
        if dist not in DISTRIBUTIONS:
            raise VarySpecError(f"vary field {field!r}: unknown distribution {dist!r}")
        args = [_number(p, field) for p in parts[1:]]
        expected = 1 if dist == "const" else 2
        if len(args) != expected:
            raise VarySpecError(f"vary field {field!r}: {dist} needs {expected} number(s)")
        if dist == "uniform" and args[1] < args[0]:
            raise VarySpecError(f"vary field {field!r}: uniform needs LOW <= HIGH")
        if dist == "normal" and args[1] < 0:
            raise VarySpecError(f"vary field {field!r}: normal needs STD >= 0")
        if field in NOISE_FIELDS and (dist == "normal" or args[0] < 0):
            raise VarySpecError(f"vary field {field!r}: a noise std takes uniform with "
                                "LOW >= 0 or const >= 0")
        draws.append(Draw(field, dist, *args))
    return VarySpec(text=text or "", draws=tuple(draws))


def draw_values(spec: VarySpec, seed: int, run_index: int) -> dict[str, float]:
    """The values of run ``run_index`` (its own stream: depends on seed and index only)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, run_index]))
    values = dict(_DEFAULTS)
    values.update({"x0.x": 0.0, "x0.y": 0.0, "x0.z": 0.0})
    for draw in spec.draws:
        if draw.field == "x0":
            xyz = draw.sample(rng, 3)
            values["x0.x"], values["x0.y"], values["x0.z"] = (float(v) for v in xyz)
        else:
            values[draw.field] = float(draw.sample(rng))
    values.pop("x0")
    if any(d.field in NOISE_FIELDS for d in spec.draws):
        # its own stream, so adding noise leaves a campaign's other draws as they were
        noise = np.random.SeedSequence([seed, run_index, _NOISE_STREAM])
        values["noise.seed"] = int(noise.generate_state(1, np.uint64)[0] >> np.uint64(1))
    return values


def _plant(nominal: PaperParams, values: dict[str, float]) -> PaperParams | None:
    mass, inertia = values["mass"], values["inertia"]
    if mass == 0.0 and inertia == 0.0:
        return None
    if 1.0 + mass <= 0.05 or 1.0 + inertia <= 0.05:
        raise VarySpecError("vary fields mass/inertia drew a relative error at or below -95 %")
    return replace(
        nominal,
        mass_kg=nominal.mass_kg * (1.0 + mass),
        ixx_kg_m2=nominal.ixx_kg_m2 * (1.0 + inertia),
        iyy_kg_m2=nominal.iyy_kg_m2 * (1.0 + inertia),
        izz_kg_m2=nominal.izz_kg_m2 * (1.0 + inertia),
    )


def run_config(base: RunConfig, values: dict[str, float]) -> RunConfig:
    """The base configuration with one run's drawn values applied."""
    x0 = np.zeros(N_STATE)
    x0[S_X], x0[S_Y] = values["x0.x"], values["x0.y"]
    x0[S_Z] = max(0.0, values["x0.z"])
    x0[S_PSI] = values["yaw0"]
    disturbance = (f"all=harmonic:{values['dist.amp']!r}:{values['dist.freq']!r}:"
                   f"{values['dist.phase']!r}")
    noise_std = tuple(float(values.get(f, 0.0)) for f in NOISE_FIELDS)
    return replace(base, disturbance=disturbance, plant=_plant(base.airframe, values),
                   x0=tuple(float(v) for v in x0), log_every=0, noise_std=noise_std,
                   noise_seed=int(values.get("noise.seed", 0)))


@dataclass(frozen=True)
class CampaignController:
    """One controller of a campaign (module doc): ``label`` names it in run ids and rows;
    ``kind`` for a built-in flown by the batched kernel, else ``spec`` (a registry name or
    ``package.module:Class``) with its parameters as ``(name, value)`` strings."""

    label: str
    kind: ControllerKind | None = None
    spec: str | None = None
    params: tuple[tuple[str, str], ...] = ()

    @property
    def is_plugin(self) -> bool:
        return self.kind is None


def campaign_controller(c: ControllerKind | CampaignController) -> CampaignController:
    """``c`` as a :class:`CampaignController` (a bare kind is the built-in of that name)."""
    if isinstance(c, CampaignController):
        return c
    return CampaignController(c.name.lower(), kind=c)


def resolve_controllers(specs: list[str],
                        pairs: list[str] | None = None) -> list[CampaignController]:
    """The controllers ``specs`` name (control/registry.py), with the ``--controller-param``
    ``pairs`` given out: ``NAME.k=v`` to the controller NAME (its spec or label), ``k=v`` to
    every controller whose Params has a field ``k``. Each one's parameters are checked here
    (registry.params_for); ControllerLookupError names what is wrong."""
    choices = [resolve(spec) for spec in specs]
    if not choices:
        raise ControllerLookupError("no controller given")
    labels: list[str] = []
    for choice in choices:
        label = choice.name.lower() if choice.kind is not None else choice.name
        if label in labels or any(c.name == label for c in choices if c is not choice):
            label = choice.spec  # a plug-in named as a built-in (or as another plug-in)
        if label in labels:
            raise ControllerLookupError(f"controller {choice.spec!r} given twice")
        labels.append(label)
    given: list[dict[str, str]] = [{} for _ in choices]
    for key, value in parse_params(pairs).items():
        target, dot, field = key.rpartition(".")
        if dot:
            hits = [k for k, (c, lab) in enumerate(zip(choices, labels))
                    if target in (c.spec, lab) or target.lower() == lab.lower()]
            if not hits:
                raise ControllerLookupError(f"--controller-param {key}={value}: no controller "
                                            f"{target!r} (controllers: {', '.join(labels)})")
        else:
            hits = [k for k, c in enumerate(choices)
                    if field in {f.name for f in parameter_fields(c.cls)}]
            if not hits:
                raise ControllerLookupError(f"--controller-param {key}={value}: no controller "
                                            f"has a parameter {field!r}")
        for k in hits:
            given[k][field] = value
    out = []
    for choice, label, params in zip(choices, labels, given):
        params_for(choice.cls, params)  # refuse bad names and values before anything flies
        out.append(CampaignController(label, choice.kind, choice.spec,
                                      tuple(sorted(params.items()))))
    return out


@dataclass(frozen=True)
class CampaignRun:
    run_id: str
    index: int
    controller: CampaignController
    values: dict


def campaign_runs(controllers: list[ControllerKind | CampaignController], n: int,
                  spec: VarySpec, seed: int) -> list[CampaignRun]:
    """Every run of a campaign: each controller flies draws 0..n-1, in that order."""
    draws = [draw_values(spec, seed, j) for j in range(n)]
    out = []
    for c in map(campaign_controller, controllers):
        out.extend(CampaignRun(f"{c.label}-{j:06d}", j, c, draws[j]) for j in range(n))
    return out


def mission_name(mission: Mission) -> str:
    return mission.name.lower()
