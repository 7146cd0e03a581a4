"""The import rules of docs/architecture.md, checked with import-linter on the package layout.

The contracts live in pyproject.toml ([tool.importlinter]). import-linter reads the package
from disk, so the test lays the folders out as they install (model/ -> quadsil/model/, ...,
as setup.py maps them) in a temporary directory and runs ``lint-imports`` on that copy; a
second copy with one forbidden import added must fail the contract it breaks.
"""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
LINT_IMPORTS = shutil.which("lint-imports") or str(Path(sys.executable).parent / "lint-imports")


def _folders() -> dict[str, str]:
    """setup.py's FOLDERS: package name -> folder."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "FOLDERS":
            return ast.literal_eval(node.value)
    raise AssertionError("setup.py has no FOLDERS mapping")


def _lay_out(dest: Path) -> Path:
    """Copy every .py file to where it installs; returns the directory to put on sys.path."""
    for package, folder in _folders().items():
        target = dest.joinpath(*package.split("."))
        for src in (ROOT / folder).rglob("*.py"):
            rel = src.relative_to(ROOT / folder)
            if package == "quadsil" and rel.parts[0] in _folders().values():
                continue
            out = target / rel
            out.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, out)
    return dest


def _lint(path: Path) -> subprocess.CompletedProcess[str]:
    env = dict(os.environ, PYTHONPATH=str(path))
    return subprocess.run(
        [LINT_IMPORTS, "--no-cache", str(ROOT / "pyproject.toml")],
        cwd=path,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.fixture(scope="module")
def laid_out(tmp_path_factory) -> Path:
    return _lay_out(tmp_path_factory.mktemp("layout"))


def test_contracts_hold(laid_out: Path) -> None:
    result = _lint(laid_out)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "0 broken" in result.stdout, result.stdout


@pytest.mark.parametrize(
    ("module", "line", "contract"),
    [
        ("quadsil/model/airframe.py", "import quadsil.bridge.frames", "folders depend one way"),
        ("quadsil/bridge/frames.py", "import quadsil.autopilot.process", "folders depend one way"),
        ("quadsil/control/rfbl.py", "import socket", "open no sockets"),
        ("quadsil/autopilot/flight/commander.py", "import time", "read no clock"),
    ],
)
def test_a_violation_fails(tmp_path: Path, module: str, line: str, contract: str) -> None:
    tree = _lay_out(tmp_path)
    path = tree / module
    path.write_text(path.read_text() + f"\n{line}  # deliberate violation\n")
    result = _lint(tree)
    assert result.returncode != 0, result.stdout
    text = " ".join(result.stdout.split())
    assert "BROKEN" in text and contract in text.split("Broken contracts")[-1], result.stdout


def test_no_two_folders_import_each_other(laid_out: Path) -> None:
    """Folder by folder (each directory of the source tree its own node, its subfolders apart),
    no two import each other."""
    code = (
        "import grimp, itertools, json\n"
        "g = grimp.build_graph('quadsil', cache_dir=None)\n"
        "def folder(m):\n"
        "    return m if g.find_children(m) else m.rpartition('.')[0]\n"
        "edges = set()\n"
        "for m in g.modules:\n"
        "    for n in g.find_modules_directly_imported_by(m):\n"
        "        if folder(m) != folder(n):\n"
        "            edges.add((folder(m), folder(n)))\n"
        "print(json.dumps(sorted(edges)))\n"
    )
    result = subprocess.run(
        [sys.executable, "-c", code],
        cwd=laid_out,
        env=dict(os.environ, PYTHONPATH=str(laid_out)),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, result.stderr
    edges = {tuple(e) for e in json.loads(result.stdout)}
    assert len(edges) > 20, edges  # the graph is really there
    both_ways = sorted((a, b) for a, b in edges if (b, a) in edges and a < b)
    assert not both_ways, f"folders that import each other: {both_ways}"
