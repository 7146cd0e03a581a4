"""``quadsil controllers``: every controller that ``--controller`` can name, with its parameters.

The built-ins first, then each installed package's entry points (group
``quadsil.controllers``, control/registry.py). A package whose controller cannot be loaded is
listed with the reason, and the command exits 1.
"""

from __future__ import annotations

import argparse
import importlib.metadata

from quadsil.control.laws import CONTROLLER_NAMES
from quadsil.control.registry import (
    ENTRY_POINT_GROUP,
    ControllerChoice,
    ControllerLookupError,
    describe_params,
    resolve,
)
from quadsil.runtime.rundir import write_json_atomic


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("controllers", help="list the controllers --controller can name")
    parser.add_argument("--json", default=None, metavar="FILE",
                        help="also write the list as JSON")
    parser.set_defaults(func=run)


def _entry(choice: ControllerChoice) -> dict:
    cls = choice.cls
    doc = (cls.__doc__ or "").strip().splitlines()
    return {
        "name": choice.spec, "origin": choice.origin,
        "class": f"{cls.__module__}:{cls.__qualname__}",
        "summary": doc[0] if doc else "",
        "parameters": [{"name": n, "type": t, "default": d} for n, t, d in describe_params(cls)],
    }  # fmt: skip


def run(args: argparse.Namespace) -> int:
    found: list[dict] = []
    failed: list[str] = []
    names = list(CONTROLLER_NAMES)
    names += sorted(ep.name for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))
    for name in names:
        try:
            found.append(_entry(resolve(name)))
        except ControllerLookupError as exc:
            failed.append(str(exc))
    for e in found:
        print(f"{e['name']:<10} {e['origin']:<36} {e['class']}")
        if e["summary"]:
            print(f"{'':<10} {e['summary']}")
        for p in e["parameters"]:
            print(f"{'':<10}   {p['name']} ({p['type']}, default {p['default']!r})")
    for line in failed:
        print(f"cannot load: {line}")
    print("also: --controller package.module:Class (any quadsil.control.plugin.Controller)")
    print("parameters: --controller-param name=value, or --controller-params FILE.toml")
    if args.json:
        write_json_atomic(args.json, {"controllers": found, "failed": failed})
    return 1 if failed else 0
