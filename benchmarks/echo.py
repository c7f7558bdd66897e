"""The other end of the Zenoh round-trip benchmark: answer every ping with a pong."""

from __future__ import annotations

import sys
import threading

import zenoh

from base.runtime import stop_on_signals
from benchmarks.system import PING, PONG
from protocol.session import ZenohOptions, open_session


def main(endpoint: str) -> None:
    stop: threading.Event = stop_on_signals(watch_parent=False)
    with open_session(ZenohOptions(connect=[endpoint])) as session:
        pub = session.declare_publisher(PONG, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        # Replying from the callback keeps the path as short as Zenoh allows; put is non-blocking here.
        sub = session.declare_subscriber(PING, lambda s: pub.put(s.payload))
        stop.wait()
        sub.undeclare()
        pub.undeclare()


if __name__ == "__main__":
    main(sys.argv[1])
