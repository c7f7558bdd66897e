"""`dream bench system`: the fleet's latency, speed, real-time load and memory, beside raw Zenoh.

Everything is measured in one run on this machine, and the report carries the command and the
machine, so that ratios can be compared across machines:
- raw Zenoh round trip between two processes, next to the fleet's scan -> command latency;
- world tick time (lidar + step) for 1, 3, 8, 16 robots, in-process;
- lockstep speed (sim seconds per wall second) for 3 and 8 robots;
- real time at 10 Hz with 16 and 32 agent processes: the share of late ticks;
- agent start-up time and resident memory;
- decentralized allocation: the wall time from the start of the first round to the agreed
  assignment, at 5 and 10 robots, with each allocator (its own section of the report).
"""

from __future__ import annotations

import argparse
import json
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from base.runtime import free_port, machine
from benchmarks.report import add_docs_argument, spread, write_section
from benchmarks.rounds_alone import one_round
from protocol.session import ZenohOptions, open_session

PING, PONG = "bench/ping", "bench/pong"


def zenoh_round_trip(pings: int = 2000, size: int = 200) -> dict[str, float]:
    """Ping-pong with an echo process: two sessions, two processes, loopback TCP."""
    import zenoh  # here: `dream bench system --help` answers before it loads

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    echo = subprocess.Popen([sys.executable, "-m", "benchmarks.echo", endpoint], stdin=subprocess.DEVNULL)
    try:
        with open_session(ZenohOptions(listen=[endpoint])) as session:
            got = threading.Event()
            sub = session.declare_subscriber(PONG, lambda s: got.set())
            pub = session.declare_publisher(PING, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
            payload = bytes(size)
            deadline = time.monotonic() + 30
            while not got.is_set() and time.monotonic() < deadline:  # until the echo is up
                pub.put(payload)
                got.wait(0.1)
            rtts = []
            for _ in range(pings):
                got.clear()
                t = time.perf_counter()
                pub.put(payload)
                if got.wait(1.0):
                    rtts.append((time.perf_counter() - t) * 1e3)
            sub.undeclare()
            pub.undeclare()
    finally:
        echo.terminate()
        echo.wait()
    p50, p99 = np.percentile(rtts, [50, 99])
    return {"p50_ms": float(p50), "p99_ms": float(p99), "n": len(rtts), "lost": pings - len(rtts)}


def world_tick_ms(robots: int, ticks: int = 200) -> dict[str, float]:
    from world.core import World
    from world.scenario import generate

    arena = 10.0 if robots <= 8 else 15.0
    with World(generate(robots, 0, arena=arena)) as w:
        times = []
        for _ in range(ticks):
            t = time.perf_counter()
            w.scans()
            w.step({k: (0.3, 0.2) for k in range(robots)})
            times.append((time.perf_counter() - t) * 1e3)
    p50, p99 = np.percentile(times, [50, 99])
    return {"robots": robots, "arena": arena, "p50_ms": float(p50), "p99_ms": float(p99)}


def fleet(tmp: Path, *args: str, wall_limit: float = 900.0) -> dict:
    """One `dream run` as a user starts it; its summary. Past `wall_limit` seconds it is interrupted
    as by Ctrl-C: it stops in order and its summary says so (`ended`: interrupted)."""
    summary = tmp / f"summary-{time.time_ns()}.json"
    cmd = [
        sys.executable,
        "-m",
        "dream.cli",
        "run",
        "--quiet",
        "--out",
        str(tmp / "bench.mcap"),
        "--summary",
        str(summary),
        *args,
    ]
    with subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL) as run:
        try:
            run.wait(wall_limit)
        except subprocess.TimeoutExpired:
            run.send_signal(signal.SIGINT)
            run.wait(120)
    return json.loads(summary.read_text())


