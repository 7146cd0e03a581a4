"""quadsil bench soak: the figures from the samples and the logs (no processes)."""

from __future__ import annotations

import pytest

from quadsil.benchmarks.soak import growth, missed_steps


def _samples(rss_mb, fds, dt_s=10.0):
    return [{"sim_s": k * dt_s, "vehicle": {"rss": int(r * 2**20), "fds": f, "threads": 11}}
            for k, (r, f) in enumerate(zip(rss_mb, fds))]


def test_growth_compares_the_largest_values_of_the_two_windows():
    # samples every 10 s to 360 s: warm-up to 120 s, baseline 120-240 s (largest 101 MB,
    # 20 FDs), end window 240-360 s (largest 111 MB, 21 FDs)
    rss = [80] * 12 + [100, 101] + [100] * 11 + [105, 111, 110] + [100] * 9
    fds = [15] * 12 + [20] * 13 + [20, 21] + [20] * 10
    g = growth(_samples(rss, fds), "vehicle", warmup_s=120.0, window_s=120.0)
    assert g["rss_base_mb"] == pytest.approx(101.0) and g["rss_end_mb"] == pytest.approx(111.0)
    assert g["rss_growth"] == pytest.approx(10.0 / 101.0)
    assert (g["fds_base"], g["fds_end"]) == (20, 21)  # a descriptor more at the end
    assert g["rss_slope_mb_per_sim_h"] > 0.0


def test_flat_process_has_no_growth_and_no_samples_give_nothing():
    g = growth(_samples([100] * 40, [20] * 40), "vehicle", 120.0, 120.0)
    assert g["rss_growth"] == 0.0 and g["fds_end"] == g["fds_base"] == 20
    assert growth([], "vehicle", 120.0, 120.0) == {}


def test_missed_steps_from_vehicle_stats_and_autopilot_log():
    log = ("... lockstep participant 'offboard client' missed its answer to the sample after "
           "t=12000 us (1.00 s of wall time): stepping on without it until it answers again "
           "(1 time(s))\n"
           "... lockstep participant 'offboard client' missed its answer to the sample after "
           "t=99000 us (1.00 s of wall time): stepping on without it until it answers again "
           "(2 time(s))\n")
    m = missed_steps({"steps": 1000, "answers": 997, "stalls": 1, "held_boot_steps": 2}, log)
    assert m["unanswered_steps"] == 3 and m["offboard_lockstep_misses"] == 2
    assert m["missed"] == 1 + 2 + 3 + 2
    clean = missed_steps({"steps": 1000, "answers": 1000, "stalls": 0, "held_boot_steps": 0}, "")
    assert clean["missed"] == 0
