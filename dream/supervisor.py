"""The child processes of one run: started in order (the logger first), watched, and stopped in order.

The children are forked from a warm fork server (`dream.zygote`), or spawned (fork + exec of a fresh
interpreter) where a command is not one the fork server runs or `spawn="exec"` asks for it: no Zenoh
session is ever inherited. Each runs in its own session, so that a Ctrl-C reaches only `dream run`,
which then stops them in order: world and agents first (each publishes its last report), the logger
once it has everything."""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import psutil

from dream.zygote import Forked, Zygote, dream_command

log = logging.getLogger(__name__)

GRACE_S = 10.0  # for the last reports, and for the processes to exit: generous, a loaded machine is slow


#: How the children start: forked from the warm fork server, or each a fresh interpreter.
SPAWN = ("fork", "exec")
LOGGER_UP_S = 60.0  # wall seconds for the logger to come up, before anything else is started


@dataclass(frozen=True)
class Memory:
    """A process's resident memory, and its proportional share (each shared page split among its sharers)."""

    rss_mb: float
    pss_mb: float


class StartupError(RuntimeError):
    """The fleet could not start; what had started is stopped."""


class Fleet:
    """The child processes of one run."""

    def __init__(
        self, commands: dict[str, list[str]], relay: Callable[[str], None] | None = None, spawn: str = "fork"
    ) -> None:
        """`relay`: where each line the children print goes (through a progress bar, which their own
        writes to the terminal would break); without it they print to this process's stdout and stderr.
        `spawn`: `fork` (from the fork server, which starts importing now) or `exec`."""
        if spawn not in SPAWN:
            raise ValueError(f"unknown spawn {spawn!r}; choose from {SPAWN}")
        self.commands = commands
        self.relay = relay
        self.zygote = Zygote() if spawn == "fork" else None
        if self.zygote is not None:
            self.zygote.warm_up()
        self.procs: dict[str, subprocess.Popen | Forked] = {}
        self.started_at: dict[str, float] = {}
        self.relays: list[threading.Thread] = []

    def start(self, role: str) -> None:
        env = {**os.environ, "DREAM_PARENT_PID": str(os.getpid())}
        relayed = self.relay is not None
        if relayed:
            env["PYTHONUNBUFFERED"] = "1"  # a line as soon as it is written
        self.started_at[role] = time.monotonic()
        cmd = self.commands[role]
        proc: subprocess.Popen | Forked
        try:
            if self.zygote is not None and dream_command(cmd):
                proc = self.procs[role] = self.zygote.start(cmd, env, capture=relayed)
            else:
                proc = self.procs[role] = self._exec(cmd, env, relayed)
        except OSError as err:  # out of processes or memory
            raise StartupError(f"cannot start {role}: {err}") from None
        if relayed:
            thread = threading.Thread(target=self._relay, args=(proc,), name=f"relay {role}", daemon=True)
            thread.start()
            self.relays.append(thread)

    @staticmethod
    def _exec(cmd: list[str], env: dict[str, str], relayed: bool) -> subprocess.Popen:
        return subprocess.Popen(
            cmd,
            env=env,
            start_new_session=True,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE if relayed else None,  # both streams, into one
            stderr=subprocess.STDOUT if relayed else None,
            text=True,
            errors="replace",
        )

    def _relay(self, proc: subprocess.Popen | Forked) -> None:
        """Every line of `proc` to `relay`, to its end. It reads on whatever becomes of the lines (our
        stderr closed): a child whose pipe fills would block in its next log line, and the fleet with it."""
        assert proc.stdout is not None and self.relay is not None
        with proc.stdout:
            for line in proc.stdout:
                try:
                    self.relay(line.rstrip("\n"))
                except Exception:  # nowhere to say it: the line is lost, not the child
                    pass

    def join_relays(self, timeout: float = 1.0) -> None:
        """Wait (a little) for the children's last lines, once they have exited."""
        for thread in self.relays:
            thread.join(timeout)

    def start_all(self, logger_up: threading.Event, stop: threading.Event) -> None:
        """The logger, then (once it is up) the world and the agents. Ends at once, stopping what it
        started, when a child exits (the fleet cannot fly without it, and spawning on would only load
        the machine: StartupError) or at Ctrl-C (`stop`: KeyboardInterrupt)."""
        try:
            self.start("logger")
            deadline = time.monotonic() + LOGGER_UP_S
            while not logger_up.wait(0.1):
                self._check(stop)
                if time.monotonic() > deadline:
                    raise StartupError(f"the logger did not come up within {LOGGER_UP_S:.0f} s")
            for role in self.commands:
                if role != "logger":
                    self._check(stop)
                    self.start(role)
        except BaseException:
            self.terminate()
            raise

    def _check(self, stop: threading.Event) -> None:
        """Whether the start-up may go on: no Ctrl-C, and no child gone."""
        if stop.is_set():
            raise KeyboardInterrupt
        for role, proc in self.procs.items():
            if proc.poll() is not None:
                raise StartupError(f"{role} exited with code {proc.returncode} while the fleet was starting")

    def terminate(self) -> None:
        """SIGTERM to every child, then wait: one still importing dies quietly (SIGINT would print a
        traceback), one running stops as at Ctrl-C."""
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        self.wait(list(self.procs), GRACE_S)

    def memory(self) -> dict[str, Memory]:
        """The memory of each live child."""
        out = {}
        for role, proc in self.procs.items():
            try:
                info = psutil.Process(proc.pid).memory_full_info()
            except psutil.Error:
                continue
            out[role] = Memory(rss_mb=info.rss / 1e6, pss_mb=info.pss / 1e6)
        return out

    def agents_up(self, live: set[int]) -> bool:
        """Every agent process that is running has joined (one being restarted has not yet)."""
        return all(
            int(role.split("/")[1]) in live for role in self.procs if role.startswith("agent/") and self.alive(role)
        )

    def alive(self, role: str) -> bool:
        return role in self.procs and self.procs[role].poll() is None

    def interrupt(self, roles: list[str]) -> None:
        for role in roles:
            if self.alive(role):
                self.procs[role].send_signal(signal.SIGINT)

    def wait(self, roles: list[str], timeout: float) -> None:
        """Wait for `roles` to exit; SIGKILL whatever is left after `timeout`."""
        deadline = time.monotonic() + timeout
        for role in roles:
            proc = self.procs.get(role)
            if proc is None:
                continue
            try:
                proc.wait(max(0.0, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop in time: killing it", role)
                proc.kill()
                proc.wait()
