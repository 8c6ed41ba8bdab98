"""``twin up --secure``: per-run Zenoh credentials for every role and the router's access control (ACL).

``twin up --secure`` draws a random password for each role (:data:`ROLES`: the four nodes and ``reader`` for
outside clients), writes the router's user/password dictionary and one Zenoh JSON5 configuration per role (its
credentials, never a command line) into the run's 0700 key directory (files 0600), and gives the router an ACL
that denies by default. Each role may put only on its own keys (:data:`PUT_KEYS`); every role may subscribe and
query under ``twin/**``; the nodes may also answer queries and declare liveliness tokens on ``twin/info/**``,
``twin/alive/**`` and the zenoh.ext advanced publishers' and subscribers' ``@adv`` keys (cache, heartbeats,
detection). ``reader`` may only subscribe and query. A client without credentials, or with wrong ones, cannot
connect to the router at all.

With ``openssl`` on PATH the run also gets its own certificate authority and a server certificate for the loopback
address (ECDSA P-256, valid :data:`CERT_DAYS` days), the router listens on ``tls/`` and every client configuration
names the CA; without it the run stays on ``tcp/`` (authenticated and access-controlled, not encrypted).
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: the roles that get credentials: the four nodes of twin up, then the outside reader
NODE_ROLES = ("sim", "infer", "monitor", "viz")
READER = "reader"
ROLES = (*NODE_ROLES, READER)
#: days the run's certificates are valid, and the curve of their keys
CERT_DAYS = 2
CURVE = "prime256v1"
#: s the openssl calls may take
OPENSSL_TIMEOUT_S = 30.0
#: bytes of each generated password (hex-encoded in the files)
PASSWORD_BYTES = 24
#: the key expressions each role may put on and answer queries with (its cache's replies; the zenoh.ext ``@adv`` keys
#: below them included)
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
            # reply: a publisher's cache answers a recovering subscriber with samples on its own keys
            rules.append({"id": f"put_{role}", "messages": ["put", "reply"], "flows": ["ingress"],
                          "permission": "allow",
                          "key_exprs": _adv(PUT_KEYS[role])})
            ids.append(f"put_{role}")
        policies.append({"id": f"policy_{role}", "rules": ids, "subjects": [role]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": [{"id": role, "usernames": [role]} for role in roles], "policies": policies}


@dataclass(frozen=True)
class Deployment:
    """The files of one secure run: the router's configuration, each role's client configuration, the endpoint
    the router listens on (``tls/`` when certificates were made), and the CA certificate (None without TLS)."""

    router: Path
    clients: dict[str, Path]
    endpoint: str
    ca: Path | None = None


def _write(path: Path, text: str) -> Path:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    return path


def _openssl(*args: str) -> None:
    subprocess.run(["openssl", *args], check=True, capture_output=True, timeout=OPENSSL_TIMEOUT_S)


def make_certificates(directory: Path, host: str) -> tuple[Path, Path, Path] | None:
    """A new CA and a server certificate for ``host`` (an IP address) signed by it, with openssl: (CA certificate,
    server certificate, server key), all 0600 in ``directory``; None without openssl on PATH or when it fails."""
    if shutil.which("openssl") is None:
        return None
    d = Path(directory)
    ca, ca_key, cert, key, csr, ext = (d / n for n in ("ca.pem", "ca.key", "server.pem", "server.key", "server.csr",
                                                         "server.ext"))
    ec = ["-newkey", "ec", "-pkeyopt", f"ec_paramgen_curve:{CURVE}", "-nodes"]
    try:
        _openssl("req", "-x509", *ec, "-days", str(CERT_DAYS), "-subj", "/CN=twin-up-ca", "-keyout", str(ca_key),
                 "-out", str(ca))
        _openssl("req", *ec, "-subj", f"/CN={host}", "-keyout", str(key), "-out", str(csr))
        _write(ext, f"subjectAltName=IP:{host}\nbasicConstraints=critical,CA:FALSE\n"
                    "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth\n")
        _openssl("x509", "-req", "-in", str(csr), "-CA", str(ca), "-CAkey", str(ca_key), "-CAcreateserial",
                 "-days", str(CERT_DAYS), "-extfile", str(ext), "-out", str(cert))
    except (subprocess.SubprocessError, OSError):
        return None
    finally:
        for f in d.iterdir():
            f.chmod(0o600)
    ca_key.unlink()  # nothing else is signed this run
    return ca, cert, key


def client_config(role: str, password: str, endpoint: str, ca: Path | None = None) -> dict[str, Any]:
    """A Zenoh client configuration of ``role`` connecting to ``endpoint`` with its credentials (trusting ``ca``
    for a ``tls/`` endpoint)."""
    transport: dict[str, Any] = {"auth": {"usrpwd": {"user": role, "password": password}}}
    if ca is not None:
        transport["link"] = {"tls": {"root_ca_certificate": str(ca)}}
    return {"mode": "client", "connect": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}},
            "transport": transport}


def write_deployment(directory: Path, host: str, port: int, tls: bool = True) -> Deployment:
    """Draw a password per role and write (0600, into ``directory``, which should be 0700) the router's dictionary
    and configuration (listening on ``host:port``, over TLS when ``tls`` and openssl can make the certificates) and
    one client configuration per role."""
    directory = Path(directory)
    passwords = {role: secrets.token_hex(PASSWORD_BYTES) for role in ROLES}
    dictionary = _write(directory / "zenoh-users.txt", "".join(f"{r}:{p}\n" for r, p in passwords.items()))
    transport: dict[str, Any] = {"auth": {"usrpwd": {"dictionary_file": str(dictionary)}}}
    certs = make_certificates(directory, host) if tls else None
    ca = None
    if certs is not None:
        ca, cert, key = certs
        transport["link"] = {"tls": {"listen_certificate": str(cert), "listen_private_key": str(key)}}
    endpoint = f"{'tls' if certs else 'tcp'}/{host}:{port}"
    router = {"mode": "router", "listen": {"endpoints": [endpoint]}, "scouting": {"multicast": {"enabled": False}},
              "transport": transport, "access_control": acl()}
    clients = {role: _write(directory / f"zenoh-{role}.json5",
                            json.dumps(client_config(role, pw, endpoint, ca), indent=2) + "\n")
               for role, pw in passwords.items()}
    return Deployment(router=_write(directory / "zenoh-router.json5", json.dumps(router, indent=2) + "\n"),
                      clients=clients, endpoint=endpoint, ca=ca)
