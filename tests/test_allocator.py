"""Allocator: the problem's invariants, the baselines against the optimum, and the shipped GNN."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from allocator.auction import AuctionAllocator, Claim, bid_step, run_auction, run_auction_over, values
from allocator.baselines import OptimalAllocator, brute_force, milp_optimum, options
from allocator.budget import CUTOFF_SOC, PACK_WH, budget_wh, usable_wh
from allocator.energy import energy_model
from allocator.evaluate import evaluate
from allocator.gnn import AllocatorGNN, GNNAllocator, LocalGraph, batch, degree, encode, with_virtual_goals
from allocator.methods import METHODS, make_allocator
from allocator.problem import Costs, Instance, Plan, random_instance
from dream.cli import main as dream

torch.set_num_threads(1)
FITTED = energy_model("fitted")
PAPER = energy_model("paper")
SIZES = [(1, 1), (2, 2), (3, 3), (3, 5), (4, 2), (5, 5)]


def _key(costs: Costs, plan: Plan) -> tuple[int, float]:
    """What the optimum minimises: stranded robots first, then energy."""
    return int(costs.stranded(plan).sum()), costs.energy(plan)


def test_usable_energy_is_linear_between_cutoff_and_full() -> None:
    assert usable_wh(1.0) == pytest.approx(PACK_WH)
    assert usable_wh(CUTOFF_SOC) == 0.0 and usable_wh(0.0) == 0.0
    assert usable_wh((1 + CUTOFF_SOC) / 2) == pytest.approx(PACK_WH / 2)
    assert budget_wh(1.0, margin_wh=0.5) == pytest.approx(PACK_WH - 0.5)


@pytest.mark.parametrize("model", [FITTED, PAPER], ids=["fitted", "paper"])
def test_cost_tensor_matches_the_energy_model(model) -> None:
    inst = random_instance(3, 4, 5)
    costs = Costs.of(inst, model)
    for i, (x, y, yaw, _) in enumerate(inst.robots):
        for j, goal in enumerate(inst.goals):
            for k, dock in enumerate(inst.docks):
                assert costs.journey[i, j, k] == pytest.approx(model.journey(x, y, yaw, [tuple(goal), tuple(dock)]))
            assert costs.first[i, j] == pytest.approx(model.journey(x, y, yaw, [tuple(goal)]))
        for k, dock in enumerate(inst.docks):
            assert costs.direct[i, k] == pytest.approx(model.journey(x, y, yaw, [tuple(dock)]))


def test_docks_at_the_starts() -> None:
    inst = random_instance(0, 4, docks="start")
    assert np.array_equal(inst.docks, inst.robots[:, :2])


def test_conflicting_and_incomplete_plans_are_rejected() -> None:
    inst = random_instance(0, 3, 4)
    Plan((0, 1, 3), (2, 0, 1)).check(inst)
    for bad in [
        Plan((0, 0, 1), (0, 1, 2)),
        Plan((0, 1, 2), (1, 1, 2)),
        Plan((0, 1, None), (0, 1, 2)),
        Plan((0, 1), (0, 1)),
        Plan((0, 1, 4), (0, 1, 2)),
    ]:
        with pytest.raises(ValueError):
            bad.check(inst)


def test_a_robot_without_charge_is_stranded_and_the_optimum_spares_the_others() -> None:
    robots = np.array([[0.0, 0.0, 0.0, 1.0], [3.0, 0.0, 0.0, 0.10], [-3.0, 0.0, 0.0, 1.0]])
    inst = Instance(robots, goals=np.array([[4.0, 0.0], [-4.0, 0.0], [0.0, 4.0]]), docks=robots[:, :2].copy())
    costs = Costs.of(inst, FITTED)
    assert costs.budget[1] < 0  # below cut-off plus margin: every journey strands it
    plan = OptimalAllocator().allocate(inst, FITTED)
    assert costs.stranded(plan).tolist() == [False, True, False]
    by_milp = milp_optimum(costs)  # the exclusion of stranding triples leaves no plan: the penalised program
    assert _key(costs, by_milp)[0] == 1 and _key(costs, by_milp)[1] == pytest.approx(_key(costs, plan)[1])


def test_every_plan_is_conflict_free() -> None:
    allocators = [make_allocator(name, seed=1) for name in METHODS]
    for n, m in SIZES + [(8, 10), (6, 3)]:
        for seed in range(3):
            inst = random_instance(seed, n, m, docks="apart" if seed % 2 else "start")
            for allocator in allocators:
                allocator.allocate(inst, FITTED).check(inst)


@pytest.mark.parametrize("model", [FITTED, PAPER], ids=["fitted", "paper"])
def test_brute_force_and_milp_agree(model) -> None:
    for n, m in SIZES:
        for seed in range(8):
            costs = Costs.of(random_instance(seed, n, m, soc_range=(0.12, 0.3)), model)
            a, b = brute_force(costs), milp_optimum(costs)
            assert _key(costs, a)[0] == _key(costs, b)[0]
            assert _key(costs, a)[1] == pytest.approx(_key(costs, b)[1], rel=1e-9)


def test_the_optimum_is_never_beaten() -> None:
    allocators = [make_allocator(name, seed=2) for name in METHODS if name != "optimal"]
    optimal = OptimalAllocator()
    for n, m in SIZES + [(7, 8)]:
        for seed in range(6):
            inst = random_instance(seed, n, m)
            costs = Costs.of(inst, FITTED)
            best = _key(costs, optimal.allocate(inst, FITTED))
            for allocator in allocators:
                stranded, energy = _key(costs, allocator.allocate(inst, FITTED))
                assert stranded > best[0] or (stranded == best[0] and energy >= best[1] - 1e-9), allocator.name


def test_auction_bids_are_pure_and_settle() -> None:
    inst = random_instance(5, 6, 7)
    costs = Costs.of(inst, FITTED)
    table = options(costs)
    tables = [values(table[i], costs.budget[i], costs.n_goals) for i in range(6)]
    claims = run_auction(tables, costs.n_goals)
    assert len({c.goal for c in claims}) == 6 and len({c.dock for c in claims}) == 6
    assert all(bid_step(c.robot, tables[c.robot], claims, costs.n_goals) == c for c in claims)  # settled
    rival = Claim(robot=1, goal=claims[0].goal, dock=claims[0].dock, bid=claims[0].bid + 1.0)
    moved = bid_step(0, tables[0], [claims[0], rival], costs.n_goals)
    assert moved != claims[0] and moved.goal != rival.goal and moved.dock != rival.dock  # outbid: robot 0 moves
    plan = AuctionAllocator().allocate(inst, FITTED)
    assert plan == Plan(tuple(c.goal for c in claims), tuple(c.dock for c in claims))


def test_node_layer_reproduces_the_full_forward_pass() -> None:
    torch.manual_seed(0)
    net = AllocatorGNN().eval()
    inst = with_virtual_goals(random_instance(4, 4, 3))
    graph = batch([encode(inst, FITTED, Costs.of(inst, FITTED))])
    src, dst = graph.edge_index
    w = graph.edge_weight
    deg = torch.stack([degree(w[dst == u]) for u in range(len(graph.x))])
    h = graph.x
    with torch.no_grad():
        for layer in range(2):
            h = torch.stack(
                [net.node_layer(layer, h[u], h[src[dst == u]], w[dst == u], deg[src[dst == u]]) for u in range(len(h))]
            )
        assert torch.allclose(h, net.embed(graph), atol=1e-5)
        s_rg, s_gd = net.scores(graph, h)
        n, m = inst.n_robots, inst.n_goals
        goals, docks = h[n : n + m][None], h[n + m :][None]
        for i in range(n):  # each robot scores its own row from the shared embeddings
            row_rg, row_gd = net.pair_scores(
                h[i][None, None], goals, docks, graph.rg[:, i : i + 1], graph.gd[:, i : i + 1]
            )
            assert torch.allclose(row_rg[0, 0], s_rg[0, i], atol=1e-5)
            assert torch.allclose(row_gd[0, 0], s_gd[0, i], atol=1e-5)


def test_what_each_agent_computes_from_the_exchanged_features_is_the_full_forward_pass() -> None:
    """The robots' layer-1 features (each robot's own, exchanged) -> every score of the team, as in a round."""
    net = GNNAllocator().net
    inst = with_virtual_goals(random_instance(5, 5, 3))  # fewer goals than robots: virtual ones too
    encoded = encode(inst, FITTED, Costs.of(inst, FITTED))
    local = LocalGraph(net, encoded)
    s_rg, s_gd = local.scores(np.array([local.robot_layer1(i) for i in range(inst.n_robots)]))
    with torch.no_grad():
        full_rg, full_gd = net(batch([encoded]))
    assert s_rg.shape == full_rg.shape[1:] and s_gd.shape == full_gd.shape[1:]
    assert np.allclose(s_rg, full_rg[0].numpy(), atol=1e-4) and np.allclose(s_gd, full_gd[0].numpy(), atol=1e-4)


def test_shipped_gnn_is_close_to_the_optimum() -> None:
    gnn, optimal = GNNAllocator(), OptimalAllocator()
    rng = np.random.default_rng(123)
    e_gnn = e_opt = 0.0
    for _ in range(50):
        inst = random_instance(rng, 3)
        costs = Costs.of(inst, FITTED)
        e_gnn += costs.energy(gnn.allocate(inst, FITTED))
        e_opt += costs.energy(optimal.allocate(inst, FITTED))
    assert e_gnn / e_opt - 1 <= 0.05


def test_the_training_free_decoder_scores_by_minus_the_true_energies() -> None:
    """The GNN's decode on minus the true legs, no network: within 1 % of the optimum on 3 robots."""
    hungarian, optimal = make_allocator("hungarian"), OptimalAllocator()
    rng = np.random.default_rng(321)
    e_dec = e_opt = 0.0
    for _ in range(50):
        inst = random_instance(rng, 3)
        costs = Costs.of(inst, FITTED)
        plan = hungarian.allocate(inst, FITTED)
        plan.check(inst)
        e_dec += costs.energy(plan)
        e_opt += costs.energy(optimal.allocate(inst, FITTED))
    assert e_dec / e_opt - 1 <= 0.01


