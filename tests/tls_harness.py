"""A Zenoh router over mutual TLS in front of a loopback mesh, as on a vehicles' host seen
from another machine (docs/telemetry.md, "Two machines"), rehearsed on 127.0.0.1: a private CA
made with openssl, the router's certificate, and one client certificate per role."""

from __future__ import annotations

import contextlib
import shutil
from collections.abc import Iterator
from pathlib import Path

from zenoh_harness import wait_until

from quadsil.bridge.zenoh.access import OBSERVER, OPERATOR, Subjects
from quadsil.bridge.zenoh.certs import make_ca, make_cert
from quadsil.bridge.zenoh.security import ZenohSecurity
from quadsil.bridge.zenoh.session import SessionMode, free_tcp_port, open_session

HAVE_OPENSSL = shutil.which("openssl") is not None


@contextlib.contextmanager
def tls_router(directory: Path, mesh: str) -> Iterator[tuple[str, dict[str, ZenohSecurity]]]:
    """(the router's tls/127.0.0.1 endpoint, the clients' security by role): a router that
    joins ``mesh`` over loopback tcp and admits, over TLS, an ``observer`` and an
    ``operator`` by their certificates' common names (default deny)."""
    ca = make_ca(directory, "quadsil-ca")
    clients = {role: ZenohSecurity(ca[0], *make_cert(directory, ca, f"{role}-1"))
               for role in (OBSERVER, OPERATOR)}  # fmt: skip
    roles = {role: Subjects(cert_common_names=(f"{role}-1",)) for role in clients}
    router_security = ZenohSecurity(ca[0], *make_cert(directory, ca, "router"), roles=roles)
    tls = f"tls/127.0.0.1:{free_tcp_port()}"
    router = open_session(mode=SessionMode.ROUTER, listen=[tls], connect=[mesh],
                          security=router_security)  # fmt: skip
    try:
        wait_until(lambda: list(router.info.peers_zid()), 10.0, "the router joins the mesh")
        yield tls, clients
    finally:
        router.close()


def answers(vehicle) -> bool:
    """Whether the vehicle's mission service answers a status query now."""
    from quadsil.bridge.zenoh.client import NoServerError

    try:
        vehicle.status()
    except NoServerError:
        return False
    return True
