"""`dream bench energy`'s pieces that need no fleet: the planned journey, the fit and the score."""

import math

import numpy as np
import pytest

from allocator.energy import legs
from benchmarks.energy_fit import Journey, fit, journey, score
from world.scenario import generate


def row(k: int) -> dict:
    return {
        "id": k,
        "collisions": 0,
        "journey": {"time_s": 20.0, "distance_m": 7.0, "turn_rad": 4.0, "energy_wh": 0.2},
        "idle": {"time_s": 10.0, "energy_wh": 0.08},
    }


def test_the_planned_journey_is_start_goal_k_home_k():
    spec = generate(3, 1000)
    assert spec.assignment == (0, 1, 2)  # what `--allocator fixed` drives
    for k in range(3):
        j = journey(spec, k, row(k))
        s, g, h = spec.starts[k], spec.goals[k], spec.homes[k]
        plan = legs(s.x, s.y, s.yaw, [(g.x, g.y), (h.x, h.y)])
        assert j.distance_m == pytest.approx(math.dist((s.x, s.y), (g.x, g.y)) + math.dist((g.x, g.y), (h.x, h.y)))
        assert j.turn_rad == pytest.approx(sum(leg.turn_rad for leg in plan))
        assert (j.seed, j.robot, j.drawn_wh, j.idle_s, j.idle_wh) == (1000, k, 0.2, 10.0, 0.08)
        assert (j.flown_distance_m, j.flown_turn_rad, j.time_s) == (7.0, 4.0, 20.0)


def test_fit_recovers_a_linear_model_and_prices_waiting():
    rng = np.random.default_rng(0)
    js = [
        Journey(0, i, d, t, 0.03 * d + 0.01 * t, 10.0, 0.0833)
        for i, (d, t) in enumerate(zip(rng.uniform(2, 15, 40), rng.uniform(0, 7, 40)))
    ]
    m = fit(js)
    assert (m.per_m, m.per_rad, m.per_s) == pytest.approx((0.03, 0.01, 0.00833))
    s = score(np.array([m.leg(j.plan) for j in js]), np.array([j.drawn_wh for j in js]))
    assert s["r2"] == pytest.approx(1.0) and s["mae_wh"] == pytest.approx(0.0, abs=1e-9)


def test_analysis_scores_on_the_test_missions_and_splits_the_detours(tmp_path):
    import argparse
    import json

    import benchmarks.energy_fit as ef

    def journeys(seeds):
        """Synthetic journeys whose draw follows the odometry; the third robot of each detours."""
        out = []
        for s in seeds:
            for k, (d, t, extra) in enumerate(((6.0, 3.0, 0.0), (9.0, 4.0, 0.0), (12.0, 5.0, 4.0))):
                flown = t + extra + 0.1 * (s % 3)
                out.append(Journey(s, k, d, t, 0.022 * d + 0.011 * flown, 5.0, 5.0 * 30 / 3600, d, flown, 2 * d))
        return out

    (tmp_path / "b.md").write_text("# benchmarks\n")
    args = argparse.Namespace(
        fit_missions=4,
        test_missions=5,
        robots=3,
        policy="reactive",
        save=tmp_path / "fit.json",
        out=tmp_path / "b.md",
        data=tmp_path / "j.json",
        quiet=True,
    )
    ef.analyse(journeys(range(1000, 1004)), journeys(range(2000, 2005)), args, "dream bench energy")
    model = json.loads((tmp_path / "fit.json").read_text())
    assert (model["fit_journeys"], model["test_journeys"]) == (12, 15)
    assert model["per_s"] == pytest.approx(30 / 3600)
    split = model["diagnosis"]["split"]
    assert (split["drove_plan"]["journeys"], split["detoured"]["journeys"]) == (10, 5)
    assert model["diagnosis"]["flown_fit"]["r2"] == pytest.approx(1.0)
    assert "drove the plan" in (tmp_path / "b.md").read_text()
    assert len(json.loads((tmp_path / "j.json").read_text())["test"]) == 15


def test_a_path_round_an_obstacle_is_the_shortest_way_round_and_a_clear_one_is_straight():
    from dataclasses import replace

    from benchmarks.energy_ceiling import RoundObstacles
    from protocol.messages import Obstacle

    spec = replace(generate(3, 1000), obstacles=(Obstacle(shape="cylinder", x=0.0, y=0.0, size_x=1.0, size_y=1.0),))
    paths = RoundObstacles(spec, grow=0.3)
    assert paths.length((-3.0, 2.0), (3.0, 2.0)) == pytest.approx(6.0)
    # round a circle of radius 0.5 + 0.3 from 3 m either side: two tangents and the arc between them
    r, d = 0.8, 3.0
    exact = 2 * math.sqrt(d * d - r * r) + r * (math.pi - 2 * math.acos(r / d))
    assert exact - 0.05 < paths.length((-d, 0.0), (d, 0.0)) < exact + 0.15


def test_the_robust_fit_shrugs_off_one_long_detour_that_least_squares_follows():
    from benchmarks.energy_ceiling import fit_huber, fit_l2

    d = np.linspace(5, 15, 30)
    w = 0.025 * d * (1 + 0.01 * np.sin(d))
    w[-1] *= 1.6  # one journey that detoured
    a = d[:, None]
    assert fit_huber(a, w)[0] == pytest.approx(0.025, rel=0.01)
    assert fit_l2(a, w)[0] > 0.026


def test_cross_validation_holds_out_whole_missions_once_each():
    from benchmarks.energy_ceiling import FOLDS, cross_validate, fit_l2

    js = [Journey(s, k, 5.0 + k, 0.0, 0.02 * (5.0 + k), 0.0, 0.0) for s in range(10) for k in range(3)]
    trained_on = []

    def fitter(a: np.ndarray, w: np.ndarray) -> np.ndarray:
        seeds, counts = np.unique(a[:, 1], return_counts=True)
        assert (counts == 3).all()  # a mission is in a fold whole, never split
        trained_on.append(set(seeds))
        return fit_l2(a, w)

    assert cross_validate(js, lambda j: [j.distance_m, j.seed], fitter)["r2"] == pytest.approx(1.0)
    assert len(trained_on) == FOLDS
    assert all(sum(s not in seen for seen in trained_on) == 1 for s in range(10))  # each held out once
