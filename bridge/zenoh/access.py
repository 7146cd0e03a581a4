"""quadsil's roles as Zenoh access-control rules (``access_control`` of a session config).

Default deny. ``observer``: subscribe to ``quadsil/**`` and receive its data, query
``quadsil/*/mission/status``. ``operator``: that, plus query ``mission/start`` and
``mission/stop`` and put on ``quadsil/*/reference/in``. The rules act on the links of the
session that holds them (a router): a peer is an observer or operator by the common name of
its TLS certificate or its Zenoh user name. Plain tcp links on the loopback interface (the
quadsil processes of this host) may do everything; anything else is denied. A denied query
gets no reply and a denied put is dropped at that session: the mission service never sees
them. A router connected to this one carries one role for every session behind it.
"""

from __future__ import annotations

import dataclasses
import socket
from collections.abc import Mapping

OBSERVER = "observer"
OPERATOR = "operator"
ROLES = (OBSERVER, OPERATOR)

_ALL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
]  # fmt: skip
_STATUS = ["quadsil/*/mission/status"]
_COMMANDS = ["quadsil/*/mission/start", "quadsil/*/mission/stop"]

#: (rule id, flows, messages, key expressions) of each role, observer's first.
_RULES = {
    OBSERVER: [
        ("subscribe", ["ingress", "egress"], ["declare_subscriber"], ["quadsil/**"]),
        ("telemetry", ["egress"], ["put"], ["quadsil/**"]),
        ("queryables", ["egress"], ["declare_queryable"], ["quadsil/**"]),
        ("status-query", ["ingress"], ["query"], _STATUS),
        ("status-reply", ["egress"], ["reply"], _STATUS),
    ],
    OPERATOR: [
        ("command-query", ["ingress"], ["query"], _COMMANDS),
        ("command-reply", ["egress"], ["reply"], _COMMANDS),
        ("reference-in", ["ingress"], ["put"], ["quadsil/*/reference/in"]),
    ],
}


@dataclasses.dataclass(frozen=True)
class Subjects:
    """Who holds a role: certificate common names and/or user names (either one suffices)."""

    cert_common_names: tuple[str, ...] = ()
    usernames: tuple[str, ...] = ()


def loopback_interfaces() -> list[str]:
    """Names of this host's loopback interfaces as Zenoh reports them (``lo``, ``lo0``)."""
    names = [name for _i, name in socket.if_nameindex() if name in ("lo", "lo0")]
    if not names:
        raise ValueError("access control: no loopback interface (lo, lo0) found")
    return names


def access_control(roles: Mapping[str, Subjects]) -> dict:
    """The ``access_control`` object granting ``roles`` (role -> Subjects) and the local
    links everything, denying the rest (module doc)."""
    rules = [
        {"id": "local-all", "permission": "allow", "flows": ["ingress", "egress"],
         "messages": _ALL_MESSAGES, "key_exprs": ["**"]},
    ]  # fmt: skip
    for role_rules in _RULES.values():
        for rule_id, flows, messages, keys in role_rules:
            rules.append({"id": rule_id, "permission": "allow", "flows": flows,
                          "messages": messages, "key_exprs": keys})  # fmt: skip
    subjects = [
        {"id": "local", "link_protocols": ["tcp"], "interfaces": loopback_interfaces()}
    ]
    policies = [{"id": "local", "rules": ["local-all"], "subjects": ["local"]}]
    for role in ROLES:
        who = roles.get(role)
        if who is None:
            continue
        ids = []
        for kind, names in (("cert_common_names", who.cert_common_names),
                            ("usernames", who.usernames)):  # fmt: skip
            for name in names:  # one subject per name: any one of them holds the role
                ids.append(f"{role}-{len(ids)}")
                subjects.append({"id": ids[-1], kind: [name]})
        if not ids:
            continue
        granted = [r[0] for r in _RULES[OBSERVER]]
        if role == OPERATOR:
            granted += [r[0] for r in _RULES[OPERATOR]]
        policies.append({"id": role, "rules": granted, "subjects": ids})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}  # fmt: skip
