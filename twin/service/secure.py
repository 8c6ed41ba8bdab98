"""``twin up --secure``: per-run Zenoh credentials for every role and the router's access control (ACL).

``twin up --secure`` draws a random password for each role (:data:`ROLES`: the four nodes and ``reader`` for
outside clients), writes the router's user/password dictionary and one Zenoh JSON5 configuration per role (its
credentials, never a command line) into the run's 0700 key directory (files 0600), and gives the router an ACL
that denies by default. Each role may put only on its own keys (:data:`PUT_KEYS`); every role may subscribe and
query under ``twin/**``; the nodes may also answer queries and declare liveliness tokens on ``twin/info/**``,
``twin/alive/**`` and the zenoh.ext advanced publishers' and subscribers' ``@adv`` keys (cache, heartbeats,
detection). ``reader`` may only subscribe and query. A client without credentials, or with wrong ones, cannot
connect to the router at all.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: the roles that get credentials: the four nodes of twin up, then the outside reader
NODE_ROLES = ("sim", "infer", "monitor", "viz")
READER = "reader"
ROLES = (*NODE_ROLES, READER)
#: bytes of each generated password (hex-encoded in the files)
PASSWORD_BYTES = 24
#: the key expressions each role may put on (the zenoh.ext ``@adv`` keys below them included)
PUT_KEYS: dict[str, tuple[str, ...]] = {
    "sim": ("twin/state/**", "twin/truth/**"),
    "infer": ("twin/roller_loads/**", "twin/ring_forces/**"),
    "monitor": ("twin/health/**", "twin/alerts/**"),
    "viz": (),
    READER: (),
}
#: everything of the twin: its keys and the advanced publishers'/subscribers' ``@adv`` keys under them
TWIN_KEYS = ("twin/**", "twin/**/@adv/**")
#: where nodes may answer queries and hold liveliness tokens
SERVE_KEYS = ("twin/info/**", "twin/alive/**", "twin/**/@adv/**")
_ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable", "liveliness_token",
                 "liveliness_query", "declare_liveliness_subscriber"]
_OBSERVE = ["declare_subscriber", "query", "liveliness_query", "declare_liveliness_subscriber"]
_SERVE = ["declare_queryable", "reply", "liveliness_token"]


def _adv(keys: tuple[str, ...]) -> list[str]:
    """``keys`` plus the ``@adv`` keys under them (wildcards never match a chunk starting with ``@``)."""
    return [k for key in keys for k in (key, f"{key}/@adv/**")]


def acl(roles: tuple[str, ...] = ROLES) -> dict[str, Any]:
    """The router's access_control section: deny by default, the rules of :mod:`this module <twin.service.secure>`."""
    rules: list[dict[str, Any]] = [
        {"id": "deliver", "messages": _ALL_MESSAGES, "flows": ["egress"], "permission": "allow",
         "key_exprs": list(TWIN_KEYS)},
        {"id": "observe", "messages": _OBSERVE, "flows": ["ingress"], "permission": "allow",
         "key_exprs": list(TWIN_KEYS)},
        {"id": "serve", "messages": _SERVE, "flows": ["ingress"], "permission": "allow", "key_exprs": list(SERVE_KEYS)},
    ]
    policies = []
    for role in roles:
        ids = ["deliver", "observe", *(["serve"] if role in NODE_ROLES else [])]
        if PUT_KEYS[role]:
            rules.append({"id": f"put_{role}", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                          "key_exprs": _adv(PUT_KEYS[role])})
            ids.append(f"put_{role}")
        policies.append({"id": f"policy_{role}", "rules": ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": role, "usernames": [role]} for role in roles], "policies": policies}


@dataclass(frozen=True)
class Deployment:
    """The files of one secure run: the router's configuration and each role's client configuration."""

    router: Path
    clients: dict[str, Path]


def _write(path: Path, text: str) -> Path:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    return path


def client_config(role: str, password: str, endpoint: str) -> dict[str, Any]:
    """A Zenoh client configuration of ``role`` connecting to ``endpoint`` with its credentials."""
    return {"mode": "client", "connect": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": role, "password": password}}}}


def write_deployment(directory: Path, endpoint: str) -> Deployment:
    """Draw a password per role and write (0600, into ``directory``, which should be 0700) the router's dictionary
    and configuration (listening on ``endpoint``) and one client configuration per role."""
    directory = Path(directory)
    passwords = {role: secrets.token_hex(PASSWORD_BYTES) for role in ROLES}
    dictionary = _write(directory / "zenoh-users.txt", "".join(f"{r}:{p}\n" for r, p in passwords.items()))
    router = {"mode": "router", "listen": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}},
              "transport": {"auth": {"usrpwd": {"dictionary_file": str(dictionary)}}}, "access_control": acl()}
    clients = {role: _write(directory / f"zenoh-{role}.json5",
                            json.dumps(client_config(role, pw, endpoint), indent=2) + "\n")
               for role, pw in passwords.items()}
    return Deployment(router=_write(directory / "zenoh-router.json5", json.dumps(router, indent=2) + "\n"),
                      clients=clients)
