"""What a Zenoh session proves and accepts across hosts: TLS files, user/password, roles.

:class:`ZenohSecurity` is read from a security file (``--zenoh-security FILE.toml``), from the
``--zenoh-tls-*`` options, or built in code; :func:`quadsil.bridge.zenoh.session.session_config`
turns it into Zenoh configuration. The file (relative paths are relative to it)::

    [tls]                      # every tls/ endpoint; mutual: both sides show a certificate
    ca = "ca.pem"              #   the CA that signed every certificate of the deployment
    cert = "host-a.pem"        #   this session's certificate (server and client use)
    key = "host-a.key"         #   its private key
    [auth]                     # optional: user/password sent on every link it opens
    user = "bob"
    password = "..."
    dictionary_file = "users.txt"  # user:password lines this session accepts (every link)
    [roles.observer]           # optional access control on this session, default deny
    cert_common_names = ["laptop-1"]
    usernames = ["alice"]      # [roles.operator] likewise

``insecure`` (``--insecure``) allows plain tcp off this host (warned once).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from quadsil.bridge.zenoh.access import ROLES, Subjects


class SecurityError(ValueError):
    """A security setting is missing, unreadable or contradictory (the message says which)."""


@dataclasses.dataclass(frozen=True)
class ZenohSecurity:
    """TLS files, user/password and roles of one session (module doc); all optional."""

    ca: Path | None = None
    cert: Path | None = None
    key: Path | None = None
    user: str | None = None
    password: str | None = None
    dictionary_file: Path | None = None
    roles: Mapping[str, Subjects] = dataclasses.field(default_factory=dict)
    insecure: bool = False

    def __post_init__(self) -> None:
        given = {n: getattr(self, n) for n in ("ca", "cert", "key")}
        if any(v is not None for v in given.values()):
            missing = [n for n, v in given.items() if v is None]
            if missing:
                raise SecurityError(
                    "TLS needs a CA, a certificate and a key: missing "
                    + ", ".join(f"--zenoh-tls-{n} ([tls] {n})" for n in missing)
                )
        for name in ("ca", "cert", "key", "dictionary_file"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise SecurityError(f"{name} {str(path)!r} is not a readable file")
        if (self.user is None) != (self.password is None):
            raise SecurityError("[auth] needs both user and password (or neither)")
        for role, subjects in self.roles.items():
            if role not in ROLES:
                raise SecurityError(f"unknown role {role!r} (roles: {', '.join(ROLES)})")
            if not isinstance(subjects, Subjects):
                raise SecurityError(f"role {role!r}: subjects must be a Subjects")

    @property
    def tls(self) -> bool:
        """True when the session has TLS files (tls/ endpoints work)."""
        return self.ca is not None

    def with_tls(
        self, ca: Path | None = None, cert: Path | None = None, key: Path | None = None
    ) -> ZenohSecurity:
        """A copy with the TLS files that are given replaced (command-line overrides)."""
        return dataclasses.replace(
            self, ca=ca or self.ca, cert=cert or self.cert, key=key or self.key
        )


_SECTIONS = {
    "tls": ("ca", "cert", "key"),
    "auth": ("user", "password", "dictionary_file"),
}
_PATHS = {"ca", "cert", "key", "dictionary_file"}


def load_security(path: Path | str, insecure: bool = False) -> ZenohSecurity:
    """A :class:`ZenohSecurity` from a security file (module doc); SecurityError naming the
    problem (unknown section or key, wrong type, missing file)."""
    path = Path(path).resolve()
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise SecurityError(f"cannot read {path}: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SecurityError(f"{path} is not TOML: {exc}") from None
    fields: dict[str, Any] = {}
    for section, value in data.items():
        if section == "roles":
            fields["roles"] = _roles(path, value)
            continue
        if section not in _SECTIONS or not isinstance(value, dict):
            raise SecurityError(f"{path}: unknown section [{section}] (tls, auth, roles)")
        for key, item in value.items():
            if key not in _SECTIONS[section]:
                raise SecurityError(f"{path}: unknown key {key!r} in [{section}]")
            if not isinstance(item, str) or not item:
                raise SecurityError(f"{path}: [{section}] {key} must be a non-empty string")
            fields[key] = path.parent / item if key in _PATHS else item
    try:
        return ZenohSecurity(insecure=insecure, **fields)
    except SecurityError as exc:
        raise SecurityError(f"{path}: {exc}") from None


def _roles(path: Path, value: Any) -> dict[str, Subjects]:
    if not isinstance(value, dict):
        raise SecurityError(f"{path}: [roles] must hold [roles.observer] / [roles.operator]")
    roles = {}
    for role, table in value.items():
        if not isinstance(table, dict):
            raise SecurityError(f"{path}: [roles.{role}] must be a table")
        unknown = set(table) - {"cert_common_names", "usernames"}
        if unknown:
            raise SecurityError(f"{path}: unknown key {sorted(unknown)[0]!r} in [roles.{role}]")
        lists = {k: table.get(k, []) for k in ("cert_common_names", "usernames")}
        for k, names in lists.items():
            if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
                raise SecurityError(f"{path}: [roles.{role}] {k} must be a list of names")
        roles[role] = Subjects(tuple(lists["cert_common_names"]), tuple(lists["usernames"]))
    return roles
