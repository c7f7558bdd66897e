"""Fleet processes forked from a warm parent: torch, PyG, PyBaMM and PyBullet are imported once.

Every agent, the world and the logger used to start a fresh interpreter and import the same
libraries on its own (about 7 s of CPU each: 45 s before the 32nd agent of a fleet was live on two
cores). Instead, `dream run` starts one fork server (Python's `multiprocessing` "forkserver": a
fresh interpreter, started by fork + exec like any child) that imports `dream.warm` and then forks
a child for each process of the fleet. The imported pages stay shared, copy-on-write.

Nothing with threads is ever forked:
- `dream run` itself holds a Zenoh session (runtime threads), but it forks nothing: the fork server
  is exec'd, and the children are forked by the fork server;
- the fork server opens no Zenoh session and starts no thread (`dream.warm` pins the BLAS and OpenMP
  pools to the calling thread), and it counts its threads before every fork: a child forked from
  more than one thread exits at once with `THREADED` (`dream.warm.threads_at_fork`);
- each child opens its own session after the fork, in the command's `main`, as it would after exec.

A child runs exactly the command line it was given (`dream.cli.main` on its arguments), with its own
environment, its own session (`setsid`, as `start_new_session`) and stdout/stderr; a command that is
not a `dream` command of this interpreter (a network namespace's `ip netns exec ...` prefix) is
started by exec as before. `Forked` offers the part of `subprocess.Popen` the fleet uses.
"""

from __future__ import annotations

import multiprocessing
import os
import shlex
import signal
import subprocess
import sys
from multiprocessing import reduction
from multiprocessing.process import BaseProcess
from typing import IO

from setproctitle import setproctitle

PRELOAD = "dream.warm"
#: How a forked child that finds the fork server threaded exits (EX_SOFTWARE).
THREADED = 70


def dream_command(cmd: list[str]) -> bool:
    """Whether `cmd` is `python -m dream.cli ...` of this interpreter: the commands a child can run."""
    return cmd[:3] == [sys.executable, "-m", "dream.cli"]


class _Fd:
    """A file descriptor of this process, duplicated into the child when its arguments are sent."""

    def __init__(self, fd: int) -> None:
        self.fd = fd

    def __reduce__(self) -> tuple:
        return (_detach, (reduction.DupFd(self.fd),))


def _detach(dup: object) -> int:
    return dup.detach()  # type: ignore[attr-defined]


def _child(argv: list[str], env: dict[str, str], out: int, err: int) -> None:
    """The forked child: become the command `argv` would start (its exit status is the command's)."""
    import dream.warm

    if dream.warm.threads_at_fork > 1:
        os.write(err, f"dream: forked from a fork server with {dream.warm.threads_at_fork} threads\n".encode())
        os._exit(THREADED)
    os.setsid()
    os.dup2(out, 1)
    os.dup2(err, 2)
    for fd in {out, err} - {1, 2}:
        os.close(fd)
    sys.stdout.reconfigure(line_buffering=True)  # type: ignore[union-attr]  # a line as soon as it is written
    setproctitle(shlex.join(argv))  # what `ps` shows: the command, not the fork server's (before the
    os.environ.clear()  # environment moves: setproctitle finds its room from where the environment lies)
    os.environ.update(env)
    sys.argv = argv[2:]  # the module, then its arguments (where `python -m` would put its file path)
    from dream.cli import main

    sys.exit(main(argv[3:]))


class Forked:
    """A child of the fork server, seen as the fleet sees a `subprocess.Popen`."""

    def __init__(self, process: BaseProcess, args: list[str], stdout: IO[str] | None) -> None:
        self.process = process
        self.args = args
        self.stdout = stdout

    @property
    def pid(self) -> int:
        assert self.process.pid is not None
        return self.process.pid

    @property
    def returncode(self) -> int | None:
        return self.process.exitcode

    def poll(self) -> int | None:
        return self.process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self.process.join(timeout)
        code = self.process.exitcode
        if code is None:
            raise subprocess.TimeoutExpired(self.args, timeout or 0.0)
        return code

    def send_signal(self, sig: int) -> None:
        if self.poll() is None:  # (a pid that has exited may be someone else's by now)
            os.kill(self.pid, sig)

    def terminate(self) -> None:
        self.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)


class Zygote:
    """The fork server the fleet's processes are forked from (one per `dream run` process)."""

    def __init__(self, preload: tuple[str, ...] = (PRELOAD,)) -> None:
        """`preload`: the modules the fork server imports before its first fork; it is one per process,
        so only the first `Zygote` of a process that starts it sets them."""
        self.context = multiprocessing.get_context("forkserver")
        self.context.set_forkserver_preload(list(preload))

    def warm_up(self) -> None:
        """Start the fork server (it imports while this process goes on): a first fork waits for it."""
        from multiprocessing import forkserver

        forkserver.ensure_running()

    def start(self, cmd: list[str], env: dict[str, str], capture: bool) -> Forked:
        """Fork a child that runs the `dream` command `cmd` with `env`; `capture`: its stdout and
        stderr into one pipe (`Forked.stdout`), else into this process's."""
        assert dream_command(cmd), cmd
        read = None
        if capture:
            read, write = os.pipe()
            out = err = write
        else:
            out, err = 1, 2
        process = self.context.Process(target=_child, args=(cmd, env, _Fd(out), _Fd(err)), daemon=True)
        try:
            process.start()
        finally:
            if read is not None:
                os.close(write)
        stdout = os.fdopen(read, "r", errors="replace") if read is not None else None
        return Forked(process, cmd, stdout)
