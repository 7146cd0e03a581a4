"""The World Magnetic Model without its geoid grid (vehicle/sensors/wmm_import.py): the field
is the same as with the package imported as usual, the grid stays unloaded, and a use of the
grid (a height above mean sea level) loads it and gives the usual answer. Fresh interpreters,
so that neither import order is the test process's."""

from __future__ import annotations

import json
import subprocess
import sys

FIELD = """
from quadsil.vehicle.sensors.magnetometer import earth_field_ned_gauss
from quadsil.vehicle.sensors.wmm_import import geoid_loaded
out = {"field": earth_field_ned_gauss(47.397742, 8.545594, 488.0),
       "field_2028": earth_field_ned_gauss(42.283, -71.35, 1000.0, 2028.5),
       "geoid_after_field": geoid_loaded()}
import wmm
m = wmm.wmm_calc()
m.setup_time(dyear=2025.5)
m.setup_env(47.4, 8.5, 500.0, unit="m", msl=True)
out["msl_bx"] = float(m.get_Bx()[0])
out["geoid_after_msl"] = geoid_loaded()
print(json.dumps(out))
"""


def _run(prelude: str) -> dict:
    code = "import json\n" + prelude + FIELD
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, check=False)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_field_without_the_geoid_is_the_usual_field():
    lazy = _run("")
    usual = _run("import wmm  # the package as it imports itself, geoid and all\n")
    assert lazy["geoid_after_field"] is False
    assert usual["geoid_after_field"] is True
    assert lazy["field"] == usual["field"]
    assert lazy["field_2028"] == usual["field_2028"]
    assert lazy["geoid_after_msl"] is True  # the grid came when it was needed
    assert lazy["msl_bx"] == usual["msl_bx"]
