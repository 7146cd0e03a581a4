"""Finding controllers by name, as Python packages publish plug-ins, and building them.

A controller is named (``--controller``) by one of:

* a built-in name (``rfbl``, ``pdfl``, ``ismc``, ``tsc``, ``ftstc``): the compiled kernels
  fly it where they exist (``quadsil sim``, Monte Carlo), control/builtin.py elsewhere;
* an installed package's name in the entry-point group ``quadsil.controllers`` (its
  pyproject: ``[project.entry-points."quadsil.controllers"] lqr = "mypkg.lqr:Lqr"``);
* ``package.module:Class``, any importable class implementing control/plugin.py.

Parameters come from the class's ``Params`` dataclass: defaults, then a TOML file (top-level
``name = value``), then ``name=value`` pairs (``--controller-param``), converted to each
field's type (float, int, bool, str, or a tuple of floats written ``1,2,3``).
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.metadata
import tomllib
import typing
from dataclasses import dataclass
from pathlib import Path

from quadsil.control.builtin import BUILTIN_CLASSES
from quadsil.control.laws import CONTROLLER_NAMES, ControllerKind
from quadsil.control.plugin import Controller, parameter_fields

ENTRY_POINT_GROUP = "quadsil.controllers"


class ControllerLookupError(ValueError):
    """A controller name, class or parameter that cannot be used; the message says why and
    what would work."""


@dataclass(frozen=True)
class ControllerChoice:
    """A resolved ``--controller``: its spelling, where it came from, its class, and the
    built-in kind when it names one of the paper's controllers by its short name."""

    spec: str
    origin: str  # "built-in", "entry point <dist>", "import"
    cls: type[Controller]
    kind: ControllerKind | None = None

    @property
    def name(self) -> str:
        return self.cls.name or self.cls.__name__


def _entry_points() -> dict[str, importlib.metadata.EntryPoint]:
    return {ep.name: ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _load_class(target: str, spec: str) -> type[Controller]:
    module_name, _, attr = target.partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ControllerLookupError(f"controller {spec!r}: cannot import {module_name!r} "
                                    f"({exc}); is its package installed?") from None
    except Exception as exc:  # a plug-in module that fails while importing
        raise ControllerLookupError(f"controller {spec!r}: importing {module_name!r} failed: "
                                    f"{type(exc).__name__}: {exc}") from None
    obj = module
    for part in attr.split("."):
        obj = getattr(obj, part, None)
        if obj is None:
            raise ControllerLookupError(f"controller {spec!r}: {module_name!r} has no {attr!r}")
    if not (isinstance(obj, type) and issubclass(obj, Controller)):
        raise ControllerLookupError(f"controller {spec!r}: {target} is not a subclass of "
                                    "quadsil.control.plugin.Controller")
    return obj


def resolve(spec: str) -> ControllerChoice:
    """The controller ``spec`` names (module doc); ControllerLookupError with the choices."""
    text = spec.strip()
    if text.lower() in CONTROLLER_NAMES:
        name = text.lower()
        kind = ControllerKind[name.upper()]
        return ControllerChoice(name, "built-in", BUILTIN_CLASSES[name], kind)
    if ":" in text:
        return ControllerChoice(text, "import", _load_class(text, text))
    eps = _entry_points()
    if text in eps:
        ep = eps[text]
        dist = ep.dist.name if ep.dist is not None else "?"
        return ControllerChoice(text, f"entry point of {dist}", _load_class(ep.value, text))
    installed = f"; installed: {', '.join(sorted(eps))}" if eps else ""
    raise ControllerLookupError(
        f"unknown controller {spec!r} (built in: {', '.join(CONTROLLER_NAMES)}{installed}; "
        "or package.module:Class)"
    )


def available() -> list[ControllerChoice]:
    """Every controller that can be named: the built-ins, then the installed entry points
    (one that fails to load is listed by ``quadsil controllers`` with its error)."""
    out = [resolve(name) for name in CONTROLLER_NAMES]
    for name in sorted(_entry_points()):
        out.append(resolve(name))
    return out


def _field_types(cls: type[Controller]) -> dict[str, object]:
    """Each parameter's type (annotations resolved, as ``from __future__ import annotations``
    leaves them strings)."""
    if not dataclasses.is_dataclass(cls.Params):
        return {}
    return typing.get_type_hints(cls.Params)


def _convert(name: str, hint: object, value: object, where: str) -> object:
    try:
        if hint is bool:
            if isinstance(value, bool):
                return value
            text = str(value).strip().lower()
            if text in ("1", "true", "yes", "on"):
                return True
            if text in ("0", "false", "no", "off"):
                return False
            raise ValueError("not a boolean (true/false)")
        if hint in (int, float):
            if isinstance(value, bool):
                raise ValueError("not a number")
            return hint(value)
        if hint is str:
            return str(value)
        if typing.get_origin(hint) is tuple:
            items = value if isinstance(value, (list, tuple)) else str(value).split(",")
            return tuple(float(v) for v in items)
    except (TypeError, ValueError) as exc:
        raise ControllerLookupError(f"{where}: parameter {name} = {value!r}: {exc}") from None
    return value


def parse_params(pairs: list[str] | None) -> dict[str, str]:
    """``["k=v", ...]`` (``--controller-param``) as a dict; ControllerLookupError on a pair
    without ``=``."""
    out: dict[str, str] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ControllerLookupError(f"--controller-param {pair!r}: write name=value")
        out[key.strip()] = value.strip()
    return out


def params_for(cls: type[Controller], overrides: dict[str, object] | None = None,
               toml_path: Path | None = None) -> object:
    """The ``Params`` instance: defaults, then ``toml_path``'s values, then ``overrides``."""
    fields = {f.name: f for f in parameter_fields(cls)}
    types = _field_types(cls)
    values: dict[str, object] = {}
    sources: list[tuple[str, dict[str, object]]] = []
    if toml_path is not None:
        try:
            sources.append((str(toml_path), tomllib.loads(Path(toml_path).read_text())))
        except (OSError, tomllib.TOMLDecodeError) as exc:
            raise ControllerLookupError(f"controller parameters {toml_path}: {exc}") from None
    sources.append(("--controller-param", dict(overrides or {})))
    label = cls.name or cls.__name__
    for where, given in sources:
        for key, value in given.items():
            if key not in fields:
                known = ", ".join(fields) or "none"
                raise ControllerLookupError(f"{where}: controller {label} has no parameter "
                                            f"{key!r} (its parameters: {known})")
            values[key] = _convert(key, types.get(key, str), value, where)
    return cls.Params(**values)


def build(choice: ControllerChoice, overrides: dict[str, object] | None = None,
          toml_path: Path | None = None) -> Controller:
    """A new controller of ``choice`` with its parameters (see :func:`params_for`)."""
    params = params_for(choice.cls, overrides, toml_path)
    try:
        return choice.cls(params)
    except ControllerLookupError:
        raise
    except Exception as exc:
        raise ControllerLookupError(f"controller {choice.name}: {type(exc).__name__}: "
                                    f"{exc}") from None


def describe_params(cls: type[Controller]) -> list[tuple[str, str, object]]:
    """(name, type, default) of each parameter, for ``quadsil controllers``."""
    hints = _field_types(cls)
    out = []
    for f in parameter_fields(cls):
        hint = hints.get(f.name, f.type)
        default = f.default if f.default is not dataclasses.MISSING else (
            f.default_factory() if f.default_factory is not dataclasses.MISSING else None)
        out.append((f.name, getattr(hint, "__name__", str(hint)), default))
    return out
