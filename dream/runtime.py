"""What every long-running process of the fleet needs: a stop flag set by signals or by orphaning."""

from __future__ import annotations

import os
import signal
import threading


def stop_event(watch_parent: bool = True) -> threading.Event:
    """An event set on SIGINT or SIGTERM, or when the parent process dies.

    `dream run` starts its children in their own session (so that Ctrl-C reaches only it, and it
    can stop them in order); watching the parent keeps a child from outliving a killed `dream run`.
    """
    stop = threading.Event()

    def on_signal(signum: int, frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    if watch_parent and os.environ.get("DREAM_PARENT_PID"):
        parent = int(os.environ["DREAM_PARENT_PID"])

        def watch() -> None:
            while not stop.wait(0.5):
                if os.getppid() != parent:
                    stop.set()

        threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    return stop
