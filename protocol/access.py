"""Who may say what in a run: Zenoh user/password credentials and access-control rules.

A secure run is a star around one Zenoh router that knows every process's password and enforces
these rules on what each one sends it (ingress). Everything the router forwards (egress) is allowed:
a process may listen to the whole run, it just cannot speak for another.

    world        scans, odometry, the clock, the mission, its truth, the goals' beacons, the radio
                 links; its report and liveliness token
    agent-<k>    robot k's commands and state (cmd_vel, pose, battery, task, status, map), its allocation
                 messages alloc/<k>, its report and token, its `ctl` queryable
    logger       its report, token and `ctl` queryable
    operator     `dream run` and the fault runner: queries (the mission, every `ctl`), nothing else

No agent hears the world's truth (`world/truth`: true poses and contacts, what a run is judged by):
the router neither takes an agent's subscription to it nor forwards it to an agent, so a robot
knows where it is only from its own sensors.

A session without a password in the router's list is refused at the handshake; a put outside the
sender's rules is dropped by the router and reaches no one. The rules name exact keys of one run
(`dream/<run>/...`), so credentials of one run are worth nothing in another.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

from protocol.keys import Keys

WORLD, LOGGER, OPERATOR = "world", "logger", "operator"
USERS_FILE = "users.txt"
ACL_FILE = "access.json5"
_SERVE = ["declare_queryable", "reply"]  # answer queries
_LISTEN = ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"]
_EVERYTHING = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]


def agent_user(k: int) -> str:
    return f"agent-{k}"


def users(robots: int) -> list[str]:
    return [WORLD, LOGGER, OPERATOR] + [agent_user(k) for k in range(robots)]


def _rule(rule_id: str, messages: list[str], keys: list[str], flow: str = "ingress", permission: str = "allow") -> dict:
    return {"id": rule_id, "messages": messages, "flows": [flow], "permission": permission, "key_exprs": keys}


def access_control(keys: Keys, robots: int, default: str = "deny") -> dict:
    """The router's `access_control` settings for a run of `robots` robots; default deny (`allow`
    only for the negative control of a fault scenario: every put that no rule names then passes)."""
    k_all = [keys.all]
    rules = [
        _rule("listen", _LISTEN, k_all),
        _rule("receive", _EVERYTHING, k_all, flow="egress"),
        _rule("ask-mission", ["query"], [keys.mission]),
        _rule(
            "world-says",
            ["put"],
            [
                keys.robots("scan"),
                keys.robots("odom"),
                keys.clock,
                keys.mission,
                keys.truth,
                keys.beacon,
                keys.radio,
                keys.report(WORLD),
            ],
        ),
        _rule("world-token", ["liveliness_token"], [keys.alive(WORLD)]),
        _rule("world-serves", _SERVE, [keys.mission, keys.ctl(WORLD)]),
        _rule("logger-says", ["put"], [keys.report(LOGGER)]),
        _rule("logger-token", ["liveliness_token"], [keys.alive(LOGGER)]),
        _rule("logger-serves", _SERVE, [keys.ctl(LOGGER)]),
        _rule("operator-asks", ["query"], [keys.ctl("**"), keys.mission]),
        _rule("truth-hidden", ["declare_subscriber"], [keys.truth], permission="deny"),
        _rule("truth-withheld", ["put"], [keys.truth], flow="egress", permission="deny"),
    ]
    subjects = [{"id": user, "usernames": [user]} for user in users(robots)]
    common = ["listen", "receive"]
    policies = [
        {"id": WORLD, "subjects": [WORLD], "rules": common + ["world-says", "world-token", "world-serves"]},
        {
            "id": LOGGER,
            "subjects": [LOGGER],
            "rules": common + ["ask-mission", "logger-says", "logger-token", "logger-serves"],
        },
        {"id": OPERATOR, "subjects": [OPERATOR], "rules": common + ["operator-asks"]},
    ]
    for k in range(robots):
        user = agent_user(k)
        rules += [
            _rule(
                f"{user}-says",
                ["put"],
                [
                    keys.cmd_vel(k),
                    keys.pose(k),
                    keys.battery(k),
                    keys.task(k),
                    keys.status(k),
                    keys.map(k),
                    keys.alloc(str(k)),
                    keys.report("agent", k),
                ],
            ),
            _rule(f"{user}-token", ["liveliness_token"], [keys.alive("agent", k)]),
            _rule(f"{user}-serves", _SERVE, [keys.ctl(f"agent/{k}")]),
        ]
        policies.append(
            {
                "id": user,
                "subjects": [user],
                "rules": common
                + ["ask-mission", f"{user}-says", f"{user}-token", f"{user}-serves", "truth-hidden", "truth-withheld"],
            }
        )
    return {"enabled": True, "default_permission": default, "rules": rules, "subjects": subjects, "policies": policies}


def write_credentials(directory: Path, keys: Keys, robots: int, default: str = "deny") -> dict[str, Path]:
    """A fresh random password per user (`<user>.password`, readable by the owner only), the router's
    list of them (`users.txt`) and its rules (`access.json5`). Returns user -> password file."""
    directory.mkdir(parents=True, exist_ok=True)
    files, lines = {}, []
    for user in users(robots):
        password = secrets.token_urlsafe(18)
        files[user] = _private(directory / f"{user}.password", password)
        lines.append(f"{user}:{password}")
    _private(directory / USERS_FILE, "\n".join(lines) + "\n")
    _private(directory / ACL_FILE, json.dumps(access_control(keys, robots, default), indent=2))
    return files


def _private(path: Path, text: str) -> Path:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    return path
