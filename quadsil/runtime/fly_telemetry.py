"""Zenoh telemetry of ``quadsil fly``: the options, and the offboard node's publisher.

Every part of the flight publishes what it alone knows on ``quadsil/v<i>/<topic>``
(docs/telemetry.md), the same split as ``quadsil up``: the vehicle process ``truth`` and
``actuators``; the embedded autopilot ``state``, ``status`` and ``events``; the offboard node
in the fly process (:class:`FlyNode`) ``reference``, ``setpoint``, ``tracking`` and the
``mission`` events, and with PX4 SITL also ``state`` and ``status`` from the API link.

All three are peers of one loopback mesh. The fly process opens its session first: by
default on tcp/127.0.0.1:7447 (or joining the session there), on EP with ``--zenoh-listen
EP``, or connecting to EP with ``--zenoh-connect EP``; the children connect to the same
endpoint. Each process publishes from the step it already runs, after that step's answer has
gone out, through a sender thread, so a slow subscriber never slows the flight.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Iterable

from quadsil.runtime.zenoh_options import (
    add_telemetry_rate_argument,
    add_zenoh_security_arguments,
    telemetry_rate_args,
    telemetry_rates,
    zenoh_endpoint_syntax,
    zenoh_security,
    zenoh_security_args,
)

log = logging.getLogger(__name__)

#: Topics the offboard node publishes in ``quadsil fly`` (0: another process owns it).
NODE_RATES = {"truth": 0.0, "actuators": 0.0, "state": 0.0, "status": 0.0}
NODE_RATES_PX4 = {"truth": 0.0, "actuators": 0.0}
#: The children that take ``--zenoh ENDPOINT`` (names as in fly's process list).
CHILDREN = ("vehicle", "autopilot")


def endpoint_arg(text: str) -> str:
    """argparse type: a loopback tcp endpoint (bridge/zenoh/session.py's rules)."""
    from quadsil.bridge.zenoh.session import (
        EndpointError,
        validate_endpoint,
    )

    try:
        return validate_endpoint(text)
    except EndpointError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_arguments(p: argparse.ArgumentParser, security: bool = False) -> None:
    """``--no-zenoh`` | ``--zenoh-listen EP`` | ``--zenoh-connect EP`` (loopback tcp only).

    With ``security``, also the security options (zenoh_options) and tls/ endpoints, which
    the command checks with ``check_zenoh_endpoints(args, "--zenoh-listen",
    "--zenoh-connect")`` before anything starts.
    """
    ep_type = zenoh_endpoint_syntax if security else endpoint_arg
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--no-zenoh", dest="zenoh", action="store_false",
        help="no Zenoh telemetry (default: on, quadsil/v<i>/** on tcp/127.0.0.1:7447)",
    )  # fmt: skip
    g.add_argument("--zenoh-listen", type=ep_type, default=None, metavar="ENDPOINT",
                   help="listen for Zenoh sessions on ENDPOINT (tcp/127.0.0.1:PORT) "
                        "instead of 7447")
    g.add_argument("--zenoh-connect", type=ep_type, default=None, metavar="ENDPOINT",
                   help="join the Zenoh session (router, quadsil up, ...) at ENDPOINT "
                        "(tcp/127.0.0.1:PORT) instead of listening on 7447")
    add_telemetry_rate_argument(p)
    if security:
        add_zenoh_security_arguments(p)


def _flynode_class():
    """:class:`FlyNode`, defined on first use (zenoh and the node load lazily)."""
    from quadsil.bridge.zenoh import telemetry_schema as ts
    from quadsil.bridge.zenoh.offboard import TelemetryNode

    class FlyNode(TelemetryNode):
        """The fly run's offboard node; publishes nothing until :meth:`FlyTelemetry.open`
        gives it a publisher. Adds the ``mission`` events to TelemetryNode's topics."""

        def _now(self) -> float:
            s = self.last_sample
            return s.time_usec * 1e-6 if s is not None else 0.0

        #: Called once, in the step the mission's last sample is flown (``quadsil fly``
        #: starts its offline runs there).
        on_mission_done = None
        #: Called once, in the step the mission's first sample is flown (``quadsil fly
        #: --pin-cpus`` places its processes there).
        on_mission_start = None

        def _mission_step(self, sample) -> None:
            first, done = self.t0_usec is None, self.mission_done
            if first and self.on_mission_start is not None:
                self.on_mission_start()
            super()._mission_step(sample)
            if first and self.t0_usec is not None and self.publisher is not None:
                self.publisher.event(self._now(), "mission", f"{self.mission_name} running",
                                     data={"state": "running"})  # fmt: skip
            if self.mission_done and not done and self.on_mission_done is not None:
                self.on_mission_done()

        def fly(self):
            result = super().fly()
            if self.publisher is not None:
                state = "completed" if result.ok else "failed"
                text = f"{self.mission_name} {state}" + (
                    f": {result.reason}" if result.reason else "")  # fmt: skip
                sev = ts.Severity.INFO if result.ok else ts.Severity.WARNING
                self.publisher.event(self._now(), "mission", text, sev, {"state": state})
            return result

    return FlyNode


