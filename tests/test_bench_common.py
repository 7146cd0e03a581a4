"""The helpers shared by the benchmarks (quadsil/benchmarks/common.py)."""

from quadsil.benchmarks.common import host_loop_s


def test_host_loop_time_grows_with_the_iterations():
    """bench fly's host-speed reference (benchmarks/common.host_loop_s) times the loop it is
    given: 200 times the iterations take longer (best of three each)."""
    short, long_ = host_loop_s(5_000), host_loop_s(1_000_000)
    assert 0.0 < short < long_