def allocation_rounds(tmp: Path, runs: int, methods: list[str]) -> dict:
    """Short missions (the first round happens at start) at 5 and 10 robots: how long each agent took
    from starting the round to agreeing, median and slowest agent per run."""
    out: dict = {}
    for robots, arena in ((5, 10), (10, 12)):
        for method in methods:
            per_run, alone = [], []
            for seed in range(runs):
                print(f"allocation: {robots} robots, {method}, seed {seed} ...", file=sys.stderr)
                r = fleet(
                    tmp,
                    "--robots",
                    str(robots),
                    "--arena",
                    str(arena),
                    "--seed",
                    str(seed),
                    "--allocator",
                    method,
                    "--max-sim-time",
                    "3",
                    "--battery-model",
                    "spm",
                )
                per_run.append(r["allocation"])
                alone.append(one_round(robots, arena, seed, method, f"tcp/127.0.0.1:{free_port()}"))
            out[f"{robots} ({method})"] = {
                "p50_ms": [a["first_agreed_ms"]["p50"] for a in per_run],
                "slowest_ms": [a["first_agreed_ms"]["p99"] for a in per_run],
                "agents": [a["first_agreed_ms"]["n"] for a in per_run],
                "agreed": [a["same_final_assignment"] for a in per_run],
                "alone_p50_ms": [a["p50"] for a in alone],
                "alone_slowest_ms": [a["p99"] for a in alone],
                "alone_agreed": [a["agreed"] for a in alone],
            }
    return out


def run(args: argparse.Namespace) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="dream-bench-"))
    results: dict = {"machine": machine(), "command": "dream bench system " + shlex.join(sys.argv[3:])}
    if "allocation" in args.parts:
        results["allocation"] = allocation_rounds(tmp, args.runs, ["gnn", "auction", "optimal"])
    if "fleet" not in args.parts:
        return results
    print("zenoh round trip ...", file=sys.stderr)
    results["zenoh_rtt"] = zenoh_round_trip()
    print("world tick ...", file=sys.stderr)
    results["world_tick"] = [world_tick_ms(n) for n in (1, 3, 8, 16)]
    results["lockstep"] = {}
    for robots in (3, 8):
        runs = []
        for seed in range(args.runs):
            print(f"lockstep {robots} robots, seed {seed} ...", file=sys.stderr)
            runs.append(fleet(tmp, "--robots", str(robots), "--seed", str(seed)))
        results["lockstep"][robots] = {
            "speed": [r["sim_time_s"] / r["world"]["wall_s"] for r in runs],
            "scan_to_command_p50_ms": [r["world"]["scan_to_command_ms"]["p50"] for r in runs],
            "scan_to_command_p99_ms": [r["world"]["scan_to_command_ms"]["p99"] for r in runs],
            "complete": [r["robots_home"] == robots and r["collisions"] == 0 for r in runs],
            "agent_rss_mb": [r["processes"]["agent_rss_mb"]["p50"] for r in runs],
            "agent_startup_s": [r["processes"]["agent_startup_s"]["p50"] for r in runs],
        }
    results["realtime"] = {}
    for model in ("dfn", "spm"):  # the battery model is most of an agent's work per tick
        for robots, arena in ((16, 15), (32, 20)):
            print(f"realtime {robots} agents, {model} batteries ...", file=sys.stderr)
            r = fleet(
                tmp,
                "--robots",
                str(robots),
                "--arena",
                str(arena),
                "--clock",
                "realtime",
                "--battery-model",
                model,
                "--max-sim-time",
                str(args.realtime_s),
            )
            results["realtime"][f"{robots} ({model})"] = {
                "ticks": r["world"]["ticks"],
                "late_ticks": r["world"]["late_ticks"],
                "late_share": r["world"]["late_ticks"] / max(1, r["world"]["ticks"]),
                "tick_p99_ms": r["world"]["tick_ms"]["p99"],
                "scan_to_command_ms": r["world"]["scan_to_command_ms"],
                "agent_rss_mb": r["processes"]["agent_rss_mb"]["p50"],
                "agent_startup_s": r["processes"]["agent_startup_s"],
            }
    return results


