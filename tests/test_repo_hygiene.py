"""The repository stands on its own: what a clone holds is all a reader is pointed to.

Checked over every file git knows of (tracked, or untracked and not ignored): no reference to a
folder outside the repository, a work ticket or an absolute path of some machine; every relative
Markdown link resolves inside the repository; README.md is a user's page of at most 150 lines
with no dated history; no module docstring runs over 20 lines; every top-level folder has a
README.md that states its contract.
"""

from __future__ import annotations

import ast
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TEXT_SUFFIXES = {".py", ".md", ".toml", ".cfg", ".txt", ".ini", ".sh", ".yml", ".yaml"}
#: Patterns of what must not appear: written split so that this file does not match itself.
FORBIDDEN = {
    "a folder outside the repository": re.compile(
        r"\.\./" + r"shared|\bshared/(DESIGN|reference|paper)"
    ),
    "the team's notes by name": re.compile(
        r"paper-" + r"errata|px4-" + r"mavlink\.md|\bDESIGN" + r"\.md"
    ),
    "a work ticket": re.compile(r"\b[Ii]ssues? #?\d+|\bsession \d+\b|#\d+ point \d"),
    "an absolute path of a machine": re.compile(r"(?<![\w.:/])/(work|home|root|Users|mnt)/\w"),
}
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)(?:\s+\"[^\"]*\")?\)")
TOP_FOLDERS = (
    "model",
    "vehicle",
    "control",
    "autopilot",
    "bridge",
    "sim",
    "missions",
    "quadsil",
    "tests",
    "docs",
    "bench",
    "examples",
)


def _files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    return [ROOT / f for f in out if (ROOT / f).is_file()]


def _text_files() -> list[Path]:
    return [p for p in _files() if p.suffix in TEXT_SUFFIXES or p.parent.name == ".ci"]


def test_nothing_points_outside_the_repository() -> None:
    found = []
    for path in _text_files():
        if path == Path(__file__).resolve():
            continue
        for n, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
            for what, pattern in FORBIDDEN.items():
                if pattern.search(line):
                    found.append(f"{path.relative_to(ROOT)}:{n}: {what}: {line.strip()[:100]}")
    assert not found, f"{len(found)} references outside the repository:\n" + "\n".join(found)


def test_every_relative_markdown_link_resolves() -> None:
    broken = []
    for path in _files():
        if path.suffix != ".md":
            continue
        text = path.read_text()
        text = re.sub(r"```.*?```", "", text, flags=re.S)  # code blocks hold no links
        for target in LINK.findall(text):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                continue  # a URL or an anchor in the same page
            resolved = (path.parent / target.split("#", 1)[0]).resolve()
            if not resolved.exists() or ROOT not in (resolved, *resolved.parents):
                broken.append(f"{path.relative_to(ROOT)}: ({target})")
    assert not broken, "links that do not resolve inside the repository:\n" + "\n".join(broken)


def test_readme_is_for_users() -> None:
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 150, f"README.md has {len(lines)} lines (at most 150)"
    dated = [ln for ln in lines if re.search(r"\b20\d\d-\d\d-\d\d\b", ln)]
    assert not dated, "dated history in README.md (it belongs in CHANGELOG.md):\n" + "\n".join(
        dated
    )


def test_no_module_docstring_over_20_lines() -> None:
    long = []
    for path in _files():
        if path.suffix != ".py":
            continue
        doc = ast.get_docstring(ast.parse(path.read_text()), clean=True)
        if doc and len(doc.splitlines()) > 20:
            long.append(f"{path.relative_to(ROOT)}: {len(doc.splitlines())} lines")
    assert not long, "module docstrings over 20 lines:\n" + "\n".join(long)


@pytest.mark.parametrize("folder", TOP_FOLDERS)
def test_every_folder_has_a_readme(folder: str) -> None:
    readme = ROOT / folder / "README.md"
    assert readme.is_file(), f"{folder}/ has no README.md"
    assert len(readme.read_text().split()) >= 40, f"{folder}/README.md says too little"
