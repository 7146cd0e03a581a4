"""Run directories: manifest, time series, indices and plots, written so nothing is lost.

Every file is written through a temporary file and an atomic rename; the manifest is written
first (``"ended": "running"``) and rewritten with how the run ended.

A full disk must not cost the run its manifest: next to it lies a reserve file
(``.manifest-reserve``, :data:`RESERVE_BYTES`), written when the run starts. If a manifest
write fails for want of space the reserve is given back and the write tried again, so that how
the run ended is still recorded; the reserve is removed when the run finishes.
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import errno
import importlib.metadata
import json
import os
import platform
import sys
import tempfile
from collections.abc import Iterator
from dataclasses import asdict, is_dataclass
from enum import Enum
from pathlib import Path
from typing import IO

import numpy as np

from quadsil.runtime.errors import UsageError

#: Bytes kept free for the manifest's last writes on a full disk (module doc).
RESERVE_BYTES = 256 * 1024
RESERVE_NAME = ".manifest-reserve"
_NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


def add_plot_argument(p: argparse.ArgumentParser, default: bool) -> None:
    """``--plot`` / ``--no-plot``: whether a command writes its PNG figures (one spelling for
    every command; the default is the command's)."""
    p.add_argument("--plot", action=argparse.BooleanOptionalAction, default=default,
                   help=f"write the PNG figures into the run directory (default: "
                        f"{'yes' if default else 'no'})")  # fmt: skip


def _jsonable(obj: object) -> object:
    if isinstance(obj, Enum):
        return obj.name.lower()
    if is_dataclass(obj) and not isinstance(obj, type):
        return {k: _jsonable(v) for k, v in asdict(obj).items()}
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    if isinstance(obj, float) and not np.isfinite(obj):
        return None if np.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, Path):
        return str(obj)
    return obj


@contextlib.contextmanager
def atomic_file(path: Path, mode: str = "w") -> Iterator[IO]:
    """A file that appears at ``path`` only once fully written (temp file, fsync, rename),
    with the permissions of any file the user creates (the umask's, 0644 by default; a
    temporary file alone would be 0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    """The process's umask (read by setting it, then set back)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def write_text_atomic(path: Path, text: str) -> None:
    with atomic_file(path) as fh:
        fh.write(text)


def write_json_atomic(path: Path, obj: object) -> None:
    write_text_atomic(path, json.dumps(_jsonable(obj), indent=2, allow_nan=False) + "\n")


def quadsil_version() -> str:
    """The installed quadsil's version (its package metadata)."""
    try:
        return importlib.metadata.version("quadsil")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed)"


def versions() -> dict[str, str]:
    import numba
    import scipy

    return {
        "quadsil": quadsil_version(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "scipy": scipy.__version__,
        "numba": numba.__version__,
    }


class RunDirectory:
    """A run's folder: ``manifest.json`` plus whatever the run writes next to it."""

    def __init__(self, path: Path, kind: str, config: object) -> None:
        self.path = Path(path)
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a file in the way, no permission, a full disk: before any run
            raise UsageError(f"cannot create the run directory {self.path}: "
                             f"{exc.strerror or exc}") from None
        self._reserve = self.path / RESERVE_NAME
        try:
            with open(self._reserve, "wb") as fh:
                fh.write(b"\0" * RESERVE_BYTES)
        except OSError:  # no space even now: the manifest below says so by failing
            self._reserve.unlink(missing_ok=True)
        self.manifest: dict = {
            "kind": kind,
            "command": sys.argv,
            "started_utc": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
            "ended": "running",
            "config": _jsonable(config),
            "versions": versions(),
        }
        self.write_manifest()

    def write_manifest(self) -> None:
        """Write the manifest atomically; on a full disk give back the reserve and retry."""
        try:
            write_json_atomic(self.path / "manifest.json", self.manifest)
        except OSError as exc:
            if exc.errno not in _NO_SPACE or not self._reserve.exists():
                raise
            self._reserve.unlink(missing_ok=True)
            write_json_atomic(self.path / "manifest.json", self.manifest)

    def note_write_error(self, error: str) -> None:
        """Record a file of the run that could not be (fully) written, e.g. ``"timeseries.csv:
        No space left on device"`` (goes into the manifest with the next write)."""
        errors = self.manifest.setdefault("write_errors", [])
        if error not in errors:
            errors.append(error)

    def finish(self, ended: str, provisional: bool = False, **extra: object) -> None:
        """Record how the run ended (completed, diverged, crashed, sigint, ...).
        ``provisional``: more is written after this (the reserve stays; a later
        :meth:`finish` completes the manifest), so an interruption in between still leaves
        the right ``"ended"``."""
        self.manifest["ended"] = ended
        self.manifest["ended_utc"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
        self.manifest.update({k: _jsonable(v) for k, v in extra.items()})
        self.write_manifest()
        if not provisional:
            self._reserve.unlink(missing_ok=True)

    def write_json(self, name: str, obj: object) -> Path:
        path = self.path / name
        write_json_atomic(path, obj)
        return path

    def write_csv(self, name: str, columns: dict[str, np.ndarray]) -> Path:
        """A CSV with one column per entry (all the same length), header line first."""
        names = list(columns)
        data = np.column_stack([np.asarray(columns[n], dtype=float) for n in names])
        path = self.path / name
        with atomic_file(path) as fh:
            np.savetxt(fh, data, delimiter=",", header=",".join(names), comments="", fmt="%.9g")
        return path
