"""`python -m dream.faults.relay`: a TCP relay that holds back and loses traffic, in place of tc netem.

The kernel on these machines has no netem qdisc, so the impairment is made in user space on the
network path itself: robot k's Zenoh client connects to this relay (on its veth's host-side
address) instead of the router, and every byte it sends or receives is held back here.

- delay: each chunk read from one side is written to the other `delay_ms` +- `jitter_ms` later
  (uniform, as netem's default), never before the chunk ahead of it: a TCP stream stays in order.
- loss: Zenoh here sends every message reliably over TCP, where a lost segment is not a hole in
  the stream but a retransmission: with probability `loss` a chunk is "lost" and arrives one
  retransmission timeout (`rto_ms`) late, holding up everything behind it, as TCP's head-of-line
  blocking does. (Real datagram loss would need the scans to be published best-effort over a
  `udp/` link; the bus publishes everything reliably, so no UDP link would carry them.)

It starts as a plain relay; SIGUSR1 turns the impairment on (the scenario's `netem` fault), or
`--on` from the start, and SIGUSR2 off again (`clear`: the network recovers). SIGINT/SIGTERM stop it and write what it did to `--stats` (JSON).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import random
import signal
import statistics
import time


class Impairment:
    def __init__(self, delay_ms: float, jitter_ms: float, loss: float, rto_ms: float, seed: int, on: bool) -> None:
        self.delay, self.jitter, self.loss, self.rto = delay_ms / 1e3, jitter_ms / 1e3, loss, rto_ms / 1e3
        self.rng = random.Random(seed)
        self.on = on
        self.on_since: float | None = time.monotonic() if on else None
        self.off_since: float | None = None
        self.chunks = 0
        self.bytes = 0
        self.impaired = 0
        self.lost = 0
        self.held_ms: list[float] = []  # how long each impaired chunk was held (queueing included)

    def hold(self) -> tuple[float, bool]:
        """Seconds to hold the next chunk (before keeping order), and whether it was lost once."""
        if not self.on:
            return 0.0, False
        lost = self.rng.random() < self.loss
        return max(0.0, self.delay + self.rng.uniform(-self.jitter, self.jitter)) + (self.rto if lost else 0.0), lost

    def stats(self) -> dict:
        held = sorted(self.held_ms)
        pick = (lambda q: round(held[min(len(held) - 1, int(q * len(held)))], 2)) if held else (lambda q: None)
        return {
            "impaired_since_mono": self.on_since,
            "cleared_at_mono": self.off_since,
            "chunks": self.chunks,
            "bytes": self.bytes,
            "impaired_chunks": self.impaired,
            "lost_chunks": self.lost,
            "loss_fraction": round(self.lost / self.impaired, 4) if self.impaired else None,
            "held_ms": {
                "mean": round(statistics.fmean(held), 2) if held else None,
                "p05": pick(0.05),
                "p50": pick(0.5),
                "p95": pick(0.95),
                "max": held[-1] if held else None,
            },
            "settings": {
                "delay_ms": self.delay * 1e3,
                "jitter_ms": self.jitter * 1e3,
                "loss": self.loss,
                "rto_ms": self.rto * 1e3,
            },
        }


async def pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, imp: Impairment) -> None:
    """Copy one direction, each chunk released at its due time, in order."""
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[tuple[float, float, bytes | None]] = asyncio.Queue()

    async def release() -> None:
        while True:
            due, read_at, data = await queue.get()
            if data is None:
                break
            wait = due - loop.time()
            if wait > 0:
                await asyncio.sleep(wait)
            if due > read_at:
                imp.held_ms.append((loop.time() - read_at) * 1e3)
            writer.write(data)
            await writer.drain()

    sender = asyncio.create_task(release())
    last_due = 0.0
    try:
        while data := await reader.read(65536):
            now = loop.time()
            hold, lost = imp.hold()
            imp.chunks += 1
            imp.bytes += len(data)
            if imp.on:
                imp.impaired += 1
                imp.lost += lost
            last_due = max(last_due, now + hold)
            queue.put_nowait((last_due, now, data))
    except (ConnectionError, OSError):
        pass
    finally:
        queue.put_nowait((0.0, 0.0, None))
        try:
            await sender
        except (ConnectionError, OSError):
            pass
        writer.close()


async def serve(args: argparse.Namespace, imp: Impairment) -> None:
    host, port = args.listen.rsplit(":", 1)
    to_host, to_port = args.to.rsplit(":", 1)

    async def on_client(c_reader: asyncio.StreamReader, c_writer: asyncio.StreamWriter) -> None:
        try:
            s_reader, s_writer = await asyncio.open_connection(to_host, int(to_port))
        except OSError:
            c_writer.close()
            return
        await asyncio.gather(pipe(c_reader, s_writer, imp), pipe(s_reader, c_writer, imp))

    server = await asyncio.start_server(on_client, host, int(port))
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def switch_on() -> None:
        imp.on, imp.on_since = True, imp.on_since or time.monotonic()

    def switch_off() -> None:
        imp.on, imp.off_since = False, time.monotonic()

    loop.add_signal_handler(signal.SIGUSR1, switch_on)
    loop.add_signal_handler(signal.SIGUSR2, switch_off)
    async with server:
        await stop.wait()


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--listen", required=True, help="HOST:PORT to accept on")
    p.add_argument("--to", required=True, help="HOST:PORT to relay to")
    p.add_argument("--delay-ms", type=float, default=100.0)
    p.add_argument("--jitter-ms", type=float, default=20.0)
    p.add_argument("--loss", type=float, default=0.1, help="fraction of chunks retransmitted once")
    p.add_argument("--rto-ms", type=float, default=250.0, help="how late a lost chunk arrives")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--on", action="store_true", help="impair from the start (else from SIGUSR1)")
    p.add_argument("--stats", default=None, help="write what was done here (JSON) on exit")
    args = p.parse_args()
    imp = Impairment(args.delay_ms, args.jitter_ms, args.loss, args.rto_ms, args.seed, args.on)
    try:
        asyncio.run(serve(args, imp))
    finally:
        if args.stats:
            with open(args.stats, "w") as f:
                json.dump(imp.stats(), f)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
