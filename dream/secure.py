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

from dream.runtime import free_port, wait_listening
from protocol.access import ACL_FILE, LOGGER, OPERATOR, USERS_FILE, WORLD, agent_user, write_credentials
from protocol.keys import Keys
from protocol.session import ZenohOptions


class SecureRouter:
    """The router of one secure run, as a context manager: `with SecureRouter(run, n) as r: r.configure(cfg)`."""

    def __init__(self, run: str, robots: int, directory: Path | None = None) -> None:
        self.run, self.robots = run, robots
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
        self.passwords = write_credentials(self.dir, Keys(self.run), self.robots)
        self.port = free_port()
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dream.cli", "router", "--listen", self.endpoint,
             "--users-file", str(self.dir / USERS_FILE), "--access", str(self.dir / ACL_FILE)],
            start_new_session=True, stdin=subprocess.DEVNULL)
        try:
            wait_listening(self.port, {"router": self.proc})
        except BaseException:
            self.__exit__(None, None, None)
            raise
        return self

    def credentials(self, user: str) -> list[str]:
        return ["--user", user, "--password-file", str(self.passwords[user])]

    def configure(self, cfg) -> None:
        """Make the fleet of `cfg` (a FleetConfig) clients of this router, each with its credentials."""
        cfg.endpoint = self.endpoint
        cfg.zenoh_args = ["--mode", "client"]
        cfg.role_args = {"world": self.credentials(WORLD), "logger": self.credentials(LOGGER),
                         **{f"agent/{k}": self.credentials(agent_user(k)) for k in range(self.robots)}}
        cfg.own_session = ZenohOptions(mode="client", listen=[], connect=[self.endpoint], user=OPERATOR,
                                       password_file=str(self.passwords[OPERATOR]))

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
    files = write_credentials(args.dir, Keys(args.run), args.robots)
    common = ["--run", args.run, "--mode", "client", "--connect", args.router]
    lines = [["dream", "router", "--listen", args.router, "--users-file", str(args.dir / USERS_FILE),
              "--access", str(args.dir / ACL_FILE)],
             ["dream", "world", "--robots", str(args.robots), *common, "--user", WORLD, "--password-file", str(files[WORLD])],
             ["dream", "logger", *common, "--user", LOGGER, "--password-file", str(files[LOGGER])]]
    lines += [["dream", "agent", "--id", str(k), *common, "--user", agent_user(k), "--password-file",
               str(files[agent_user(k)])] for k in range(args.robots)]
    print(f"# credentials and access rules for run {args.run!r} in {args.dir}; start the router first:")
    for line in lines:
        print(shlex.join(line))
    return 0
