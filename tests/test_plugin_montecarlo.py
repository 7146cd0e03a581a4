"""Monte Carlo with a plug-in controller: flown run by run through the interface, built in
each worker from its spec and parameter strings; the local pool and a Dask LocalCluster
(loopback) leave the same runs.csv, row for row."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from quadsil.runtime.montecarlo import read_rows, run_campaign
from quadsil.sim.campaign import parse_vary_spec, resolve_controllers

TESTS = str(Path(__file__).resolve().parent)  # campaign_plugins lives here, for the workers
SPEC = "dist.amp=uniform:0.05:0.5,mass=normal:0:0.1,x0=normal:0:0.2,noise.pos_m=const:0.005"
PLUGIN = "campaign_plugins:PdAccel"


@pytest.fixture
def workers_see_tests(monkeypatch):
    path = os.pathsep.join(p for p in (TESTS, os.environ.get("PYTHONPATH")) if p)
    monkeypatch.setenv("PYTHONPATH", path)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")


def test_200_plugin_runs_on_dask_equal_the_local_pool_row_for_row(tmp_path, workers_see_tests):
    distributed = pytest.importorskip("distributed")
    spec = parse_vary_spec(SPEC)
    controllers = resolve_controllers([PLUGIN], ["kp=5"])
    assert controllers[0].is_plugin and controllers[0].params == (("kp", "5"),)
    kwargs = {"chunk_size": 25, "progress": False, "duration_s": 0.2}
    local = run_campaign(tmp_path / "local", "circle", controllers, 200, spec, 3, workers=2,
                         **kwargs)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        on_dask = run_campaign(tmp_path / "dask", "circle", controllers, 200, spec, 3,
                               scheduler=client, **kwargs)
    a, b = read_rows(local), read_rows(on_dask)
    assert len(a) == 200 and a == b  # same content, same order
    assert [r["run_id"] for r in a] == [f"pdaccel-{j:06d}" for j in range(200)]
    assert all(r["status"] == "completed" and r["controller"] == "pdaccel" for r in a)
    iae = {float(r["x_iae"]) for r in a}
    assert len(iae) == 200 and all(0.0 < v < 2.0 for v in iae)  # every draw flies its own run


def test_cli_mixes_a_builtin_batch_and_a_plugin(run_cli, tmp_path, workers_see_tests):
    out = tmp_path / "mc"
    proc = run_cli("montecarlo", "circle", "--controller", f"rfbl,{PLUGIN}", "-n", "4",
                   "--controller-param", "pdaccel.observer=false", "--duration", "1",
                   "--vary", "dist.amp=uniform:0.1:1", "--workers", "1", "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    rows = read_rows(out / "runs.csv")
    assert [r["controller"] for r in rows] == ["rfbl"] * 4 + ["pdaccel"] * 4
    assert all(r["status"] == "completed" for r in rows)
    assert "pdaccel" in proc.stdout and "rfbl" in proc.stdout
    bad = run_cli("montecarlo", "circle", "--controller", "nosuch.module:Nope", "-n", "2",
                  "--out", str(tmp_path / "bad"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert "nosuch.module" in bad.stderr and not (tmp_path / "bad").exists()
