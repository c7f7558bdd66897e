"""`dream log plot-map RUN.mcap OUT.png`: the fleet's final shared map with every robot's path.

Read from the raw wire channels (what the robots published), not from the Foxglove grid: the map
is merged here exactly as every listener merges it, and scored against the mission's layout when
the file holds the mission. Works on a truncated file too (a stream read).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from logs.stream import WIRE_ENCODING, read_log
from mapping.grid import FleetMap, MapError, known_free, known_occupied
from mapping.truth import score
from protocol.identity import decode_from
from protocol.messages import DecodeError, LocalMap, MissionSpec, PoseEstimate


class Replayed:
    """What plot-map needs from a run: the merged map, the paths, the mission."""

    def __init__(self) -> None:
        self.map: FleetMap | None = None
        self.paths: dict[int, list[tuple[float, float]]] = {}
        self.mission: MissionSpec | None = None
        self.rejected = 0

    def on_message(self, schema, channel, record) -> None:
        if channel.message_encoding != WIRE_ENCODING:
            return
        topic = channel.topic.rsplit("/", 1)[-1]
        if topic not in ("map", "pose", "mission"):
            return
        try:
            msg = decode_from(channel.topic, record.data)
            if isinstance(msg, LocalMap):
                self.map = self.map or FleetMap.like(msg)
                self.map.receive(msg)
            elif isinstance(msg, PoseEstimate):  # where the robots believed they were: where they mapped
                self.paths.setdefault(msg.robot, []).append((msg.x, msg.y))
            elif isinstance(msg, MissionSpec):
                self.mission = msg
        except (DecodeError, MapError):
            self.rejected += 1


def plot(run: Replayed, out: Path, title: str) -> dict:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    assert run.map is not None  # `main` plots only a run with a map
    g = run.map.spec
    logodds = run.map.logodds
    image = np.full(g.shape, 0.75)  # unknown: grey
    image[known_free(logodds)] = 1.0  # free: white
    image[known_occupied(logodds)] = 0.0  # occupied: black
    extent = (g.origin_x, g.origin_x + g.width * g.resolution, g.origin_y, g.origin_y + g.height * g.resolution)
    fig, ax = plt.subplots(figsize=(7, 7), dpi=110)
    ax.imshow(image, cmap="gray", vmin=0, vmax=1, origin="lower", extent=extent, interpolation="nearest")
    for k, path in sorted(run.paths.items()):
        xy = np.array(path)
        (line,) = ax.plot(xy[:, 0], xy[:, 1], lw=1.2, label=f"robot {k}")
        ax.plot(*xy[0], "o", color=line.get_color(), ms=6)
        ax.plot(*xy[-1], "s", color=line.get_color(), ms=6)
    result = score(logodds, run.mission, g) if run.mission is not None else {}
    scored = f"  coverage {result['coverage']:.3f}, map IoU {result['map_iou']:.3f}" if result else ""
    ax.set_title(title + scored, fontsize=9)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_aspect("equal")
    if run.paths:
        ax.legend(loc="upper right", fontsize=7, title="o start, \u25a0 end", title_fontsize=7)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, bbox_inches="tight")
    plt.close(fig)
    return result


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", type=Path, help="a run's MCAP file")
    parser.add_argument("out", type=Path, help="PNG to write")
    parser.add_argument("--json", action="store_true", help="print coverage and map IoU as JSON")


def main(args: argparse.Namespace) -> int:
    run = Replayed()
    info = read_log(args.path, run.on_message)
    if run.map is None:
        raise SystemExit(f"{args.path} holds no map messages (robot/<k>/map): a run from before mapping?")
    result = plot(run, args.out, args.path.name)
    result = {
        "out": str(args.out),
        "robots": sorted(run.paths),
        "complete_file": info.complete,
        "rejected": run.rejected,
        **result,
    }
    print(json.dumps(result) if args.json else "\n".join(f"{k}: {v}" for k, v in result.items()))
    return 0
