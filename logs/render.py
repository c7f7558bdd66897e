"""`dream log render RUN.mcap OUT.png`: a picture of the arena as a recorded run left it.

The world's own truth from the log (the mission, every robot's true pose at a tick, the goals truly
reached by then), drawn by `world.render`: what a camera above the arena would have seen.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from logs.stream import read_log
from logs.truth import TruthReader


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="a run's MCAP file")
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument("--tick", type=int, default=None, help="the world's tick to show (default: the last)")
    parser.add_argument(
        "--size", type=int, nargs=2, default=(960, 720), metavar=("W", "H"), help="image size in pixels"
    )


def main(args: argparse.Namespace) -> int:
    import matplotlib.image

    from world.render import render

    truth = TruthReader()
    read_log(args.path, truth.on_message)
    spec, ticks = truth.mission, sorted(truth.truths, key=lambda t: t.tick)
    if spec is None or not ticks:
        print(f"dream log render: {args.path} holds no mission or no world truth to draw", file=sys.stderr)
        return 1
    shown = [t for t in ticks if args.tick is None or t.tick <= args.tick]
    if not shown:
        print(f"dream log render: the log's first tick is {ticks[0].tick}", file=sys.stderr)
        return 1
    at = shown[-1]
    reached = {g for t in shown for g in t.goal if g >= 0}
    image = render(spec, list(zip(at.x, at.y, at.yaw)), sorted(reached), tuple(args.size))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    matplotlib.image.imsave(args.out, image)
    print(f"{args.out}: tick {at.tick} ({at.stamp:.1f} s sim), {len(at.x)} robots, {len(reached)} goals reached")
    return 0
