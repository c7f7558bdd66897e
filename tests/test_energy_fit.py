"""`dream bench energy`'s pieces that need no fleet: the planned journey, the fit and the score."""

import math

import numpy as np
import pytest

from allocator.energy import legs
from benchmarks.energy_fit import Journey, fit, journey, score
from world.scenario import generate


def row(k: int) -> dict:
    return {"id": k, "collisions": 0,
            "journey": {"time_s": 20.0, "distance_m": 7.0, "turn_rad": 4.0, "energy_wh": 0.2},
            "idle": {"time_s": 10.0, "energy_wh": 0.08}}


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
    js = [Journey(0, i, d, t, 0.03 * d + 0.01 * t, 10.0, 0.0833)
          for i, (d, t) in enumerate(zip(rng.uniform(2, 15, 40), rng.uniform(0, 7, 40)))]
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
    args = argparse.Namespace(fit_missions=4, test_missions=5, robots=3, policy="reactive", save=tmp_path / "fit.json",
                              out=tmp_path / "b.md", data=tmp_path / "j.json", quiet=True)
    ef.analyse(journeys(range(1000, 1004)), journeys(range(2000, 2005)), args, "dream bench energy")
    model = json.loads((tmp_path / "fit.json").read_text())
    assert (model["fit_journeys"], model["test_journeys"]) == (12, 15)
    assert model["per_s"] == pytest.approx(30 / 3600)
    split = model["diagnosis"]["split"]
    assert (split["drove_plan"]["journeys"], split["detoured"]["journeys"]) == (10, 5)
    assert model["diagnosis"]["flown_fit"]["r2"] == pytest.approx(1.0)
    assert "drove the plan" in (tmp_path / "b.md").read_text()
    assert len(json.loads((tmp_path / "j.json").read_text())["test"]) == 15
