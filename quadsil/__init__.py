"""quadsil: software-in-the-loop quadrotor simulation for robust control research.

The application (the ``quadsil`` command line: commands/, runtime/, analysis/, benchmarks/)
lives here; the other top-level folders install as ``quadsil.model``, ``quadsil.vehicle``,
``quadsil.control``, ``quadsil.autopilot``, ``quadsil.bridge``, ``quadsil.sim`` and
``quadsil.missions`` (setup.py maps them; docs/architecture.md describes them).
"""

import os as _os

__version__ = "0.1.0"

# Run from a source checkout (e.g. ``python -m pytest`` puts the checkout first on sys.path),
# this folder shadows the installed package, and the sibling folders vehicle/, control/,
# missions/ and bridge/ are the subpackages: let the package search the checkout's root too,
# so ``quadsil.bridge`` is ``<checkout>/bridge`` exactly as the installed mapping has it.
_here = _os.path.dirname(__file__)
_root = _os.path.dirname(_here)
if not _os.path.isdir(_os.path.join(_here, "bridge")) and all(
    _os.path.isfile(_os.path.join(_root, sub, "__init__.py"))
    for sub in ("vehicle", "control", "missions", "bridge")
):
    __path__.append(_root)  # noqa: F821 (the package's own __path__)
