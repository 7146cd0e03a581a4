"""docs/formats.md against the code: every column and key the code writes is documented, and
every name the doc's tables list is one the code writes.

A table is marked by ``<!-- columns: NAME -->`` or ``<!-- keys: NAME -->`` on the line above
it; the names are the backticked words of each row's first cell, braces expanded as a shell
does (``cs_{0..23}``, ``ref_{x,y}``). The offline runs are flown for real (tiny ones, in
process); the fly log's columns come from ``log_columns()``; the vehicle's from a chunk its
recorder table writes; the fly summary's and the vehicle manifest's keys from the dict
literals of their writers (no flight).
"""

from __future__ import annotations

import ast
import csv
import json
import re
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "formats.md"
MARK = re.compile(r"^<!-- (columns|keys): ([\w-]+) -->$")
BRACE = re.compile(r"\{([^{}]*)\}")


def expand(name: str) -> list[str]:
    """Shell-style brace expansion: ``a_{0..2}`` -> a_0, a_1, a_2; ``{x,y}_b`` -> x_b, y_b."""
    m = BRACE.search(name)
    if m is None:
        return [name]
    body = m.group(1)
    lo, dots, hi = body.partition("..")
    parts = ([str(k) for k in range(int(lo), int(hi) + 1)] if dots and lo.isdigit()
             else body.split(","))
    return [x for p in parts for x in expand(name[: m.start()] + p + name[m.end():])]


def doc_tables() -> dict[str, list[str]]:
    """Marked table name -> the names of its rows, in order."""
    tables: dict[str, list[str]] = {}
    current: str | None = None
    for line in DOC.read_text(encoding="utf-8").splitlines():
        m = MARK.match(line.strip())
        if m:
            current = m.group(2)
            tables[current] = []
            continue
        if current is None:
            continue
        if not line.startswith("|"):
            if tables[current]:
                current = None  # the table ended
            continue
        first = line.split("|")[1]
        for word in re.findall(r"`([^`]+)`", first):
            tables[current].extend(expand(word))
    return tables


TABLES = doc_tables()


def table(name: str) -> list[str]:
    assert TABLES.get(name), f"docs/formats.md has no table marked {name!r}"
    return TABLES[name]


def same(doc: list[str], code, what: str) -> None:
    doc_set, code_set = set(doc), set(code)
    assert len(doc) == len(doc_set), f"{what}: a name listed twice in docs/formats.md"
    assert not code_set - doc_set, f"{what}: undocumented {sorted(code_set - doc_set)}"
    extra = sorted(doc_set - code_set)
    assert not extra, f"{what}: documented but not written {extra}"


def test_expand() -> None:
    assert expand("cs_{0..2}") == ["cs_0", "cs_1", "cs_2"]
    assert expand("{x,y}_{a,b}") == ["x_a", "x_b", "y_a", "y_b"]
    assert expand("t_s") == ["t_s"]


@pytest.fixture(scope="module")
def offline_runs(tmp_path_factory) -> dict[str, Path]:
    from quadsil.cli import main

    base = tmp_path_factory.mktemp("formats")
    runs = {"sim": (base / "sim", []), "flight": (base / "flight", ["--model", "flight"])}
    durations = {"sim": "0.05", "flight": "0.1"}
    for name, (out, extra) in runs.items():
        assert main(["sim", "circle", "--duration", durations[name], *extra,
                     "--out", str(out)]) == 0
    return {name: out for name, (out, _) in runs.items()}


def _header(path: Path) -> list[str]:
    with path.open(newline="") as fh:
        return next(csv.reader(fh))


def test_fly_timeseries_columns() -> None:
    from quadsil.bridge.offboard.logs import log_columns

    same(table("fly"), log_columns(), "fly timeseries.csv")


def test_sim_timeseries_columns(offline_runs) -> None:
    same(table("sim"), _header(offline_runs["sim"] / "timeseries.csv"), "sim timeseries.csv")
    same(table("flight"), _header(offline_runs["flight"] / "timeseries.csv"),
         "sim --model flight timeseries.csv")


def _source_names(*paths: str) -> str:
    return "\n".join((ROOT / p).read_text(encoding="utf-8") for p in paths)


