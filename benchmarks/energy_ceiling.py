"""`dream bench energy-ceiling`: how well can any plan made before driving predict the drawn Wh?

`dream bench energy` fits E = per_m·distance + per_rad·turning over straight legs and scores it on
one split of the missions. This reads the journeys it recorded (`--data`) and asks what the score
would be with more favourable choices, so that a shortfall can be told apart from a bad fit:

- the same form scored by cross-validation by mission over every journey (no lucky split), with
  least squares and with a robust (Huber) loss that lets the rare long detours weigh less;
- the same form on legs planned round the obstacles (shortest paths round obstacles grown by a
  margin, any-angle) instead of straight through them;
- plan-visible terms outside the form (obstacles the straight legs pass, crossings with the
  teammates' legs), fitted and scored on the same journeys: an upper bound for such terms;
- what the robot really did (odometry distance and turning, the journey's time): not plans, they
  say how much of the drawn Wh the driving explains.
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
from collections.abc import Callable
from functools import cache
from pathlib import Path

import numpy as np

from allocator.energy import fitted_model
from base.runtime import machine
from benchmarks.energy_fit import Journey, score, stops
from benchmarks.report import add_docs_argument, write_section
from mapping.grid import GridSpec
from mapping.truth import truth
from protocol.messages import MissionSpec
from world.scenario import generate, obstacle_radius

DATA = Path("benchmarks/results/energy-journeys-rtd3-turn-first.json")
PLAN_CELL = 0.1  # m; the planning grid (the map's 0.05 m cells buy nothing here)
GROWS = (0.2, 0.3, 0.4)  # m the obstacles are grown by before planning round them
FOLDS = 5

Point = tuple[float, float]
Fitter = Callable[[np.ndarray, np.ndarray], np.ndarray]


def fit_l2(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Non-negative least squares, as `dream bench energy` fits."""
    from scipy.optimize import nnls  # SciPy here and below: `--help` answers before it loads

    return nnls(a, w)[0]