def test_eval_command_writes_every_method(tmp_path, capsys) -> None:
    out = tmp_path / "eval.json"
    assert (
        dream(
            [
                "eval",
                "allocator",
                "--robots",
                "3",
                "--goals",
                "4",
                "--instances",
                "5",
                "--seed",
                "7",
                "--json",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    results = json.loads(out.read_text())
    assert set(results) == set(METHODS)
    for entry in results.values():
        assert {"mean_energy", "stranded", "mean_decision_ms"} <= set(entry)
    gnn = results["gnn"]
    e_random, e_opt = results["random"]["mean_energy"], results["optimal"]["mean_energy"]
    assert gnn["reduction_vs_random"] == pytest.approx((e_random - gnn["mean_energy"]) / e_random)
    assert gnn["gap_vs_optimal"] == pytest.approx((gnn["mean_energy"] - e_opt) / e_opt)
    assert "| gnn |" in capsys.readouterr().out


def test_the_auction_over_a_radio_settles_conflict_free_within_each_connected_group() -> None:
    """Claims passed on hop by hop: on a complete graph the same claims as the auction in one
    process; on a chain (0-1-2-3-4, each hearing only its neighbours) still conflict-free, in more
    rounds; in two groups apart ({0, 1}, {2, 3, 4}) each group conflict-free, and they clash."""
    inst = random_instance(5, 5, docks="start")
    model = energy_model("fitted")
    auction = AuctionAllocator()
    tables = auction.tables(inst, model)
    everyone = tuple(v for i in range(5) for j in range(i + 1, 5) for v in (i, j))
    claims, full_rounds = run_auction_over(tables, 5, everyone)
    assert claims == run_auction(tables, 5)
    chain, chain_rounds = auction.allocate_over(inst, model, (0, 1, 1, 2, 2, 3, 3, 4))
    chain.check(inst)
    assert chain_rounds > full_rounds
    apart, _ = auction.allocate_over(inst, model, (0, 1, 2, 3, 3, 4, 2, 4))
    for group in ((0, 1), (2, 3, 4)):
        goals, docks = [apart.goals[r] for r in group], [apart.docks[r] for r in group]
        assert len(set(goals)) == len(goals) and len(set(docks)) == len(docks)
    assert len(set(apart.goals)) < 5, "in this layout both groups want one goal: they clash"


def test_with_a_radio_each_robot_decides_on_what_it_hears() -> None:
    """A radio that reaches across the arena changes nothing; one that reaches no robot leaves each
    deciding alone: goals held twice by every local method, never by the full-information bound."""
    unlimited = evaluate(4, 4, 12, 3, "fitted", "apart", None, False)
    wide = evaluate(4, 4, 12, 3, "fitted", "apart", None, False, radio_range=100.0)
    alone = evaluate(4, 4, 12, 3, "fitted", "apart", None, False, radio_range=0.01)
    for name in ("greedy", "optimal", "auction", "gnn"):
        assert wide[name]["mean_energy"] == pytest.approx(unlimited[name]["mean_energy"])
        assert wide[name]["conflicts_end"] == wide[name]["goals_uncovered"] == 0
    assert wide["gnn"]["connected_share"] == 1.0 and alone["gnn"]["connected_share"] == 0.0
    assert alone["optimal"]["conflicts_end"] == 0
    assert all(alone[name]["conflicts_end"] > 0 for name in ("greedy", "auction", "gnn"))
    assert all(alone[m]["conflicts_end"] == alone[m]["goals_uncovered"] for m in alone)  # one goal per robot


def test_train_command_writes_weights_and_a_plot(tmp_path) -> None:
    weights = tmp_path / "gnn.pt"
    assert (
        dream(
            [
                "train",
                "allocator",
                "--steps",
                "4",
                "--instances",
                "4",
                "--batch-size",
                "4",
                "--val-every",
                "2",
                "--val-instances",
                "3",
                "--robots",
                "2,3",
                "--extra-goals",
                "0",
                "--out",
                str(weights),
                "--plot",
                str(tmp_path / "loss.png"),
                "--quiet",
            ]
        )
        == 0
    )
    assert (tmp_path / "loss.png").stat().st_size > 0
    meta = json.loads(weights.with_suffix(".json").read_text())
    assert meta["seed"] == 0 and math.isfinite(meta["best_val_gap"]) and meta["command"].startswith("dream train")
    inst = random_instance(0, 3)
    GNNAllocator(weights).allocate(inst, FITTED).check(inst)
