"""Default gains of the comparison controllers (ISMC, TSC, the [20] baseline) and of the
finite-time disturbance observer, for the runner (sim/runner.py).

ISMC and TSC take the paper's Tables 19 and 20 (errata readings, docs/paper-reading.md; ISMC with
k_px = k_py = 4, see ismc.py). The paper gives no gains for [20]; the FTSTC and FTDO defaults
below were chosen to reproduce its published rows in Tables 1-16 as closely as the structure
allows: with them every [20] cell is within 0.90-1.13 of the published value except Table 3's
z row, which does not settle in the paper and cannot be reproduced with z decoupled from
the x/y steps (tests/test_comparison_controllers.py checks the rest within 15 %).
"""

from __future__ import annotations

import numpy as np

from quadsil.control.ftdo import FtdoGains
from quadsil.control.ftstc import FtstcGains
from quadsil.control.ismc import IsmcGains
from quadsil.control.laws import ControllerKind
from quadsil.control.rfbl import RfblGains, pdfl_gains
from quadsil.control.tsc import TscGains

#: Gains chosen for the [20] baseline (axes z, phi, theta, psi, x, y): z, psi, x and y fitted
#: (paper reading, FTDO on, 1 ms RK4) by minimising the sum of squared log-ratios to the
#: published [20] cells of each axis' tables (Table 3's z row left out: it does not settle, see
#: the notes); phi and theta do not enter the tables in the paper reading and keep the
#: starting values. Rounded to 3 significant digits.
FTSTC_FITTED = FtstcGains(
    beta=(3.10, 3.0, 3.0, 4.78, 1.69, 1.68),
    gamma=(0.657, 5.0 / 3.0, 5.0 / 3.0, 1.71, 1.46, 1.49),
    k1=(18.2, 6.0, 6.0, 4.54, 5.49, 5.68),
    k2=(1.13, 1.0, 1.0, 7.75, 0.24, 0.21),
)
#: Observer gains of the [20] baseline: L = 2, five times the paper disturbance's
#: |dddot| <= 0.4 (the tables barely depend on L: 0.03 to 10 change the z cells by < 4 %).
FTDO_DEFAULT = FtdoGains()


def default_gains(kind: ControllerKind) -> RfblGains | IsmcGains | TscGains | FtstcGains:
    """The default gains of a controller kind: the paper's table (Tables 18-20) as a dataclass,
    the fitted [20] baseline for FTSTC."""
    kind = ControllerKind(kind)
    if kind == ControllerKind.RFBL:
        return RfblGains()
    if kind == ControllerKind.PDFL:
        return pdfl_gains()
    if kind == ControllerKind.ISMC:
        return IsmcGains()
    if kind == ControllerKind.TSC:
        return TscGains()
    if kind == ControllerKind.FTSTC:
        return FTSTC_FITTED
    raise ValueError(f"no default gains for controller {kind.name.lower()}")


def ftdo_gains_array(size: int) -> np.ndarray:
    """The packed default FTDO gains, padded to ``size`` slots."""
    return FTDO_DEFAULT.to_array(size)
