"""Monte Carlo campaigns: reproducible, identical on Dask, resumable, robust to dead workers."""

from __future__ import annotations

import csv
import json

import pytest

from quadsil.control.laws import ControllerKind
from quadsil.runtime.montecarlo import FAULT_KILL_RUN_ENV, read_rows, run_campaign
from quadsil.sim.campaign import (
    VarySpecError,
    draw_values,
    parse_vary_spec,
)

SPEC = "dist.amp=uniform:0.05:0.3,dist.phase=uniform:0:6.28,mass=normal:0:0.1,x0=normal:0:0.2"
INDEX_KEYS = ("x_iae", "y_iae", "z_iae", "yaw_iae", "x_ise", "z_itse")


def _by_id(rows):
    return {r["run_id"]: r for r in rows}


def test_draws_depend_only_on_seed_and_run_index():
    spec = parse_vary_spec(SPEC)
    assert draw_values(spec, 7, 3) == draw_values(spec, 7, 3)
    assert draw_values(spec, 7, 3) != draw_values(spec, 7, 4)
    assert draw_values(spec, 8, 3) != draw_values(spec, 7, 3)


@pytest.mark.parametrize(
    "text, word",
    [("mass=normal:0", "'mass'"), ("wind=uniform:0:1", "'wind'"), ("mass=beta:1:2", "'beta'"),
     ("dist.amp=uniform:1:0", "LOW <= HIGH"), ("x0=normal:0:-1", "STD"),
     ("mass=const:abc", "'abc'"), ("mass=const:1,mass=const:2", "twice"),
     ("noise.pos=const:0.1", "'noise.pos'"), ("noise.pos_m=normal:0:0.1", "'noise.pos_m'"),
     ("noise.att_rad=uniform:-0.1:0.1", "'noise.att_rad'"),
     ("noise.rate_rad_s=const:-1", "'noise.rate_rad_s'")],
)
def test_invalid_vary_specs_name_the_field(text, word):
    with pytest.raises(VarySpecError, match=word):
        parse_vary_spec(text)


def test_cli_refuses_a_bad_spec_before_anything_runs(run_cli, tmp_path):
    proc = run_cli("montecarlo", "circle", "-n", "3", "--vary", "mass=normal:0",
                   "--out", str(tmp_path / "mc"))
    assert proc.returncode == 2 and "'mass'" in proc.stderr
    assert not (tmp_path / "mc").exists()


def test_local_campaign_summary_and_resume(run_cli, tmp_path):
    out = tmp_path / "mc"
    args = ("montecarlo", "circle", "--controller", "rfbl,ismc", "-n", "6", "--vary", SPEC,
            "--seed", "5", "--workers", "2", "--chunk", "3", "--out", str(out))
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr
    assert "rfbl" in proc.stdout and "ismc" in proc.stdout and "IAE median" in proc.stdout
    rows = read_rows(out / "runs.csv")
    assert len(rows) == 12 and all(r["status"] == "completed" for r in rows)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["rfbl"]["runs"] == 6 and summary["rfbl"]["failure_rate"] == 0.0
    assert (out / "distributions.png").stat().st_size > 0
    # Interrupt half-way (drop the last rows), resume with the same command.
    kept = rows[:7]
    with (out / "runs.csv").open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(kept)
    proc = run_cli(*args)
    assert proc.returncode == 0, proc.stderr
    resumed = read_rows(out / "runs.csv")
    assert len(resumed) == 12  # nothing flown twice
    assert resumed[:7] == kept  # finished runs untouched
    original, again = _by_id(rows), _by_id(resumed)
    for run_id, row in original.items():
        for key in INDEX_KEYS:
            assert float(again[run_id][key]) == float(row[key])


def test_dask_local_cluster_gives_identical_per_run_indices(tmp_path, monkeypatch):
    distributed = pytest.importorskip("distributed")
    spec = parse_vary_spec(SPEC)
    controllers = [ControllerKind.RFBL, ControllerKind.TSC]
    local = run_campaign(tmp_path / "local", "circle", controllers, 4, spec, 11, workers=1,
                         chunk_size=2, progress=False)
    monkeypatch.setenv("NUMBA_NUM_THREADS", "1")  # for the cluster's worker processes
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host="127.0.0.1", dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        on_dask = run_campaign(tmp_path / "dask", "circle", controllers, 4, spec, 11,
                               scheduler=client, chunk_size=2, progress=False)
    a, b = _by_id(read_rows(local)), _by_id(read_rows(on_dask))
    assert set(a) == set(b) and len(a) == 8
    for run_id in a:
        for key in INDEX_KEYS:
            assert float(a[run_id][key]) == float(b[run_id][key]), (run_id, key)


def test_a_dying_worker_costs_only_its_own_runs(tmp_path, monkeypatch):
    monkeypatch.setenv(FAULT_KILL_RUN_ENV, "rfbl-000003")
    path = run_campaign(tmp_path / "mc", "circle", [ControllerKind.RFBL], 6,
                        parse_vary_spec("dist.amp=uniform:0.05:0.2"), 1, workers=2,
                        chunk_size=2, progress=False)
    rows = _by_id(read_rows(path))
    assert len(rows) == 6
    failed = sorted(k for k, r in rows.items() if r["status"].startswith("failed"))
    assert failed == ["rfbl-000002", "rfbl-000003"]  # the chunk that held run 3, after a retry
    assert all(rows[k]["status"] == "completed" for k in rows if k not in failed)


NOISE_SPEC = "noise.pos_m=uniform:0:0.02,noise.vel_m_s=const:0.05,noise.att_rad=const:0.002"


def test_sensor_noise_reproduces_from_the_seed_and_differs_between_seeds(tmp_path):
    spec = parse_vary_spec(NOISE_SPEC)
    values = draw_values(spec, 5, 0)
    assert 0.0 <= values["noise.pos_m"] <= 0.02 and values["noise.rate_rad_s"] == 0.0
    assert values["noise.seed"] == draw_values(spec, 5, 0)["noise.seed"]
    assert values["noise.seed"] != draw_values(spec, 5, 1)["noise.seed"]
    # adding noise fields leaves the other draws of a campaign as they were
    both = draw_values(parse_vary_spec(f"{SPEC},{NOISE_SPEC}"), 5, 2)
    without = draw_values(parse_vary_spec(SPEC), 5, 2)
    assert all(both[k] == v for k, v in without.items() if not k.startswith("noise."))

    def campaign(name, seed):
        path = run_campaign(tmp_path / name, "circle", [ControllerKind.RFBL], 2, spec, seed,
                            workers=1, progress=False)
        return _by_id(read_rows(path))

    first, again, other = campaign("a", 5), campaign("b", 5), campaign("c", 6)
    quiet = _by_id(read_rows(run_campaign(tmp_path / "q", "circle", [ControllerKind.RFBL], 2,
                                          parse_vary_spec(""), 5, workers=1, progress=False)))
    for run_id, row in first.items():
        assert row["status"] == "completed"
        for key in INDEX_KEYS:
            assert float(again[run_id][key]) == float(row[key])  # same seed: same noise
        assert float(other[run_id]["x_iae"]) != float(row["x_iae"])  # other seed: other noise
        assert float(quiet[run_id]["x_iae"]) != float(row["x_iae"])  # the noise acts
