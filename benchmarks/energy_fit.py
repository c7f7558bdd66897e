"""`dream bench energy`: fit the planning energy model to what the PyBaMM batteries drew, and test it.

Real fleet missions are flown (world, agents with DFN batteries, logger) with `--allocator fixed`:
robot k drives from its start to goal k (the mission's assignment is the identity) and home to its
own dock (its start). That journey is planned as straight turn-then-drive legs; the battery says
what it really drew (up to the moment the robot got home) and what waiting at home drew after.

Why `fixed` rather than `dream run`'s default allocator: with an allocator the agents choose each
robot's goal and dock, and may choose again mid-mission, so a plan made from the mission's
assignment is for a journey the robot did not drive (that bug held R^2 at 0.49). Reading the first
agreed assignment back from the summary would still miss later rounds and the wait at the start for
the first one, and would make the data depend on the energy model the agents planned with (the
previous fit). With `fixed` the planned journey is the flown one by construction.

- per_s (Wh per second of waiting) is the energy drawn at home over the time spent there;
- per_m and per_rad come from a non-negative least-squares fit of the drawn Wh on the planned
  distance and turning of the fitting missions (the time spent driving is paid for in them);
- the paper's model (E = 10 d/diag + 12.5 theta) is scaled to Wh by one least-squares factor on
  the same fitting missions, which is the most favourable reading of it.
Both are then scored on missions not used for fitting: R^2 and mean absolute error.

What the straight-leg plan misses is reported beside the score: the test journeys are split by
whether the robot drove the plan (its odometry turned at most DETOUR_RAD more than planned) or
detoured round obstacles, and the same linear form is fitted to the odometry's distance and turning.
Those use what the robot did, so they explain the score; they are not a planning model.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from allocator.energy import FITTED_PATH, PAPER_STRAIGHT, PAPER_TURN, EnergyModel, Leg, legs, paper_model
from base.runtime import machine
from benchmarks.report import add_docs_argument, write_section
from benchmarks.system import fleet
from protocol.messages import MissionSpec
from world.scenario import generate

#: A journey whose odometry turned more than this beyond the plan detoured (rad).
DETOUR_RAD = 0.5


@dataclass(frozen=True)
class Journey:
    seed: int
    robot: int
    distance_m: float  # planned
    turn_rad: float  # planned
    drawn_wh: float  # what the battery drew until the robot was home
    idle_s: float
    idle_wh: float
    flown_distance_m: float = 0.0  # odometry, for looking into what the plan misses
    flown_turn_rad: float = 0.0
    time_s: float = 0.0  # sim time at which the robot got home

    @property
    def plan(self) -> Leg:
        return Leg(self.distance_m, self.turn_rad)


def fly_missions(seeds: range, robots: int, policy: str, tmp: Path, progress: bool) -> list[Journey]:
    out = []
    for seed in tqdm(seeds, desc="missions", disable=not progress, file=sys.stderr):
        # fixed: robot k visits the goals the mission assigns it (goal k) and docks at homes[k]
        summary = fleet(tmp, "--robots", str(robots), "--seed", str(seed), "--allocator", "fixed", "--policy", policy)
        spec = generate(robots, seed)
        for r in summary["per_robot"]:
            if not r["journey"] or r["collisions"]:
                continue  # a robot that never got home, or hit something, has no clean journey
            k = r["id"]
            out.append(journey(spec, k, r))
    return out


def stops(spec: MissionSpec, k: int) -> list[tuple[float, float]]:
    """Robot k's start, the goals the fixed assignment gives it, and its home."""
    goals = [(spec.goals[g].x, spec.goals[g].y) for g, robot in enumerate(spec.assignment) if robot == k]
    return [(spec.starts[k].x, spec.starts[k].y), *goals, (spec.homes[k].x, spec.homes[k].y)]


def journey(spec: MissionSpec, k: int, r: dict) -> Journey:
    """Robot k's planned journey under the fixed assignment, and what its battery drew (`r` is its
    entry in the summary's per_robot)."""
    plan = legs(spec.starts[k].x, spec.starts[k].y, spec.starts[k].yaw, stops(spec, k)[1:])
    j, idle = r["journey"], r["idle"]
    return Journey(
        spec.seed,
        k,
        sum(leg.distance_m for leg in plan),
        sum(leg.turn_rad for leg in plan),
        j["energy_wh"],
        idle["time_s"],
        idle["energy_wh"],
        j["distance_m"],
        j["turn_rad"],
        j["time_s"],
    )


