"""One module per ``quadsil`` subcommand (see quadsil/cli.py), each exposing ``add_parser``."""

from __future__ import annotations

import argparse
import importlib
import importlib.util
from collections.abc import Iterable


def add_parsers(sub: argparse._SubParsersAction, package: str, names: Iterable[str]) -> None:
    """``add_parser(sub)`` of every module ``<package>.<name>`` that is present, in order."""
    for name in names:
        module_name = f"{package}.{name}"
        if importlib.util.find_spec(module_name) is None:
            continue
        importlib.import_module(module_name).add_parser(sub)