def _written_somewhere(keys: list[str], source: str) -> list[str]:
    """The keys that appear in ``source`` neither as a string literal nor as a keyword."""
    return [k for k in keys if f'"{k}"' not in source and not re.search(rf"\b{k}=", source)]


def test_manifest_keys(offline_runs) -> None:
    doc = table("manifest")
    for out in offline_runs.values():
        keys = json.loads((out / "manifest.json").read_text())
        assert not set(keys) - set(doc), f"undocumented manifest keys {set(keys) - set(doc)}"
    source = _source_names("quadsil/runtime/rundir.py", "quadsil/commands/fly.py",
                           "quadsil/commands/sim.py", "quadsil/commands/compare.py",
                           "quadsil/commands/montecarlo.py", "quadsil/commands/paper.py",
                           "quadsil/runtime/offline_runs.py")
    assert not _written_somewhere(doc, source), "manifest keys no writer writes"


def test_indices_keys(offline_runs) -> None:
    sim = json.loads((offline_runs["sim"] / "indices.json").read_text())
    flight = json.loads((offline_runs["flight"] / "indices.json").read_text())
    plugin_only = {"controller_params"}
    same([k for k in table("sim-indices") if k not in plugin_only], sim, "sim indices.json")
    same([k for k in table("flight-indices") if k not in plugin_only], flight,
         "sim --model flight indices.json")
    assert plugin_only <= set(table("sim-indices")) & set(table("flight-indices"))


def _dict_keys(path: str, target: str) -> set[str]:
    """String keys of the dict literal assigned to ``target`` in ``path``, plus those set
    later as ``target["key"] = ...``."""
    keys: set[str] = set()
    for node in ast.walk(ast.parse((ROOT / path).read_text(encoding="utf-8"))):
        if not isinstance(node, ast.Assign):
            continue
        for t in node.targets:
            if isinstance(t, ast.Name) and t.id == target and isinstance(node.value, ast.Dict):
                keys |= {k.value for k in node.value.keys if isinstance(k, ast.Constant)}
            if (isinstance(t, ast.Subscript) and isinstance(t.value, ast.Name)
                    and t.value.id == target and isinstance(t.slice, ast.Constant)):
                keys.add(t.slice.value)
    return keys


def test_fly_summary_keys() -> None:
    same(table("fly-indices"), _dict_keys("quadsil/commands/fly.py", "summary"),
         "fly indices.json")


def test_vehicle_manifest_keys() -> None:
    same(table("vehicle-manifest"), _dict_keys("quadsil/runtime/vehicle_run.py", "manifest"),
         "vehicle manifest.json")


def test_vehicle_log_columns(tmp_path) -> None:
    from quadsil.runtime import vehicle_run as vehicle

    tables = {"steps": vehicle.STEP_COLUMNS, "mag": vehicle.MAG_COLUMNS,
              "baro": vehicle.BARO_COLUMNS, "gps": vehicle.GPS_COLUMNS}
    for name, columns in tables.items():
        t = vehicle._Table(tmp_path, name, columns, rows=4)
        t.add(np.zeros(len(columns)))
        t.flush()
        with np.load(tmp_path / f"{name}_00000.npz") as z:
            assert sorted(z.files) == ["columns", "data"]
            written = [str(c) for c in z["columns"]]
            assert z["data"].shape == (1, len(columns))
        same(table(f"vehicle-{name}"), written, f"vehicle {name}_*.npz")


def test_montecarlo_columns() -> None:
    from quadsil.runtime.montecarlo import COLUMNS

    same(table("montecarlo"), COLUMNS, "montecarlo runs.csv")


def test_vary_fields_and_disturbance_axes() -> None:
    from quadsil.sim.campaign import FIELDS

    text = DOC.read_text(encoding="utf-8")
    for field in FIELDS:
        assert f"| `{field}` |" in text, f"--vary field {field} undocumented"
    from quadsil.vehicle.disturbances import MAX_TERMS

    assert f"At most **{MAX_TERMS} terms" in text


def test_linked_from_docs_readme() -> None:
    assert "(formats.md)" in (ROOT / "docs" / "README.md").read_text(encoding="utf-8")