def fit(journeys: list[Journey]) -> EnergyModel:
    from scipy.optimize import nnls  # here, as below: `dream bench energy --help` answers before SciPy loads

    idle_s = sum(j.idle_s for j in journeys)
    per_s = sum(j.idle_wh for j in journeys) / idle_s if idle_s > 0 else 0.0
    a = np.array([[j.distance_m, j.turn_rad] for j in journeys])
    (per_m, per_rad), _ = nnls(a, np.array([j.drawn_wh for j in journeys]))
    return EnergyModel("fitted", float(per_m), float(per_rad), float(per_s))


def flown_fit(fit_set: list[Journey], test_set: list[Journey]) -> dict[str, float]:
    """The same form (Wh per metre and per radian) on the distance and turning the robots really drove."""
    from scipy.optimize import nnls

    (per_m, per_rad), _ = nnls(
        np.array([[j.flown_distance_m, j.flown_turn_rad] for j in fit_set]), np.array([j.drawn_wh for j in fit_set])
    )
    pred = np.array([per_m * j.flown_distance_m + per_rad * j.flown_turn_rad for j in test_set])
    return {"per_m": float(per_m), "per_rad": float(per_rad), **score(pred, np.array([j.drawn_wh for j in test_set]))}


def score(pred: np.ndarray, drawn: np.ndarray) -> dict[str, float]:
    ss_res = float(((drawn - pred) ** 2).sum())
    ss_tot = float(((drawn - drawn.mean()) ** 2).sum())
    return {
        "r2": 1 - ss_res / ss_tot,
        "mae_wh": float(np.abs(drawn - pred).mean()),
        "mean_drawn_wh": float(drawn.mean()),
    }


def build_parser(parser: argparse.ArgumentParser) -> None:
    from agents.agent import DEFAULT_POLICY, POLICIES  # here: `dream bench energy-ceiling` imports this module

    parser.add_argument("--fit-missions", type=int, default=10, help="missions to fit on (seeds 1000...)")
    parser.add_argument("--test-missions", type=int, default=30, help="missions to test on (seeds 2000...)")
    parser.add_argument("--robots", type=int, default=3, help="robots per mission")
    parser.add_argument("--policy", choices=POLICIES, default=DEFAULT_POLICY, help="navigation policy the robots fly")
    parser.add_argument(
        "--save",
        type=Path,
        default=FITTED_PATH,
        help="where to write the fitted model; by default the planning model every agent loads "
        "(allocator/fitted_energy.json), which a run replaces",
    )
    add_docs_argument(parser, "energy")
    parser.add_argument("--data", type=Path, default=None, help="also write every journey as JSON here")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def main(args: argparse.Namespace) -> int:
    command = "dream bench energy " + shlex.join(sys.argv[3:])
    tmp = Path(tempfile.mkdtemp(prefix="dream-energy-"))
    fit_set = fly_missions(range(1000, 1000 + args.fit_missions), args.robots, args.policy, tmp, not args.quiet)
    test_set = fly_missions(range(2000, 2000 + args.test_missions), args.robots, args.policy, tmp, not args.quiet)
    analyse(fit_set, test_set, args, command)
    return 0


