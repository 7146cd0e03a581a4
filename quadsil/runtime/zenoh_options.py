"""The Zenoh telemetry options shared by the commands, and what they turn into.

``--zenoh [ENDPOINT]`` and ``--telemetry-rate TOPIC=HZ`` on a parser; the topic rates a
process publishes at once those options are applied; the items handed on to a child process;
the process's Zenoh session for ``--zenoh``; the topic rates of the offboard mission service
(``quadsil up --missions zenoh``, the soak benchmark).
"""

from __future__ import annotations

import argparse

from quadsil.runtime.errors import UsageError

#: Topics of the offboard mission service in ``up --missions zenoh``.
MISSION_RATES = {"reference": 50.0, "setpoint": 50.0, "tracking": 50.0, "truth": 0.0,
                 "state": 0.0, "status": 0.0, "actuators": 0.0}


def add_zenoh_argument(p: argparse.ArgumentParser) -> None:
    """``--zenoh [ENDPOINT]``: publish telemetry over Zenoh (loopback unless told otherwise)."""
    p.add_argument(
        "--zenoh", nargs="?", const="", default=None, metavar="ENDPOINT",
        help="publish telemetry on Zenoh (quadsil/v<I>/...); without ENDPOINT listen on "
             "tcp/127.0.0.1:7447 or join the session there, with it connect to it",
    )  # fmt: skip
    add_telemetry_rate_argument(p)


def add_telemetry_rate_argument(p: argparse.ArgumentParser) -> None:
    """``--telemetry-rate TOPIC=HZ`` (repeatable): a topic's Zenoh rate on simulated time."""
    p.add_argument(
        "--telemetry-rate", action="append", default=[], metavar="TOPIC=HZ",
        help="Zenoh rate of one topic (truth, state, status, reference, setpoint, tracking, "
             "actuators; 0 turns it off; default 50 Hz, status 10 Hz); repeatable",
    )  # fmt: skip


def telemetry_rates(args: argparse.Namespace, base: dict) -> dict:
    """This process's topic rates: ``base`` with ``--telemetry-rate`` applied to the topics it
    publishes (UsageError naming a bad item)."""
    from quadsil.bridge.zenoh.telemetry import (
        parse_rate_items,
        with_rate_overrides,
    )

    try:
        return with_rate_overrides(base, parse_rate_items(getattr(args, "telemetry_rate", [])))
    except ValueError as exc:
        raise UsageError(f"--telemetry-rate: {exc}") from None


def telemetry_rate_args(args: argparse.Namespace) -> list[str]:
    """``--telemetry-rate`` items to hand on to a child process."""
    return [a for item in getattr(args, "telemetry_rate", []) for a in ("--telemetry-rate", item)]


def open_zenoh(endpoint: str | None):
    """The process's Zenoh session for ``--zenoh`` (None: off); UsageError on a bad endpoint."""
    if endpoint is None:
        return None
    from quadsil.bridge.zenoh.session import (
        EndpointError,
        open_process_session,
    )

    try:
        return open_process_session(connect=endpoint or None)
    except EndpointError as exc:
        raise UsageError(f"--zenoh: {exc}") from None
