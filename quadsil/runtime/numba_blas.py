"""numba's BLAS check without the import of all of ``scipy.linalg``.

The first compiled kernel a process loads (from numba's cache or by compiling) makes numba
load its typing registries, and one of them (``numba.np.arraymath``) checks that a BLAS is
there by importing ``scipy.linalg.cython_blas``: Python imports the package ``scipy.linalg``
first, whose ``__init__`` imports the whole of SciPy's linear algebra (its cost in
bench/README.md), though no quadsil kernel calls BLAS and numba needs only that one
extension module. :func:`load_cython_blas` loads that module from its
file under its own name, so the check finds it; a later ``import scipy.linalg`` imports the
package as usual and keeps this same module. Anything unexpected (no SciPy, another layout)
leaves the import to numba.
"""

from __future__ import annotations

import importlib.machinery
import importlib.util
import sys
from pathlib import Path

_NAME = "scipy.linalg.cython_blas"


def load_cython_blas() -> bool:
    """Put ``scipy.linalg.cython_blas`` in ``sys.modules`` without its package's ``__init__``;
    True if it is there now (loaded here or before)."""
    if _NAME in sys.modules or "scipy.linalg" in sys.modules:
        return _NAME in sys.modules or _import_normally()
    try:
        import scipy  # noqa: PLC0415 (the small top-level package only)
    except ImportError:
        return False
    folder = Path(scipy.__file__).parent / "linalg"
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        path = folder / f"cython_blas{suffix}"
        if path.is_file():
            break
    else:
        return _import_normally()
    spec = importlib.util.spec_from_file_location(_NAME, path)
    if spec is None or spec.loader is None:
        return _import_normally()
    module = importlib.util.module_from_spec(spec)
    sys.modules[_NAME] = module
    try:
        spec.loader.exec_module(module)
    except Exception:  # a SciPy this does not know: numba imports it its own way
        del sys.modules[_NAME]
        return _import_normally()
    return True


def _import_normally() -> bool:
    try:
        importlib.import_module(_NAME)
    except ImportError:
        return False
    return True