def analyse(fit_set: list[Journey], test_set: list[Journey], args: argparse.Namespace, command: str) -> None:
    """Fit on `fit_set`, score on `test_set`, write the model (`--save`), the journeys (`--data`) and
    the report (`--write-docs`)."""
    if args.data:  # first: the missions took long, and what follows may find something it cannot fit
        args.data.write_text(
            json.dumps({"fit": [j.__dict__ for j in fit_set], "test": [j.__dict__ for j in test_set]}, indent=1)
        )
    fitted = fit(fit_set)
    paper = paper_model()
    unit = np.array([paper.leg(j.plan) for j in fit_set])
    scale = float(unit @ np.array([j.drawn_wh for j in fit_set]) / (unit @ unit))  # Wh per paper unit
    drawn = np.array([j.drawn_wh for j in test_set])
    results = {
        "fitted": score(np.array([fitted.leg(j.plan) for j in test_set]), drawn),
        "paper": score(scale * np.array([paper.leg(j.plan) for j in test_set]), drawn),
    }
    pred = np.array([fitted.leg(j.plan) for j in test_set])
    drove = np.array([j.flown_turn_rad - j.turn_rad <= DETOUR_RAD for j in test_set])
    split = {
        name: {
            "journeys": int(m.sum()),
            **(score(pred[m], drawn[m]) if m.sum() > 1 else {}),
            "extra_m": float(np.mean([j.flown_distance_m - j.distance_m for j, k in zip(test_set, m) if k]))
            if m.any()
            else 0.0,
            "extra_rad": float(np.mean([j.flown_turn_rad - j.turn_rad for j, k in zip(test_set, m) if k]))
            if m.any()
            else 0.0,
        }
        for name, m in (("drove_plan", drove), ("detoured", ~drove))
    }
    flown = flown_fit(fit_set, test_set)
    # the straight-leg fit again, on the fitting journeys that drove their plan only (if any did)
    straight = [j for j in fit_set if j.flown_turn_rad - j.turn_rad <= DETOUR_RAD]
    clean = fit(straight) if straight else None
    clean_fit: dict[str, Any] = {"journeys": len(straight)}
    if clean is not None:
        clean_pred = np.array([clean.leg(j.plan) for j in test_set])
        clean_fit |= {
            "per_m": clean.per_m,
            "per_rad": clean.per_rad,
            "all": score(clean_pred, drawn),
            "drove_plan": score(clean_pred[drove], drawn[drove]) if drove.sum() > 1 else {},
        }
    model = {
        "name": "fitted",
        "per_m": fitted.per_m,
        "per_rad": fitted.per_rad,
        "per_s": fitted.per_s,
        "unit": "Wh",
        "command": command,
        "fit_journeys": len(fit_set),
        "test_journeys": len(test_set),
        "paper_wh_per_unit": scale,
        "date": time.strftime("%Y-%m-%d"),
        "test": results,
        "diagnosis": {"detour_rad": DETOUR_RAD, "split": split, "flown_fit": flown, "fit_on_drove_plan": clean_fit},
    }
    args.save.write_text(json.dumps(model, indent=2) + "\n")
    report = "\n".join(
        [
            "## Planning energy model vs what the batteries drew",
            "",
            f"Command: `{command}`  ",
            f"Machine: {machine()}  ",
            f"Fitted on {len(fit_set)} journeys ({args.fit_missions} missions of {args.robots} robots, seeds "
            f"1000-{999 + args.fit_missions}); tested on {len(test_set)} journeys of {args.test_missions} other missions "
            f"(seeds 2000-{1999 + args.test_missions}), flown by the {args.policy} policy with `--allocator fixed`: a journey is start -> "
            "goal k -> home k, planned as straight legs; drawn is the DFN battery's Wh until the robot was home "
            "(journeys with a collision, or that never got home, are left out).",
            "",
            "| model | coefficients | R^2 (test) | MAE Wh (test) |",
            "|---|---|---|---|",
            f"| fitted (default for planning) | {fitted.per_m:.4f} Wh/m, {fitted.per_rad:.4f} Wh/rad, "
            f"{fitted.per_s * 3600:.1f} W waiting | {results['fitted']['r2']:.3f} | {results['fitted']['mae_wh']:.4f} |",
            f"| paper (10 d/diag + 12.5 theta, x {scale:.4f} Wh/unit) | one radian costs "
            f"{PAPER_TURN / PAPER_STRAIGHT * paper.distance_scale:.1f} m of driving | {results['paper']['r2']:.3f} | "
            f"{results['paper']['mae_wh']:.4f} |",
            "",
            f"Mean drawn per journey: {results['fitted']['mean_drawn_wh']:.4f} Wh. Target for the fitted model: R^2 >= 0.9.",
            "",
            "What the plan misses (these use what the robots did, so they explain the score; they are not a planning model):",
            "",
            "| test journeys | n | odometry beyond plan | fitted R^2 | fitted MAE Wh |",
            "|---|---|---|---|---|",
            *(
                f"| {label} | {split[name]['journeys']} | {split[name]['extra_m']:+.2f} m, {split[name]['extra_rad']:+.2f} rad | "
                f"{split[name].get('r2', float('nan')):.3f} | {split[name].get('mae_wh', float('nan')):.4f} |"
                for name, label in (
                    ("drove_plan", f"drove the plan (turned <= {DETOUR_RAD} rad more)"),
                    ("detoured", f"detoured (turned > {DETOUR_RAD} rad more)"),
                )
            ),
            "",
            (
                f"Fitted on the fitting journeys that drove their plan only, the straight-leg model ({clean.per_m:.4f} Wh/m, "
                f"{clean.per_rad:.4f} Wh/rad) scores R^2 {clean_fit['drove_plan'].get('r2', float('nan')):.3f} on the test "
                f"journeys that drove theirs, but {clean_fit['all']['r2']:.3f} on all of them (it does not pay for detours).  "
                if clean is not None
                else f"No fitting journey drove its plan (turned at most {DETOUR_RAD} rad more): no fit on those alone.  "
            ),
            f"The same form fitted to the odometry's distance and turning ({flown['per_m']:.4f} Wh/m, "
            f"{flown['per_rad']:.4f} Wh/rad) scores R^2 {flown['r2']:.3f} on the test journeys: the form holds, "
            "the straight-leg plan does not foresee the detours.",
        ]
    )
    print(report)
    if args.out:
        write_section("energy", report, args.out)
