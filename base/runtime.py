"""What every long-running process of the fleet needs (a stop flag set by signals or by orphaning),
what starting one needs (a free port, and waiting until a child listens on it), and the one-line
description of this machine that every measured figure carries."""

from __future__ import annotations

import importlib.metadata
import os
import platform
import select
import signal
import socket
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Protocol

#: The thread-pool sizes of BLAS and OpenMP, read once as numpy and torch load.
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def stop_on_signals(watch_parent: bool = True) -> threading.Event:
    """Install this process's SIGINT and SIGTERM handlers (the main thread only: call it once, in a
    process's `main`): the event they set, set too when the parent process dies.

    `dream run` starts its children in their own session (so that Ctrl-C reaches only it, and it
    can stop them in order); watching the parent (`DREAM_PARENT_PID`, which need not be the parent
    the kernel knows: a forked child's is the fork server, which outlives `dream run` while children
    do) keeps a child from outliving a killed `dream run`.
    """
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if watch_parent and os.environ.get("DREAM_PARENT_PID"):
        try:
            parent = os.pidfd_open(int(os.environ["DREAM_PARENT_PID"]))  # readable once it has exited
        except ProcessLookupError:  # gone already
            stop.set()
            return stop

        def watch() -> None:
            select.select([parent], [], [])
            stop.set()

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    return stop


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket() as s:
        s.bind((host, 0))
        return s.getsockname()[1]


class Child(Protocol):
    """A child process as `subprocess.Popen` (or `dream.zygote.Forked`) shows it."""

    @property
    def returncode(self) -> int | None: ...

    def poll(self) -> int | None: ...


def wait_listening(port: int, procs: Mapping[str, Child], timeout: float = 30.0) -> None:
    """Until something accepts connections on 127.0.0.1:`port`; fails early if one of `procs` exits."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for name, proc in procs.items():
            if proc.poll() is not None:
                raise RuntimeError(f"{name} exited with {proc.returncode} before it listened on port {port}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"nothing listened on port {port} within {timeout:.0f} s")


def machine() -> str:
    cpu = next(
        (
            line.split(":", 1)[1].strip()
            for line in Path("/proc/cpuinfo").read_text().splitlines()
            if line.startswith("model name")
        ),
        platform.processor(),
    )
    zenoh_version = importlib.metadata.version("eclipse-zenoh")
    return f"{os.cpu_count()} cores, {cpu}, Python {platform.python_version()}, eclipse-zenoh {zenoh_version}"
