"""The World Magnetic Model's package imported without its geoid grid.

NOAA's ``wmm`` package (PyPI wmm-calculator) imports ``geomaglib``, whose ``util`` imports
``geomaglib.geoid``: an EGM96 height grid written as one Python literal of about a million
floats, used only to turn a height above mean sea level into one above the ellipsoid
(``setup_env(..., msl=True)``). quadsil asks for ellipsoid heights (``msl=False``), so
:func:`import_wmm` puts a stand-in module under that name first: the grid is loaded from its
own file the first time anything reads an attribute of it, and then it is the real module.
Every process that builds a vehicle or an autopilot is spared its load time and memory (the
figures: bench/README.md); a ``geomaglib`` imported before is left as it is.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
import types

_GEOID = "geomaglib.geoid"


class _LazyGeoid(types.ModuleType):
    """``geomaglib.geoid`` until an attribute is read; then it loads the real module's file
    into itself and replaces itself in ``sys.modules``."""

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        real = _load_real_geoid()
        self.__dict__.update({k: v for k, v in vars(real).items() if k != "__class__"})
        return getattr(real, name)


def _load_real_geoid() -> types.ModuleType:
    import geomaglib  # noqa: PLC0415 (imported by now: its util imported the stand-in)

    spec = importlib.machinery.PathFinder.find_spec(_GEOID, geomaglib.__path__)
    if spec is None or spec.loader is None:
        raise ImportError(f"{_GEOID}: its file is not beside the package")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    sys.modules[_GEOID] = module
    return module


def import_wmm() -> types.ModuleType:
    """``import wmm``, with ``geomaglib.geoid`` left unloaded until it is used (module doc)."""
    if "geomaglib" not in sys.modules and _GEOID not in sys.modules:
        sys.modules[_GEOID] = _LazyGeoid(_GEOID)
    try:
        import wmm  # noqa: PLC0415
    except BaseException:
        if isinstance(sys.modules.get(_GEOID), _LazyGeoid):
            del sys.modules[_GEOID]
        raise
    return wmm


def geoid_loaded() -> bool:
    """Whether the geoid grid is in memory (tests)."""
    module = sys.modules.get(_GEOID)
    return module is not None and "geoid" in vars(module)
