"""numba's BLAS check without ``scipy.linalg`` (quadsil/runtime/numba_blas.py).

Each check runs in a fresh interpreter (what a ``quadsil`` process is): after
``load_cython_blas`` a real kernel of the project loads without importing ``scipy.linalg``, a
compiled matrix product (which calls BLAS through that module) gives NumPy's numbers, and a
later ``import scipy.linalg`` works and keeps the same extension module. Without the call, the
same kernel load imports ``scipy.linalg`` (so the first check can fail).
"""

from __future__ import annotations

import json
import subprocess
import sys

_KERNEL_LOAD = """
import json, sys
{before}
import quadsil.autopilot.flight.estimator_step as es
es.load()
print(json.dumps({{"linalg": "scipy.linalg" in sys.modules}}))
"""

_AFTER = """
import json, sys
import numpy as np
import numba
from quadsil.runtime.numba_blas import load_cython_blas
assert load_cython_blas()
blas = sys.modules["scipy.linalg.cython_blas"]

@numba.njit
def product(a, b):
    return a @ b

rng = np.random.default_rng(3)
a, b = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
same_product = bool(np.allclose(product(a, b), a @ b, rtol=1e-12, atol=1e-12))
linalg_before = "scipy.linalg" in sys.modules
import scipy.linalg
from scipy.linalg import cython_blas
x = scipy.linalg.solve(np.diag([2.0, 4.0]), np.array([1.0, 1.0]))
print(json.dumps({"same_product": same_product, "linalg_before": linalg_before,
                  "same_module": cython_blas is blas, "solve": x.tolist(),
                  "again": load_cython_blas()}))
"""


def _run(code: str) -> dict:
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_a_kernel_loads_without_scipy_linalg() -> None:
    before = "from quadsil.runtime.numba_blas import load_cython_blas\nassert load_cython_blas()"
    assert _run(_KERNEL_LOAD.format(before=before)) == {"linalg": False}
    # the cost it saves: numba's own check imports the package
    assert _run(_KERNEL_LOAD.format(before="")) == {"linalg": True}


def test_blas_and_scipy_linalg_work_after_it() -> None:
    r = _run(_AFTER)
    assert r == {"same_product": True, "linalg_before": False, "same_module": True,
                 "solve": [0.5, 0.25], "again": True}
