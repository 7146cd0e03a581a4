"""Fill numba's on-disk cache of a fresh checkout while the first tests run (conftest.py
starts this at low priority at the session's start and stops it at its end).

A fresh clone compiles every kernel once, on first use: the offline kernels of the three
models, the batch kernel of campaigns, the offboard node's controller and observer, the
vehicle's disturbance kernel, rigid-body and air steps, both ends' HIL packers, the autopilot's
flight-core kernels. Serially, inside the tests that first need them, that is minutes of one
core; here it runs on the other core while the unit tests run. It calls what the commands call
(so the same signatures are compiled); it binds no port. With a warm cache it only loads the
cache and exits.

    python tests/warm_numba_cache.py OUT_DIR
"""

from __future__ import annotations

import sys
from pathlib import Path


def warm(out: Path) -> None:
    """In the order the test files (alphabetical) first need them: the vehicle's kernels
    (test_autopilot_*), the batch kernel (test_batch_*), the node's (test_controller_*,
    test_fly*), the offline models (test_cli_*, test_compare, ...)."""
    from quadsil.cli import build_parser, main
    from quadsil.commands import autopilot, vehicle

    # what a vehicle and an autopilot load when they are built (the kernels quadsil fly loads
    # before it forks them): disturbance, rigid-body and air steps, HIL packers; estimator,
    # attitude and rate control, allocation, the actuator packer
    vehicle.load_kernels()
    autopilot.load_kernels()
    main(["montecarlo", "circle", "-n", "2", "--duration", "0.1", "--workers", "1", "--out",
          str(out / "campaign")])
    # the offboard node quadsil fly builds while its processes start (no socket here)
    from autopilot_harness import free_instance

    from quadsil.commands import fly

    args = build_parser().parse_args(["fly", "circle", "--no-zenoh", "--no-plot", "--instance",
                                      str(free_instance()), "--out", str(out / "fly")])
    plan = fly._prepare(args)
    fly._Flight(args, plan).tel.node(plan.node_cfg).close()
    runs = [
        ["sim", "circle", "--duration", "0.05"],
        ["sim", "circle", "--duration", "0.05", "--model", "physical", "--feedforward"],
        ["sim", "circle", "--duration", "0.1", "--model", "flight"],
        *(["sim", "step", "--duration", "0.05", "--controller", c]
          for c in ("pdfl", "ismc", "tsc", "ftstc")),
    ]
    for k, argv in enumerate(runs):
        main([*argv, "--out", str(out / f"run-{k}")])


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    warm(Path(sys.argv[1]))
