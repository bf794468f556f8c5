"""Distributed mode with authentication and access control (Zenoh user/password + ACL).

`prospect security-config DIR` writes a router config, a credentials dictionary and one client
config per role. Only the named roles may publish on the actuator keys (servo commands: the
kinematics node; lamp commands: the sequencer; the e-stop: the sequencer and the operator); a peer
without credentials cannot connect, and one with another role has those publications dropped by the
router. Start the router with `prospect router --zenoh-config DIR/router.json5` and every process
with `--zenoh-config DIR/ROLE.json5`.
"""

from __future__ import annotations

import contextlib
import json
import secrets
from dataclasses import dataclass, field
from pathlib import Path

from prospect_flow import topics
from prospect_flow.errors import ConfigError
from prospect_flow.runtime.outputs import atomic_output, check_output, output_directory

# every message kind Zenoh's ACL knows (zenoh 1.x)
ACL_MESSAGES = [
    "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
    "liveliness_token", "declare_liveliness_subscriber", "liveliness_query",
]
DEFAULT_WRITERS: dict[str, tuple[str, ...]] = {
    # commands to actuators
    topics.SERVO_COMMAND.key: ("kinematics",),
    topics.LAMP_COMMAND.key: ("sequencer",),
    topics.ESTOP.key: ("sequencer", "operator"),
    topics.ARM_COMMAND.key: ("sequencer",),
    # the rig's clock and the devices' answers: a forged first answer or clock tick is what the node
    # hosts' own checks cannot tell from a real one (runtime.node.Consistency)
    topics.CLOCK.key: ("sim",),
    topics.SPECTRUM_RAW.key: ("sim", "spectrometer"),
    topics.TOF_RANGES.key: ("sim", "tof_lamp"),
    topics.LAMP_STATE.key: ("sim", "tof_lamp"),
    topics.SERVO_STATE.key: ("sim", "servo"),
    topics.ARM_STATE.key: ("sim", "arm"),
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
                          policy: AccessPolicy | None = None, force: bool = True) -> dict[str, Path]:
    """Write router.json5, credentials.txt and ROLE.json5 for every role (all mode 0600: they hold passwords);
    returns the paths. The files appear together when all are complete; existing ones are replaced unless
    `force` is False."""
    policy = policy or AccessPolicy()
    creds = directory / "credentials.txt"
    names = {"credentials": creds, "router": directory / "router.json5",
             **{role: directory / f"{role}.json5" for role in policy.roles}}
    for path in names.values():
        check_output(path, force=force)  # before anything is written
    passwords = {role: secrets.token_urlsafe(18) for role in policy.roles}
    router_pw = secrets.token_urlsafe(18)
    contents = {
        "router": {
            "mode": "router",
            "listen": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": "router", "password": router_pw,
                                              "dictionary_file": str(creds)}}},
            "access_control": policy.acl(),
        },
        **{role: {
            "mode": "client",
            "connect": {"endpoints": [listen]},
            "scouting": {"multicast": {"enabled": False}},
            "transport": {"auth": {"usrpwd": {"user": role, "password": pw}}},
        } for role, pw in passwords.items()},
    }
    with output_directory(directory), contextlib.ExitStack() as files:
        for key, path in names.items():
            tmp = files.enter_context(atomic_output(path, force=force, private=True))
            if key == "credentials":
                tmp.write_text("".join(f"{role}:{pw}\n" for role, pw in passwords.items()))
            else:
                tmp.write_text(json.dumps(contents[key], indent=2))
    return names
