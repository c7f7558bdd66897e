"""`dream log layout`: a Foxglove layout for a fleet of N robots, drawing the channels the logger writes.

A 3D panel (the scene, the shared map, every robot's scan in its own colour, the transforms), a plot
of every robot's state of charge, the fleet's task table and the log. `docs/foxglove-layout.json` is
this layout for 5 robots; a bigger fleet imports its own (Foxglove → Layouts → Import from file…).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from logs.foxglove import MAP_TOPIC, SCENE_TOPIC, robot_topic

#: matplotlib's tab10: the colours `dream log plot-map` gives the robots too
COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")


def colour(k: int) -> str:
    return COLOURS[k % len(COLOURS)]


def layout(robots: int, arena: float = 10.0) -> dict[str, Any]:
    """The layout's JSON for robots 0..robots-1 in an arena `arena` metres wide."""
    scans = {
        robot_topic(k, "scan"): {"visible": True, "pointSize": 3, "colorMode": "flat", "flatColor": colour(k)}
        for k in range(robots)
    }
    three_d = {
        "cameraState": {
            "distance": 1.6 * arena,
            "perspective": True,
            "phi": 35,
            "thetaOffset": 0,
            "target": [0, 0, 0],
            "targetOffset": [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.5,
            "far": 5000,
        },
        "followMode": "follow-none",
        "followTf": "map",
        "scene": {"enableStats": False},
        "transforms": {},
        "topics": {SCENE_TOPIC: {"visible": True}, MAP_TOPIC: {"visible": True}, **scans},
        "layers": {
            "grid": {
                "visible": True,
                "frameLocked": True,
                "label": "Grid",
                "instanceId": "grid",
                "layerId": "foxglove.Grid",
                "frameId": "map",
                "size": arena,
                "divisions": round(arena),
                "lineWidth": 1,
                "color": "#248eff40",
                "position": [0, 0, 0],
                "rotation": [0, 0, 0],
                "order": 1,
            }
        },
    }
    soc = {
        "title": "State of charge",
        "paths": [
            {
                "value": f"{robot_topic(k, 'battery')}.soc",
                "enabled": True,
                "timestampMethod": "receiveTime",
                "label": f"robot {k}",
                "color": colour(k),
            }
            for k in range(robots)
        ],
        "showXAxisLabels": True,
        "showYAxisLabels": True,
        "showLegend": True,
        "legendDisplay": "floating",
        "isSynced": True,
        "xAxisVal": "timestamp",
        "minYValue": 0,
        "maxYValue": 1,
    }
    return {
        "configById": {
            "3D!dream": three_d,
            "Plot!soc": soc,
            "Table!tasks": {"topicPath": "/fleet/tasks.robots"},
            "Log!log": {"searchTerms": [], "minLogLevel": 1, "topicToRender": "/log"},
        },
        "globalVariables": {},
        "userNodes": {},
        "playbackConfig": {"speed": 1},
        "layout": {
            "first": "3D!dream",
            "second": {
                "first": "Plot!soc",
                "second": {"first": "Table!tasks", "second": "Log!log", "direction": "column", "splitPercentage": 60},
                "direction": "column",
                "splitPercentage": 40,
            },
            "direction": "row",
            "splitPercentage": 60,
        },
    }


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robots", type=int, default=5, help="robots 0..N-1 get a scan layer and a plot line")
    parser.add_argument("--arena", type=float, default=10.0, help="arena width (m): the camera and the grid")
    parser.add_argument("--out", type=Path, default=None, help="write the layout here (default: print it)")


def main(args: argparse.Namespace) -> int:
    if args.robots < 1:
        print("dream log layout: --robots must be at least 1", file=sys.stderr)
        return 2
    text = json.dumps(layout(args.robots, args.arena), indent=2) + "\n"
    if args.out is None:
        sys.stdout.write(text)
    else:
        args.out.write_text(text)
    return 0
