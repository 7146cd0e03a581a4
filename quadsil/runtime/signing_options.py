"""The ``--signing-key FILE`` option shared by ``quadsil autopilot``, ``up`` and ``fly``.

The file holds the MAVLink 2 signing secret: 32 raw bytes or 64 hex characters (see
:mod:`quadsil.bridge.mavlink.signing`). With it the autopilot's GCS and API links sign their
output and drop unsigned or wrongly signed input (PX4's MAV_SIGN_CFG=2); the offboard node
signs too.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadsil.bridge.mavlink.signing import load_signing_key
from quadsil.runtime.errors import UsageError


def add_signing_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--signing-key",
        type=Path,
        default=None,
        metavar="FILE",
        help="MAVLink 2 signing: FILE holds the 32-byte secret (raw or 64 hex characters); "
        "links sign and reject unsigned input (default: no signing)",
    )


def signing_key_from(args: argparse.Namespace) -> bytes | None:
    """The key named by ``--signing-key`` (None without it); UsageError for a bad file."""
    path = getattr(args, "signing_key", None)
    if path is None:
        return None
    try:
        return load_signing_key(path)
    except ValueError as exc:
        raise UsageError(f"--signing-key: {exc}") from exc
