"""Helpers shared by the benchmarks: the --json option (results written atomically)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from quadsil.rundir import write_json_atomic

__all__ = ["add_json_option", "work_directory", "write_json_atomic"]


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="FILE", type=Path, help="also write the figures as JSON")


def work_directory(
    keep: Path | None, prefix: str
) -> tuple[Path, tempfile.TemporaryDirectory | None]:
    """Where a benchmark's runs go: ``keep`` (created) or a temporary directory, returned
    with the handle to clean up (None for ``keep``)."""
    if keep is not None:
        keep.mkdir(parents=True, exist_ok=True)
        return keep, None
    tmp = tempfile.TemporaryDirectory(prefix=prefix)
    return Path(tmp.name), tmp
