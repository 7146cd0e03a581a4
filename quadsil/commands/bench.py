"""``quadsil bench <name>``: benchmark commands (not timed tests).

Each benchmark lives in ``quadsil/benchmarks/<name>.py`` and exposes ``add_parser(sub)``
(registering ``quadsil bench <name>`` and its ``func``). Every benchmark prints its figures,
and with ``--json FILE`` writes them as one JSON object.
"""

from __future__ import annotations

import argparse

from quadsil.commands import add_parsers

BENCHMARKS = ("sim", "hil", "sil", "fly", "estimator", "batch", "swarm", "latency", "soak",
              "plugin", "px4_lockstep", "step", "wake")


def add_parser(sub: argparse._SubParsersAction) -> None:
    parser = sub.add_parser("bench", help="run a benchmark and print its figures")
    bench_sub = parser.add_subparsers(dest="benchmark", metavar="BENCHMARK", required=True)
    add_parsers(bench_sub, "quadsil.benchmarks", BENCHMARKS)
