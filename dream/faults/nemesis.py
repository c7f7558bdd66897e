"""`dream faults nemesis`: missions with faults drawn at random from the library, judged by the truth.

Each mission is a 3-robot goals mission on its own layout seed, with F faults drawn (by the same
seed) from the faults that a mission can fly on through: SIGKILL, restart or pause of an agent,
pause of the logger or of the world, a broken lidar, a drained battery, a flood of garbage. Each
fault strikes at a random sim time in the first part of the mission and targets its own process
(no robot is hit twice: a fault on a killed agent would only ask a dead process; and one robot at
least is not killed: seed 17 once drew three kills, and no fleet can pass that). The verdict is
the one every scenario starts from (`dream.faults.checks.common`): every goal reached exactly once
and every survivor home by the world's logged truth, no collision, nobody stranded, nothing lost.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
from tqdm import tqdm

from dream.faults.runner import fly_scenario

ROBOTS = 3
FIRST_S, LAST_S = 1.0, 8.0  # when faults strike, in sim seconds (a mission takes about 10-20)

Draw = Callable[[np.random.Generator, int], dict]  # (rng, robot) -> the fault's own fields


def _uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return round(float(rng.uniform(lo, hi)), 2)


#: faults on one robot's agent, by action
ON_A_ROBOT: dict[str, Draw] = {
    "kill": lambda rng, k: {"action": "kill", "target": f"agent/{k}"},
    "restart": lambda rng, k: {"action": "restart", "target": f"agent/{k}"},
    "pause": lambda rng, k: {"action": "pause", "target": f"agent/{k}", "seconds": _uniform(rng, 0.5, 3.0)},
    "lidar": lambda rng, k: {
        "action": "lidar",
        "robot": k,
        "mode": str(rng.choice(["nan", "inf", "zeros"])),
        "ticks": int(rng.integers(5, 30)),
    },
    "battery": lambda rng, k: {"action": "battery", "robot": k, "soc": _uniform(rng, 0.12, 0.3)},
}
#: faults on the fleet as a whole, each at most once a mission
ON_THE_FLEET: dict[str, Callable[[np.random.Generator], dict]] = {
    "pause-logger": lambda rng: {"action": "pause", "target": "logger", "seconds": _uniform(rng, 1.0, 6.0)},
    "pause-world": lambda rng: {"action": "pause", "target": "world", "seconds": _uniform(rng, 0.5, 3.0)},
    "garbage": lambda rng: {"action": "garbage", "count": int(rng.integers(500, 3000))},
}


def draw(seed: int, faults: int) -> list[dict]:
    """`faults` faults for mission `seed`, each on its own target, at random sim times."""
    rng = np.random.default_rng([seed, 0x4E3])
    kinds = [("robot", name) for name in ON_A_ROBOT] + [("fleet", name) for name in ON_THE_FLEET]
    robots = list(rng.permutation(ROBOTS))
    chosen: list[dict] = []
    fleet_used: set[str] = set()
    kills = 0
    while len(chosen) < faults:
        where, name = kinds[int(rng.integers(len(kinds)))]
        if name == "kill" and kills == ROBOTS - 1:
            continue  # one robot is left to finish the mission: a fleet with none cannot pass
        kills += name == "kill"
        if where == "robot" and robots:
            fault = ON_A_ROBOT[name](rng, int(robots.pop()))
        elif where == "fleet" and name not in fleet_used:
            fleet_used.add(name)
            fault = ON_THE_FLEET[name](rng)
        else:
            continue
        chosen.append({"at": _uniform(rng, FIRST_S, LAST_S), **fault})
    return sorted(chosen, key=lambda f: f["at"])


def mission(seed: int, faults: int) -> dict:
    """A scenario, as a TOML file would give it, for nemesis mission `seed`."""
    return {
        "description": f"nemesis: {faults} random faults",
        "check": "common",
        "mission": {"robots": ROBOTS, "seed": seed},
        "fault": draw(seed, faults),
    }


def verdict(record: dict) -> dict:
    """What the nemesis keeps of a mission: its seed, its faults, the verdict."""
    injected = [
        {k: f[k] for k in ("at", "action", "target", "robot", "mode", "ticks", "soc", "seconds", "count") if k in f}
        for f in record["faults"]
    ]
    return {"seed": record["seed"], "faults": injected, "not_injected": record["not_done"], **record["verdict"]}


def run(seeds: list[int], faults: int, progress: bool = True) -> dict:
    missions = []
    for seed in tqdm(seeds, unit="mission", disable=not progress, file=sys.stderr, desc="nemesis"):
        record = fly_scenario(mission(seed, faults), Path(f"nemesis-{seed}"), None, None, progress=False)
        missions.append(verdict(record))
    return {"missions": missions, "passed": sum(m["passed"] for m in missions), "total": len(missions)}


def main(args: argparse.Namespace) -> int:
    if args.seeds < 1 or not 1 <= args.faults <= ROBOTS + len(ON_THE_FLEET):
        raise SystemExit(f"dream faults nemesis: --seeds at least 1, --faults 1 to {ROBOTS + len(ON_THE_FLEET)}")
    out = run(list(range(args.first_seed, args.first_seed + args.seeds)), args.faults, progress=not args.quiet)
    for m in out["missions"]:
        what = ", ".join(
            " ".join(str(x) for x in (f["action"], f.get("target", f.get("robot"))) if x is not None)
            + f" at {f['at']} s"
            for f in m["faults"]
        )
        print(f"seed {m['seed']:>3}: {'passed' if m['passed'] else 'FAILED'}  ({what})")
    print(f"nemesis: {out['passed']}/{out['total']} missions passed")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(out, indent=2))
    return 0 if out["passed"] == out["total"] else 1
