"""`dream run --secure`: the fleet as a star around a Zenoh router that checks who is speaking.

The router gets a fresh password for every process of the run and the access-control rules of
`protocol.access`; every process is a client of it with its own credentials. Nobody can join
without a password from the list, and a process can publish only on its own keys: robot 1's
credentials cannot command robot 2, and only the world publishes scans. The credentials live in a
private temporary folder for the run and are removed with it.
"""

from __future__ import annotations

import argparse
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

from base.runtime import free_port, wait_listening
from protocol.access import ACL_FILE, LOGGER, OPERATOR, USERS_FILE, WORLD, agent_user, write_credentials
from protocol.keys import Keys
from protocol.session import ZenohOptions


def router_args(directory: Path, endpoint: str) -> list[str]:
    """`dream router` with the list of passwords and the rules that `write_credentials` put in `directory`."""
    return [
        "router",
        "--listen",
        endpoint,
        "--users-file",
        str(directory / USERS_FILE),
        "--access",
        str(directory / ACL_FILE),
    ]


def role_credentials(passwords: dict[str, Path], robots: int) -> dict[str, list[str]]:
    """The credential flags of each process of the fleet, by role (`world`, `logger`, `agent/<k>`)."""

    def flags(user: str) -> list[str]:
        return ["--user", user, "--password-file", str(passwords[user])]

    return {
        "world": flags(WORLD),
        "logger": flags(LOGGER),
        **{f"agent/{k}": flags(agent_user(k)) for k in range(robots)},
    }


class SecureRouter:
    """The router of one secure run, as a context manager: `with SecureRouter(run, n) as r: r.configure(cfg)`."""

    def __init__(self, run: str, robots: int, directory: Path | None = None, default: str = "deny") -> None:
        """`default`: the access rules' default permission (`allow`: a fault scenario's negative control)."""
        self.run, self.robots = run, robots
        self.default = default
        self.dir = directory
        self._made_dir = directory is None
        self.port = 0
        self.passwords: dict[str, Path] = {}
        self.proc: subprocess.Popen | None = None

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def __enter__(self) -> SecureRouter:
        if self.dir is None:
            self.dir = Path(tempfile.mkdtemp(prefix="dream-secure-"))
        self.passwords = write_credentials(self.dir, Keys(self.run), self.robots, self.default)
        self.port = free_port()
        try:
            self.start_router()
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def start_router(self) -> None:
        """Start the router on this run's endpoint with its passwords and rules: at the start, and again
        after `kill_router` (a fault scenario), when its clients reconnect to the same endpoint."""
        assert self.dir is not None  # set by `__enter__`
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dream.cli", *router_args(self.dir, self.endpoint)],
            start_new_session=True,
            stdin=subprocess.DEVNULL,
        )
        wait_listening(self.port, {"router": self.proc})

    def kill_router(self) -> None:
        """SIGKILL the router (the `kill_router` fault): every client loses its only link at once."""
        assert self.proc is not None  # started by `__enter__`
        self.proc.kill()
        self.proc.wait()

    def configure(self, cfg) -> None:
        """Make the fleet of `cfg` (a FleetConfig) clients of this router, each with its credentials."""
        cfg.endpoint = self.endpoint
        cfg.zenoh_args = ["--mode", "client"]
        cfg.role_args = role_credentials(self.passwords, self.robots)
        cfg.own_session = ZenohOptions(
            mode="client",
            listen=[],
            connect=[self.endpoint],
            user=OPERATOR,
            password_file=str(self.passwords[OPERATOR]),
        )

    def __exit__(self, *exc: object) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        if self._made_dir and self.dir is not None:
            shutil.rmtree(self.dir, ignore_errors=True)


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, help="folder for the password files (keep it private)")
    parser.add_argument("--run", required=True, help="the run id the processes will use (--run)")
    parser.add_argument("--robots", type=int, required=True, help="number of robots (one agent-<k> user each)")
    parser.add_argument("--router", default="tcp/127.0.0.1:7447", help="the router's endpoint")


def main(args: argparse.Namespace) -> int:
    """Write the files, and print the command of the router and of each process that uses them."""
    creds = role_credentials(write_credentials(args.dir, Keys(args.run), args.robots), args.robots)
    common = ["--run", args.run, "--mode", "client", "--connect", args.router]
    lines = [
        ["dream", *router_args(args.dir, args.router)],
        ["dream", "world", "--robots", str(args.robots), *common, *creds["world"]],
        ["dream", "logger", *common, *creds["logger"]],
    ]
    lines += [["dream", "agent", "--id", str(k), *common, *creds[f"agent/{k}"]] for k in range(args.robots)]
    print(f"# credentials and access rules for run {args.run!r} in {args.dir}; start the router first:")
    for line in lines:
        print(shlex.join(line))
    return 0
