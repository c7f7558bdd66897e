"""The fork server the fleet's processes are forked from (`dream.zygote`): real forks, real commands."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import psutil

from base.runtime import free_port, wait_listening
from dream.zygote import THREADED, Zygote

ROOT = Path(__file__).resolve().parents[1]
HELP = [sys.executable, "-m", "dream.cli", "world", "--help"]


def test_a_forked_child_runs_its_command_in_its_own_session_and_shows_it_in_ps() -> None:
    """A real agent, forked: it opens its own Zenoh session, waits for a world that never answers,
    and says so in its own output; `ps` shows its command line."""
    port = free_port()
    agent = [sys.executable, "-m", "dream.cli", "agent", "--run", "alone", "--id", "0"]
    agent += ["--startup-timeout", "3", "--listen", f"tcp/127.0.0.1:{port}"]
    child = Zygote().start(agent, dict(os.environ), capture=True)
    assert child.stdout is not None
    wait_listening(port, {"agent": child})  # a session of its own, opened after the fork
    assert " ".join(psutil.Process(child.pid).cmdline()).startswith(" ".join(agent))
    assert os.getsid(child.pid) == child.pid
    out = child.stdout.read()
    assert child.wait(60) == 1, out
    assert "robot 0: no world answered within 3 s" in out, out


def forked_from(preload: tuple[str, ...]) -> tuple[int, str]:
    """Exit code and output of `dream world --help` forked from a fork server of its own that has
    imported `preload` (a process of its own: the fork server is one per process)."""
    script = (
        "import os, sys\n"
        "from dream.zygote import Zygote\n"
        f"child = Zygote({preload!r}).start({HELP!r}, dict(os.environ), capture=True)\n"
        "out = child.stdout.read()\n"
        "print(child.wait(60)); print(out)\n"
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "tests")])}
    done = subprocess.run(
        [sys.executable, "-c", script], env=env, cwd=ROOT, capture_output=True, text=True, timeout=120
    )
    code, _, out = done.stdout.partition("\n")
    assert done.returncode == 0, done.stderr
    return int(code), out


def test_a_child_forked_from_a_threaded_fork_server_refuses_to_run() -> None:
    """Forking a process that has threads leaves any lock they held locked forever in the child (Zenoh's
    runtime, a BLAS pool): the child says so and exits. The control, without the thread, runs."""
    code, out = forked_from(("dream.warm", "forked_thread"))
    assert code == THREADED and "forked from a fork server with 2 threads" in out, out
    code, out = forked_from(("dream.warm",))
    assert code == 0 and "usage: dream world" in out, out
