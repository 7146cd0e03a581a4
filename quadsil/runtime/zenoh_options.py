"""The Zenoh telemetry options shared by the commands, and what they turn into.

``--zenoh`` / ``--zenoh-connect ENDPOINT`` and ``--telemetry-rate TOPIC=HZ`` on a parser; the
topic rates a process publishes at once those options are applied; the items handed on to a
child process; the process's Zenoh session for ``--zenoh``; the topic rates of the offboard
mission service (``quadsil up --missions zenoh``, the soak benchmark). The security options,
one spelling for every command: ``--zenoh-security FILE.toml``, ``--zenoh-tls-ca/-cert/-key
FILE`` (override the file's [tls]), ``--allow-remote``, ``--insecure``; :func:`zenoh_security`
turns them into a ZenohSecurity, :func:`zenoh_security_args` hands them on to a child.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from quadsil.runtime.errors import UsageError

#: Topics of the offboard mission service in ``up --missions zenoh``.
MISSION_RATES = {"reference": 50.0, "setpoint": 50.0, "tracking": 50.0, "truth": 0.0,
                 "state": 0.0, "status": 0.0, "actuators": 0.0}


def add_zenoh_argument(p: argparse.ArgumentParser) -> None:
    """``--zenoh`` | ``--zenoh-connect ENDPOINT``: publish telemetry over Zenoh (off by
    default). Both set ``args.zenoh``: None (off), "" (the loopback mesh at 7447) or the
    endpoint to join."""
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--zenoh", nargs="?", const="", default=None, action=_ZenohSwitch, metavar="",
        help="publish telemetry on Zenoh (quadsil/v<I>/...): listen on tcp/127.0.0.1:7447 "
             "or join the session there (default: off)",
    )  # fmt: skip
    g.add_argument(
        "--zenoh-connect", dest="zenoh", type=zenoh_endpoint_syntax, default=None,
        metavar="ENDPOINT",
        help="publish telemetry on Zenoh, joining the session at ENDPOINT (a router, quadsil "
             "up, a script's peer session) instead of 7447",
    )  # fmt: skip
    add_telemetry_rate_argument(p)
    add_zenoh_security_arguments(p)


class _ZenohSwitch(argparse.Action):
    """``--zenoh`` alone; an endpoint after it is named as ``--zenoh-connect``'s."""

    def __call__(self, parser, namespace, values, option_string=None):
        if values:
            raise argparse.ArgumentError(
                self, f"takes no endpoint: write --zenoh-connect {values}")
        setattr(namespace, self.dest, "")


class RenamedOption(argparse.Action):
    """An option's old spelling, hidden from help: using it ends in one line naming the new
    one (one spelling per option across the commands)."""

    def __init__(self, option_strings, dest, new: str = "", **kwargs):
        kwargs.setdefault("nargs", "?")
        super().__init__(option_strings, dest=argparse.SUPPRESS, help=argparse.SUPPRESS,
                         **kwargs)  # fmt: skip
        self.new = new

    def __call__(self, parser, namespace, values, option_string=None):
        raise argparse.ArgumentError(self, f"is spelled {self.new} now")


def add_renamed_option(p: argparse.ArgumentParser, old: str, new: str) -> None:
    """Register ``old`` as a :class:`RenamedOption` pointing at ``new``."""
    p.add_argument(old, action=RenamedOption, new=new)


#: (option, [tls] key) of the TLS file options.
_TLS_OPTIONS = (("--zenoh-tls-ca", "ca"), ("--zenoh-tls-cert", "cert"), ("--zenoh-tls-key", "key"))


def add_zenoh_security_arguments(p: argparse.ArgumentParser) -> None:
    """The security options (module doc) in a group of their own."""
    g = p.add_argument_group("Zenoh security (endpoints off this host; docs/telemetry.md)")
    g.add_argument(
        "--zenoh-security", type=Path, default=None, metavar="FILE.toml",
        help="TLS files, user/password and roles ([tls], [auth], [roles.*])",
    )  # fmt: skip
    for option, key in _TLS_OPTIONS:
        g.add_argument(option, type=Path, default=None, metavar="FILE",
                       help=f"TLS {key} (PEM; overrides [tls] {key})")  # fmt: skip
    g.add_argument(
        "--allow-remote", action="store_true",
        help="allow endpoints not on 127.0.0.1 (tls/, to reach other machines)",
    )  # fmt: skip
    g.add_argument(
        "--insecure", action="store_true",
        help="allow plain tcp endpoints off this host (unencrypted, unauthenticated; warned)",
    )  # fmt: skip