def allocation_markdown(r: dict) -> str:
    lines = [
        "## Decentralized allocation: time to an agreed assignment",
        "",
        f"Command: `{r['command']}`  ",
        f"Machine: {r['machine']}  ",
        "Each agent's wall time from starting the first round (when the whole team is up) to the "
        "agreed assignment; median [min-max] over runs. The world holds tick 0 until every agent follows the "
        "first plan (at most 1 s), so the round has the machine to itself; every agent of the "
        "run is one process on the same cores, and each of a round's stages waits for the last of them.",
        "*Alone*: the same round on the same layout with only the members running (one process each, "
        "a real Zenoh peer, the agent's `Allocation`; no world, logger or batteries: "
        "`benchmarks/rounds_alone.py`), run after each fleet run.",
        "",
        "| robots (allocator) | median agent ms | slowest agent ms | agents agreeing "
        "| alone: median agent ms | alone: slowest agent ms | alone: runs agreeing |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, v in r["allocation"].items():
        lines.append(
            f"| {name} | {spread(v['p50_ms'])} | {spread(v['slowest_ms'])} | "
            f"{sum(v['agreed'])}/{len(v['agreed'])} runs, {min(v['agents'])}-{max(v['agents'])} agents | "
            f"{spread(v['alone_p50_ms'])} | {spread(v['alone_slowest_ms'])} | "
            f"{sum(v['alone_agreed'])}/{len(v['alone_agreed'])} |"
        )
    lines += ["", "Target: under 100 ms for 10 robots (the slowest agent).", ""]
    return "\n".join(lines)


def markdown(r: dict) -> str:
    rtt = r["zenoh_rtt"]
    lines = [
        "## System benchmark",
        "",
        f"Command: `{r['command']}`  ",
        f"Machine: {r['machine']}  ",
        "Figures: median [min-max] over the runs of one invocation; percentiles within a run.",
        "",
        "### Latency",
        "",
        "| what | p50 ms | p99 ms |",
        "|---|---|---|",
        f"| raw Zenoh round trip, two processes, 200 B ({rtt['n']} pings) | {rtt['p50_ms']:.3f} | {rtt['p99_ms']:.3f} |",
    ]
    for n, v in r["lockstep"].items():
        lines.append(
            f"| fleet scan -> command, lockstep, {n} robots | {spread(v['scan_to_command_p50_ms'])} | "
            f"{spread(v['scan_to_command_p99_ms'])} |"
        )
    worst_p99 = max(max(v["scan_to_command_p99_ms"]) for v in r["lockstep"].values())
    lines += [
        "",
        f"scan -> command p99 / raw round trip p99 (worst run): {worst_p99 / rtt['p99_ms']:.1f}x (target: within 10x)",
        "",
        "### World tick (lidar of every robot + one step, in-process)",
        "",
        "| robots | arena m | p50 ms | p99 ms |",
        "|---|---|---|---|",
    ]
    lines += [f"| {t['robots']} | {t['arena']:.0f} | {t['p50_ms']:.2f} | {t['p99_ms']:.2f} |" for t in r["world_tick"]]
    lines += [
        "",
        "### Lockstep speed",
        "",
        "| robots | sim s per wall s | missions complete | agent RSS MB | agent start-up s |",
        "|---|---|---|---|---|",
    ]
    for n, v in r["lockstep"].items():
        lines.append(
            f"| {n} | {spread(v['speed'])} | {sum(v['complete'])}/{len(v['complete'])} | "
            f"{spread(v['agent_rss_mb'])} | {spread(v['agent_startup_s'])} |"
        )
    lines += [
        "",
        "Target: at least 5x real time for 3 robots. Every agent steps a DFN battery each tick.",
        "",
        "### Real time (10 Hz)",
        "",
        "| agents (batteries) | ticks | late ticks | late share | world tick p99 ms | scan -> command p99 ms | agent RSS MB | agent start-up s p50 / p99 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for n, v in r["realtime"].items():
        lines.append(
            f"| {n} | {v['ticks']} | {v['late_ticks']} | {100 * v['late_share']:.2f} % | {v['tick_p99_ms']:.1f} | "
            f"{v['scan_to_command_ms']['p99']:.1f} | {v['agent_rss_mb']:.0f} | "
            f"{v['agent_startup_s']['p50']:.2f} / {v['agent_startup_s']['p99']:.2f} |"
        )
    lines += ["", "Target: 32 agents with under 1 % late ticks.", ""]
    return "\n".join(lines)


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--runs", type=int, default=3, help="lockstep missions per fleet size")
    parser.add_argument(
        "--parts",
        nargs="+",
        choices=("fleet", "allocation"),
        default=["fleet", "allocation"],
        help="what to measure: the fleet (latency, speed, real time, memory) and/or the allocation rounds",
    )
    parser.add_argument("--realtime-s", type=float, default=30.0, help="sim seconds of each real-time run")
    add_docs_argument(parser, "system", "allocation-rounds")
    parser.add_argument("--json", type=Path, default=None, help="write the raw figures as JSON here")


def main(args: argparse.Namespace) -> int:
    results = run(args)
    if "fleet" in args.parts:
        report = markdown(results)
        print(report)
        if args.out:
            write_section("system", report, args.out)
    if "allocation" in args.parts:
        report = allocation_markdown(results)
        print(report)
        if args.out:
            write_section("allocation-rounds", report, args.out)
    if args.json:
        args.json.write_text(json.dumps(results, indent=2))
    return 0