def fit_huber(a: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Non-negative Huber fit, its scale 1.345 robust standard deviations of the least-squares
    residuals (the textbook constant, not tuned here)."""
    from scipy.optimize import least_squares

    c = fit_l2(a, w)
    r = a @ c - w
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r)))) or 1e-6
    return least_squares(lambda x: a @ x - w, c, loss="huber", f_scale=1.345 * sigma, bounds=(0, np.inf)).x


def cross_validate(journeys: list[Journey], features: Callable[[Journey], list[float]], fitter: Fitter) -> dict:
    """Each fold's missions scored by a fit on the other folds' missions (folds by seed, round robin)."""
    a = np.array([features(j) for j in journeys])  # once: a feature may plan paths
    w = np.array([j.drawn_wh for j in journeys])
    seed = np.array([j.seed for j in journeys])
    seeds = sorted(set(seed))
    pred = np.empty_like(w)
    for k in range(FOLDS):
        held = np.isin(seed, seeds[k::FOLDS])
        pred[held] = a[held] @ fitter(a[~held], w[~held])
    return score(pred, w)


def in_sample(journeys: list[Journey], features: Callable[[Journey], list[float]]) -> dict:
    a = np.array([features(j) for j in journeys])
    w = np.array([j.drawn_wh for j in journeys])
    return score(a @ fit_l2(a, w), w)


class RoundObstacles:
    """Shortest any-angle paths in one mission's arena round its obstacles grown by `grow`: Dijkstra on
    an 8-connected grid, then the path pulled straight wherever a segment stays clear."""

    def __init__(self, spec: MissionSpec, grow: float) -> None:
        from scipy.ndimage import distance_transform_edt
        from scipy.sparse import coo_matrix

        self.grid = GridSpec.for_arena(spec.arena, PLAN_CELL)
        free, _ = truth(spec, self.grid)
        self.clear = free & (distance_transform_edt(free) * PLAN_CELL > grow)
        h, w = self.grid.shape
        index = np.arange(h * w).reshape(h, w)
        rows, cols, costs = [], [], []
        for di, dj in ((0, 1), (1, 0), (1, 1), (1, -1)):  # each edge once: right, up and the two diagonals
            j0, j1 = max(0, -dj), w - max(0, dj)
            both = self.clear[: h - di, j0:j1] & self.clear[di:, j0 + dj : j1 + dj]
            src = index[: h - di, j0:j1][both]
            rows.append(src)
            cols.append(src + di * w + dj)
            costs.append(np.full(src.size, math.hypot(di, dj) * PLAN_CELL))
        r, c, d = np.concatenate(rows), np.concatenate(cols), np.concatenate(costs)
        self.graph = coo_matrix((np.r_[d, d], (np.r_[r, c], np.r_[c, r])), shape=(h * w, h * w)).tocsr()

    def _cell(self, p: Point) -> int:
        i, j = self.grid.cell_of(np.array(p[0]), np.array(p[1]))
        return int(i) * self.grid.width + int(j)

    def _centre(self, cell: int) -> Point:
        i, j = divmod(cell, self.grid.width)
        res = self.grid.resolution
        return self.grid.origin_x + (j + 0.5) * res, self.grid.origin_y + (i + 0.5) * res

    def visible(self, a: Point, b: Point) -> bool:
        n = max(2, int(math.hypot(b[0] - a[0], b[1] - a[1]) / (PLAN_CELL / 2)) + 1)
        xs, ys = np.linspace(a[0], b[0], n), np.linspace(a[1], b[1], n)
        i, j = self.grid.cell_of(xs, ys)
        return bool(self.clear[i, j].all())

    def length(self, a: Point, b: Point) -> float:
        """Length of the shortest clear path a -> b (straight when the segment is clear)."""
        from scipy.sparse.csgraph import dijkstra

        if self.visible(a, b):
            return math.hypot(b[0] - a[0], b[1] - a[1])
        _, before = dijkstra(self.graph, indices=self._cell(a), return_predecessors=True)
        cells, cell = [], self._cell(b)
        while cell >= 0:
            cells.append(cell)
            cell = before[cell]
        if cells[-1] != self._cell(a):
            return math.hypot(b[0] - a[0], b[1] - a[1])  # no clear way: the plan can only go straight
        points = [a, *(self._centre(c) for c in reversed(cells[1:-1])), b]
        total, here, k = 0.0, a, 0
        while k < len(points) - 1:
            far = next(m for m in range(len(points) - 1, k, -1) if m == k + 1 or self.visible(here, points[m]))
            total += math.hypot(points[far][0] - here[0], points[far][1] - here[1])
            here, k = points[far], far
        return total


@cache
def mission(seed: int, robots: int) -> MissionSpec:
    return generate(robots, seed)


@cache
def planner(seed: int, robots: int, grow: float) -> RoundObstacles:
    return RoundObstacles(mission(seed, robots), grow)


def round_distance(j: Journey, robots: int, grow: float) -> float:
    p = stops(mission(j.seed, robots), j.robot)
    return sum(planner(j.seed, robots, grow).length(a, b) for a, b in zip(p, p[1:]))


def obstacles_passed(spec: MissionSpec, k: int, margin: float = 0.25) -> int:
    """How many obstacles robot k's straight legs pass closer than `margin` beyond their enclosing circle."""
    p = stops(spec, k)
    return sum(
        1
        for a, b in zip(p, p[1:])
        for ob in spec.obstacles
        if _point_segment((ob.x, ob.y), a, b) < obstacle_radius(ob) + margin
    )


def crossings(spec: MissionSpec, k: int) -> int:
    """How many times robot k's straight legs cross a teammate's."""
    mine = stops(spec, k)
    return sum(
        1
        for m in range(len(spec.starts))
        if m != k
        for theirs in [stops(spec, m)]
        for a, b in zip(mine, mine[1:])
        for c, d in zip(theirs, theirs[1:])
        if _cross(a, b, c, d)
    )


def _point_segment(p: Point, a: Point, b: Point) -> float:
    dx, dy = b[0] - a[0], b[1] - a[1]
    t = 0.0 if dx == dy == 0 else min(1.0, max(0.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / (dx * dx + dy * dy)))
    return math.hypot(a[0] + t * dx - p[0], a[1] + t * dy - p[1])


def _cross(a: Point, b: Point, c: Point, d: Point) -> bool:
    def side(o: Point, p: Point, q: Point) -> float:
        return (p[0] - o[0]) * (q[1] - o[1]) - (p[1] - o[1]) * (q[0] - o[0])

    return side(a, b, c) * side(a, b, d) < 0 and side(c, d, a) * side(c, d, b) < 0


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", type=Path, default=DATA, help="journeys written by `dream bench energy --data`")
    parser.add_argument("--robots", type=int, default=3, help="robots per mission when the journeys were flown")
    add_docs_argument(parser, "energy-ceiling")
    parser.add_argument("--json", type=Path, default=None, help="also write the scores as JSON here")


def main(args: argparse.Namespace) -> int:
    command = "dream bench energy-ceiling " + shlex.join(sys.argv[3:])
    data = json.loads(args.data.read_text())
    fit_set, test_set = [Journey(**j) for j in data["fit"]], [Journey(**j) for j in data["test"]]
    everyone = fit_set + test_set
    n = args.robots

    def split(features: Callable[[Journey], list[float]]) -> dict:
        c = fit_l2(np.array([features(j) for j in fit_set]), np.array([j.drawn_wh for j in fit_set]))
        return score(np.array([features(j) for j in test_set]) @ c, np.array([j.drawn_wh for j in test_set]))

    def straight(j: Journey) -> list[float]:
        return [j.distance_m, j.turn_rad]

    shipped = fitted_model()
    rows: list[tuple[str, str, dict]] = [
        (
            f"the shipped model ({shipped.per_m:.4f} Wh/m, {shipped.per_rad:.4f} Wh/rad)",
            "all journeys",
            score(np.array([shipped.leg(j.plan) for j in everyone]), np.array([j.drawn_wh for j in everyone])),
        ),
        (
            "straight legs: metres, radians (as `dream bench energy` fits)",
            "fit missions -> test missions",
            split(straight),
        ),
        ("straight legs: metres, radians", f"{FOLDS}-fold CV by mission", cross_validate(everyone, straight, fit_l2)),
        (
            "straight legs: metres, radians, Huber loss",
            f"{FOLDS}-fold CV by mission",
            cross_validate(everyone, straight, fit_huber),
        ),
    ]
    for grow in GROWS:

        def grown(j: Journey, g: float = grow) -> list[float]:
            return [round_distance(j, n, g), j.turn_rad]

        rows.append(
            (
                f"legs round obstacles grown by {grow} m: metres, radians",
                f"{FOLDS}-fold CV by mission",
                cross_validate(everyone, grown, fit_l2),
            )
        )
    rows += [
        (
            "straight legs + obstacles passed + crossings with teammates (outside the form)",
            "fitted and scored on all (upper bound)",
            in_sample(
                everyone,
                lambda j: [
                    j.distance_m,
                    j.turn_rad,
                    obstacles_passed(mission(j.seed, n), j.robot),
                    crossings(mission(j.seed, n), j.robot),
                ],
            ),
        ),
        (
            "odometry: metres, radians driven (not a plan)",
            f"{FOLDS}-fold CV by mission",
            cross_validate(everyone, lambda j: [j.flown_distance_m, j.flown_turn_rad], fit_l2),
        ),
        (
            "journey time (not a plan)",
            f"{FOLDS}-fold CV by mission",
            cross_validate(everyone, lambda j: [j.time_s], fit_l2),
        ),
    ]
    per_metre = np.array([j.time_s / j.distance_m for j in everyone])
    p10, p50, p90 = np.percentile(per_metre, [10, 50, 90])
    report = "\n".join(
        [
            "## Planning energy model: how far a plan made before driving can get",
            "",
            f"Command: `{command}`  ",
            f"Machine: {machine()}  ",
            f"Journeys: {len(everyone)} ({len(fit_set)} fitting, {len(test_set)} test) from `{args.data}`, "
            "as `dream bench energy --data` recorded them. Target for the planning model: R^2 >= 0.9.",
            "",
            "| planning features | scored by | R^2 | MAE Wh |",
            "|---|---|---|---|",
            *(f"| {name} | {how} | {s['r2']:.3f} | {s['mae_wh']:.4f} |" for name, how, s in rows),
            "",
            f"Time per planned metre: {p50:.2f} s median, {p10:.2f}-{p90:.2f} s (10th-90th percentile).",
        ]
    )
    print(report)
    if args.out:
        write_section("energy-ceiling", report, args.out)
    if args.json:
        args.json.write_text(
            json.dumps(
                {
                    "command": command,
                    "journeys": len(everyone),
                    "rows": [{"features": a, "scored_by": b, **s} for a, b, s in rows],
                    "time_per_planned_m": {"p10": p10, "p50": p50, "p90": p90},
                },
                indent=1,
            )
            + "\n"
        )
    return 0