def zenoh_security(args: argparse.Namespace):
    """The ZenohSecurity of the security options; None when none is given. UsageError
    naming the option at fault."""
    from quadsil.bridge.zenoh.security import (
        SecurityError,
        ZenohSecurity,
        load_security,
    )

    path = getattr(args, "zenoh_security", None)
    tls = {key: getattr(args, _dest(option), None) for option, key in _TLS_OPTIONS}
    tls = {k: Path(v).resolve() for k, v in tls.items() if v is not None}
    insecure = bool(getattr(args, "insecure", False))
    try:
        if path is not None:
            return load_security(path, insecure=insecure).with_tls(**tls)
        if tls or insecure:
            return ZenohSecurity(insecure=insecure, **tls)
    except SecurityError as exc:
        raise UsageError(f"--zenoh-security: {exc}" if path else str(exc)) from None
    return None


def zenoh_endpoint_syntax(text: str) -> str:
    """argparse type: a well-formed tcp/ or tls/ endpoint; where it may go (loopback, TLS) is
    checked once the options are all known (:func:`check_zenoh_endpoints`)."""
    from quadsil.bridge.zenoh.session import (
        EndpointError,
        parse_endpoint,
    )

    try:
        proto = parse_endpoint(text)[0]
    except EndpointError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    if proto not in ("tcp", "tls"):
        raise argparse.ArgumentTypeError(f"endpoint {text!r}: only tcp and tls endpoints")
    return text


def check_zenoh_endpoints(args: argparse.Namespace, *options: str):
    """The ZenohSecurity of ``args`` (or None) after checking the endpoints of ``options``
    (e.g. "--zenoh-connect") against it and ``--allow-remote``; UsageError in one line."""
    from quadsil.bridge.zenoh.session import (
        EndpointError,
        validate_endpoint,
    )

    security = zenoh_security(args)
    for option in options:
        endpoint = getattr(args, _dest(option), None)
        if endpoint:
            try:
                validate_endpoint(endpoint, bool(getattr(args, "allow_remote", False)), security)
            except EndpointError as exc:
                raise UsageError(f"{option}: {exc}") from None
    return security


def check_zenoh_reachable(args: argparse.Namespace, option: str, security) -> None:
    """UsageError in one line if nothing answers at the endpoint of ``option`` (e.g.
    "--zenoh-connect"): a peer joining an endpoint nobody serves would publish into the void
    without a word. A client session opened and closed at once; nothing when not given."""
    endpoint = getattr(args, _dest(option), None)
    if not endpoint:
        return
    import zenoh

    from quadsil.bridge.zenoh.session import (
        SessionMode,
        open_session,
        zenoh_error_text,
    )

    try:
        open_session(mode=SessionMode.CLIENT, connect=[endpoint], security=security,
                     allow_remote=bool(getattr(args, "allow_remote", False))).close()
    except zenoh.ZError as exc:
        raise UsageError(f"{option}: nothing answers at {endpoint} ({zenoh_error_text(exc)}); "
                         "start the router or session there first") from None


def zenoh_security_args(args: argparse.Namespace) -> list[str]:
    """The security options given, to hand on to a child process."""
    out: list[str] = []
    for option in ("--zenoh-security", *(o for o, _key in _TLS_OPTIONS)):
        value = getattr(args, _dest(option), None)
        if value is not None:
            out += [option, str(Path(value).resolve())]
    return out + [f for f in ("--allow-remote", "--insecure") if getattr(args, _dest(f), False)]


def _dest(option: str) -> str:
    return option[2:].replace("-", "_")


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


def open_zenoh(endpoint: str | None, args: argparse.Namespace | None = None):
    """The process's Zenoh session for ``--zenoh`` (None: off), with the security options of
    ``args`` if given; UsageError on a bad endpoint or security setting."""
    if endpoint is None:
        return None
    import zenoh

    from quadsil.bridge.zenoh.session import (
        EndpointError,
        open_process_session,
        zenoh_error_text,
    )

    security = zenoh_security(args) if args is not None else None
    allow_remote = bool(getattr(args, "allow_remote", False))
    option = "--zenoh-connect" if endpoint else "--zenoh"
    try:
        return open_process_session(
            connect=endpoint or None, allow_remote=allow_remote, security=security
        )
    except EndpointError as exc:
        raise UsageError(f"{option}: {exc}") from None
    except zenoh.ZError as exc:
        raise UsageError(f"{option}: {zenoh_error_text(exc)}") from None
