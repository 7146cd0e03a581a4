"""``--controller SPEC [--controller-param k=v ...] [--controller-params FILE.toml]`` of the
commands that fly through the offboard node (``quadsil fly``, ``quadsil up --missions zenoh``).

SPEC is what control/registry.py resolves: a built-in's short name, an entry point of group
``quadsil.controllers`` or ``package.module:Class``. :func:`flight_controller` checks it and its
parameters in this process, before anything starts (a UsageError naming cause and fix), and
says how the node is to fly it: a short name exactly as before (``NodeConfig.controller``), any
other spec as ``NodeConfig.plugin`` with its parameters, built again in the node's process.
"""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

from quadsil.control.laws import CONTROLLER_NAMES, ControllerKind
from quadsil.runtime.errors import UsageError


def add_controller_arguments(p: argparse.ArgumentParser) -> None:
    """``--controller``, ``--controller-param`` (repeatable) and ``--controller-params``."""
    p.add_argument("--controller", default="rfbl", metavar="SPEC",
                   help=f"a built-in ({', '.join(CONTROLLER_NAMES)}), an installed plug-in "
                        "(entry point of quadsil.controllers) or package.module:Class")
    p.add_argument("--controller-param", action="append", default=[], metavar="NAME=VALUE",
                   help="a parameter of a plug-in controller (repeatable; after the file)")
    p.add_argument("--controller-params", type=Path, default=None, metavar="FILE.toml",
                   help="a plug-in controller's parameters (top-level name = value)")


@dataclass(frozen=True)
class FlightController:
    """A checked ``--controller``: ``kind`` is the paper controller that flies (a short name
    or a subclass of the paper's), None for any other plug-in; ``plugin`` and its parameters
    go to NodeConfig (None for a short name); ``name`` is the class's controller name;
    ``manifest`` is what the run records."""

    spec: str
    name: str
    kind: ControllerKind | None
    plugin: str | None
    params: tuple[tuple[str, str], ...]
    params_file: Path | None
    manifest: dict

    def build(self):
        """A new controller of this spec with its parameters (for the offline runs)."""
        from quadsil.control.registry import build, resolve

        return build(resolve(self.spec), dict(self.params), self.params_file)

    @property
    def label(self) -> str:
        """The name in run directories and messages (a plug-in's controller name)."""
        return self.name if self.plugin else self.spec

    def node_fields(self) -> dict:
        """NodeConfig's controller fields (``controller`` only for a paper controller)."""
        out = {"plugin": self.plugin, "plugin_params": self.params,
               "plugin_params_file": self.params_file}
        if self.kind is not None:
            out["controller"] = self.kind
        return out


def flight_controller(args: argparse.Namespace) -> FlightController:
    """``args.controller`` and its parameters checked as the node will build them
    (NodeConfig.plugin_choice); UsageError, one line, on an unknown controller or a bad
    parameter."""
    from quadsil.bridge.offboard.offboard_node import NodeConfig
    from quadsil.control.builtin import PaperController
    from quadsil.control.registry import ControllerLookupError, build, parse_params

    spec = str(args.controller).strip()
    params_file = getattr(args, "controller_params", None)
    try:
        params = tuple(parse_params(getattr(args, "controller_param", None)).items())
        choice = NodeConfig(plugin=spec, plugin_params=params,
                            plugin_params_file=params_file).plugin_choice()
        paper = issubclass(choice.cls, PaperController)
        if paper:
            values = {}
        else:  # built once here, so that a constructor that fails does so now
            built = build(choice, dict(params), params_file).params
            values = dataclasses.asdict(built) if dataclasses.is_dataclass(built) else {}
    except ControllerLookupError as exc:
        raise UsageError(str(exc)) from None
    short = choice.kind is not None
    manifest = {
        "controller": choice.spec if short else spec,
        "controller_origin": choice.origin,
        "controller_class": f"{choice.cls.__module__}:{choice.cls.__qualname__}",
        "controller_params": values,
        "controller_params_given": dict(params),
        "controller_params_file": str(params_file) if params_file else None,
    }
    return FlightController(choice.spec if short else spec, choice.name,
                            choice.cls.kind if paper else None, None if short else spec, params,
                            params_file, manifest)
