"""Map the top-level folders onto the ``quadsil`` package (docs/architecture.md).

model/ -> quadsil.model, vehicle/ -> quadsil.vehicle, control/ -> quadsil.control,
missions/ -> quadsil.missions, bridge/ -> quadsil.bridge, autopilot/ -> quadsil.autopilot,
sim/ -> quadsil.sim; quadsil/ is the application layer.
Every folder below them that holds an ``__init__.py`` becomes a subpackage automatically.
"""

from setuptools import find_packages, setup

FOLDERS = {
    "quadsil": "quadsil",
    "quadsil.model": "model",
    "quadsil.vehicle": "vehicle",
    "quadsil.control": "control",
    "quadsil.missions": "missions",
    "quadsil.bridge": "bridge",
    "quadsil.autopilot": "autopilot",
    "quadsil.sim": "sim",
}

packages: list[str] = []
package_dir: dict[str, str] = {}
for name, folder in FOLDERS.items():
    packages.append(name)
    package_dir[name] = folder
    for sub in find_packages(where=folder):
        packages.append(f"{name}.{sub}")
        package_dir[f"{name}.{sub}"] = f"{folder}/{sub.replace('.', '/')}"

# quadsil/data holds only JSON (the paper's tables, the lower-bound cache): a data package,
# listed so that setuptools installs it as one instead of warning that it would be ignored
packages.append("quadsil.data")
package_dir["quadsil.data"] = "quadsil/data"

setup(
    packages=packages,
    package_dir=package_dir,
    package_data={"quadsil.data": ["*.json"], "quadsil.vehicle": ["airframes/*.toml"]},
    include_package_data=True,
)