class FlyTelemetry:
    """The Zenoh side of one ``quadsil fly`` run (module doc); inert with ``--no-zenoh``.

    Use: ``tel = FlyTelemetry(args)``; ``node = tel.node(cfg, ...)`` (the offboard node);
    ``tel.open()`` before the children start; ``tel.commands(cmds)`` adds ``--zenoh EP`` to
    the vehicle's and autopilot's command lines; ``tel.close()`` after the node is done.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        from quadsil.bridge.zenoh.session import DEFAULT_ENDPOINT
        from quadsil.bridge.zenoh.telemetry_schema import vehicle_name

        self.enabled = bool(getattr(args, "zenoh", True))
        self.listen = getattr(args, "zenoh_listen", None)
        self.connect = getattr(args, "zenoh_connect", None)
        self.px4 = getattr(args, "autopilot", "embedded") == "px4"
        # the node's topics with --telemetry-rate applied (a bad item: UsageError, before
        # anything starts); the children get the items on their command lines
        self.rates = (telemetry_rates(args, NODE_RATES_PX4 if self.px4 else NODE_RATES)
                      if self.enabled else {})
        self.child_rate_args = telemetry_rate_args(args)
        # the security options, when the command has them (none: loopback tcp as ever)
        self.security = zenoh_security(args) if self.enabled else None
        self.allow_remote = bool(getattr(args, "allow_remote", False))
        self.child_args = self.child_rate_args + zenoh_security_args(args)
        self.vehicle = vehicle_name(getattr(args, "instance", 0))
        #: Where the children connect: the mesh this process is part of.
        self.endpoint = self.connect or self.listen or DEFAULT_ENDPOINT
        self.session = None
        self.publisher = None
        self._node = None

    def node(self, config, **kwargs):
        """The offboard node of the run (an OffboardNode that can publish; built before or
        after :meth:`open`)."""
        self._node = _flynode_class()(config, self.publisher, with_state=self.px4, **kwargs)
        return self._node

    def open(self) -> None:
        """Open the session and the node's publisher (no-op with ``--no-zenoh``). A session
        that cannot be opened (e.g. ``--zenoh-listen`` on a taken port) is logged and the
        flight goes on without telemetry."""
        if not self.enabled or self.session is not None:
            return
        import zenoh

        from quadsil.bridge.zenoh.session import (
            open_process_session,
            open_session,
            zenoh_error_text,
        )
        from quadsil.bridge.zenoh.telemetry import TelemetryPublisher

        kw = {"allow_remote": self.allow_remote, "security": self.security}
        try:
            if self.listen is not None:
                self.session = open_session(listen=[self.listen], **kw)
            else:
                self.session = open_process_session(connect=self.connect, **kw)
        except (zenoh.ZError, OSError, ValueError) as exc:
            log.error("Zenoh telemetry off: cannot open the session at %s: %s",
                      self.endpoint, zenoh_error_text(exc))  # fmt: skip
            self.enabled = False
            return
        # with PX4 the node also tells state and status (no embedded autopilot hook)
        self.publisher = TelemetryPublisher(self.session, self.vehicle, self.rates)
        if self._node is not None:
            self._node.publisher = self.publisher
        log.info("Zenoh telemetry: quadsil/%s/** (mesh at %s)", self.vehicle, self.endpoint)

    def commands(
        self, cmds: Iterable[tuple[str, list[str]]]
    ) -> list[tuple[str, list[str]]]:
        """``cmds`` with ``--zenoh-connect ENDPOINT`` added to the vehicle's and autopilot's."""
        out = []
        for name, cmd in cmds:
            if self.enabled and name in CHILDREN:
                cmd = [*cmd, "--zenoh-connect", self.endpoint, *self.child_args]
            out.append((name, cmd))
        return out

    def close(self) -> None:
        """Undeclare the publisher and close the session (idempotent)."""
        if self._node is not None:
            self._node.publisher = None
        if self.publisher is not None:
            self.publisher.close()
            self.publisher = None
        if self.session is not None:
            self.session.close()
            self.session = None
