"""Distributed mode with authentication and access control (Zenoh user/password + ACL).

`prospect security-config DIR` writes a router config, a credentials dictionary and one client
config per role. Only the named roles may publish on the actuator keys (servo commands: the
kinematics node; lamp commands: the sequencer; the e-stop: the sequencer and the operator); a peer
without credentials cannot connect, and one with another role has those publications dropped by the
router. Start the router with `prospect router --zenoh-config DIR/router.json5` and every process
with `--zenoh-config DIR/ROLE.json5`.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass, field
from pathlib import Path

from prospect_flow import topics
from prospect_flow.errors import ConfigError

# every message kind Zenoh's ACL knows (zenoh 1.x)
ACL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
]
DEFAULT_WRITERS: dict[str, tuple[str, ...]] = {
    topics.SERVO_COMMAND.key: ("kinematics",),
    topics.LAMP_COMMAND.key: ("sequencer",),
    topics.ESTOP.key: ("sequencer", "operator"),
    topics.ARM_COMMAND.key: ("sequencer",),
}
DEFAULT_ROLES = ("kinematics", "sequencer", "operator", "sim", "servo", "tof_lamp", "spectrometer", "arm", "camera",
                 "planner", "calibrator", "annotator", "recorder", "observer")


@dataclass(frozen=True, slots=True)
class AccessPolicy:
    """Which roles may publish on which protected keys; everything else is open to every role."""

    roles: tuple[str, ...] = DEFAULT_ROLES
    writers: dict[str, tuple[str, ...]] = field(default_factory=lambda: dict(DEFAULT_WRITERS))

    def __post_init__(self) -> None:
        for key, allowed in self.writers.items():
            unknown = set(allowed) - set(self.roles)
            if unknown:
                raise ConfigError(f"security.writers.{key}: unknown role(s) {sorted(unknown)}")

    def acl(self) -> dict:
        rules = [{"id": "open", "permission": "allow", "flows": ["ingress", "egress"], "messages": ACL_MESSAGES,
                  "key_exprs": ["**", f"{topics.CONTROL_PREFIX}/**"]}]
        policies = [{"rules": ["open"], "subjects": list(self.roles)}]
        for i, (key, allowed) in enumerate(sorted(self.writers.items())):
            denied = [r for r in self.roles if r not in allowed]
            if not denied:
                continue
            rule = f"protect-{i}"
            # ingress only: a publication *from* a denied role is dropped; everyone may still receive it
            rules.append({"id": rule, "permission": "deny", "flows": ["ingress"],
                          "messages": ["put", "delete"], "key_exprs": [key]})
            policies.append({"rules": [rule], "subjects": denied})
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": [{"id": r, "usernames": [r]} for r in self.roles],
            "policies": policies,
        }


def write_security_config(directory: Path, *, listen: str = "tcp/127.0.0.1:7447",
                          policy: AccessPolicy | None = None) -> dict[str, Path]:
    """Write router.json5, credentials.txt (mode 0600) and ROLE.json5 for every role; returns the paths."""
    policy = policy or AccessPolicy()
    directory.mkdir(parents=True, exist_ok=True)
    passwords = {role: secrets.token_urlsafe(18) for role in policy.roles}
    creds = directory / "credentials.txt"
    fd = os.open(creds, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.writelines(f"{role}:{pw}\n" for role, pw in passwords.items())
    router_pw = secrets.token_urlsafe(18)
    out = {"credentials": creds}
    router = {
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"user": "router", "password": router_pw, "dictionary_file": str(creds)}}},
        "access_control": policy.acl(),
    }
    out["router"] = _write_private(directory / "router.json5", router)
    for role, pw in passwords.items():
        client = {
            "mode": "client",
            "connect": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": role, "password": pw}}},
        }
        out[role] = _write_private(directory / f"{role}.json5", client)
    return out


def _write_private(path: Path, content: dict) -> Path:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)  # holds a password
    with os.fdopen(fd, "w") as f:
        json.dump(content, f, indent=2)
    return path
