"""The paper's graph network for goal allocation, with a head that scores pairs instead of a fixed 3x2.

Graph: one node per robot, goal and dock. Node features: position / (arena / 2), heading (cos,
sin; robots only), the robot's energy budget and state of charge, and the node type. Edges join
robots to goals, goals to docks and robots to docks, weighted by exp(-energy of that leg), so that
a node listens most to what is cheap to reach. Energies are divided by `energy_scale` (one arena
side with a quarter turn under the model), which makes the network indifferent to the model's units.

Layers as in the paper: GCNConv(-> 128), ReLU, GCNConv(-> 64), ReLU, dropout 0.5; Xavier-uniform
init. The paper's linear head gives 3 robots x (goal, home); here two small heads score pairs from
the node embeddings plus the pair's own energy features, so one network serves any team size:

- robot-goal: how good goal j is for robot i (first leg, best whole journey, battery slack);
- goal-dock: how good dock k is after goal j for the robot that arrives there (the second leg with
  its arrival heading, battery slack).

Decoding (`decode`): the Hungarian method on the robot-goal scores gives each robot a goal; on the
goal-dock scores of the chosen goals, a dock; then goals and docks are re-chosen in turn while the
total score grows. Only then the energy model is consulted: `repair` moves goals and docks only
while that reduces the number of stranded robots. With fewer goals than robots, each robot also
gets a virtual goal at its own position (no goal: straight to a dock), taken only once the real
goals are all taken.

Decentralized execution: `node_layer` computes one node's next-layer features from its neighbours'
current ones (with their edge weights and degrees); `embed` is the same computation for every node
at once, and the tests check that the two agree. Goal and dock nodes have only robots, goals and
docks as neighbours, so an agent that has every robot's features of a layer can compute all goal and
dock nodes of the next one itself. The robots' layer-1 features are exchanged; from them every
agent computes the second layer and the pair scores of the whole team (`LocalGraph.scores`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor, nn

from allocator.energy import EnergyModel, Leg
from allocator.problem import Costs, Instance, Plan

WEIGHTS = Path(__file__).resolve().parent / "weights" / "gnn.pt"
NODE_FEATURES = 9  # x, y, cos yaw, sin yaw, budget, soc, is_robot, is_goal, is_dock
RG_FEATURES = 4  # first leg, best journey, slack after it, stranded by every journey
GD_FEATURES = 3  # second leg, slack after the journey, stranded
HIDDEN = (128, 64)
BUDGET_CLIP = 4.0  # budgets above 4 reference journeys all read as "plenty"
SLACK_CLIP = 2.0
NO_GOAL = 1e6  # score penalty of a virtual goal: real goals are taken first


def energy_scale(model: EnergyModel, arena: float) -> float:
    """Energy of one reference leg (an arena side after a quarter turn): what energies are divided by."""
    return model.leg(Leg(arena, math.pi / 2))


@dataclass
class Graph:
    """A batch of B same-size instances: node features of all B graphs stacked, their edges, and the
    pair features the heads read. N robots, M goals (virtual ones included), D docks per instance."""

    x: Tensor  # (B * (N + M + D), NODE_FEATURES)
    edge_index: Tensor  # (2, E)
    edge_weight: Tensor  # (E,)
    rg: Tensor  # (B, N, M, RG_FEATURES)
    gd: Tensor  # (B, N, M, D, GD_FEATURES)
    sizes: tuple[int, int, int, int]  # B, N, M, D


@dataclass(frozen=True)
class Encoded:
    """One instance's arrays for a `Graph`, with its (normalised) journey energies and budgets."""

    x: np.ndarray  # (N + M + D, NODE_FEATURES)
    weights: np.ndarray  # edge weights in `template_edges` order (one direction)
    rg: np.ndarray
    gd: np.ndarray
    journey: np.ndarray  # (N, M, D) / scale
    budget: np.ndarray  # (N,) / scale


def encode(instance: Instance, model: EnergyModel, costs: Costs) -> Encoded:
    """Features of one instance (whose goals may include virtual ones) under `model`; `costs` are its
    `Costs.of(instance, model)`."""
    scale = energy_scale(model, instance.arena)
    n, m, d = len(instance.robots), len(instance.goals), len(instance.docks)
    first, journey, direct = costs.first / scale, costs.journey / scale, costs.direct / scale
    budget = costs.budget / scale
    half = instance.arena / 2
    x = np.zeros((n + m + d, NODE_FEATURES))
    x[:n, :2] = instance.robots[:, :2] / half
    x[:n, 2], x[:n, 3] = np.cos(instance.robots[:, 2]), np.sin(instance.robots[:, 2])
    x[:n, 4] = np.clip(budget, -1.0, BUDGET_CLIP) / BUDGET_CLIP
    x[:n, 5] = instance.robots[:, 3]
    x[n : n + m, :2] = instance.goals / half
    x[n + m :, :2] = instance.docks / half
    x[:n, 6], x[n : n + m, 7], x[n + m :, 8] = 1.0, 1.0, 1.0
    gd_straight = model.per_m * np.hypot(*(instance.goals[:, None, :] - instance.docks[None, :, :]).transpose(2, 0, 1))
    gd_straight = gd_straight / model.distance_scale / scale
    weights = np.exp(-np.concatenate([first.ravel(), gd_straight.ravel(), direct.ravel()]))
    best = journey.min(axis=2)
    rg = np.stack(
        [first, best, np.clip(budget[:, None] - best, -SLACK_CLIP, SLACK_CLIP), (best > budget[:, None]).astype(float)],
        axis=-1,
    )
    gd = np.stack(
        [
            journey - first[..., None],
            np.clip(budget[:, None, None] - journey, -SLACK_CLIP, SLACK_CLIP),
            (journey > budget[:, None, None]).astype(float),
        ],
        axis=-1,
    )
    return Encoded(x, weights, rg, gd, journey, budget)


def template_edges(n: int, m: int, d: int) -> np.ndarray:
    """Directed edges robot->goal, goal->dock, robot->dock of one graph, (2, E), in `encode`'s weight order."""
    i, j = np.indices((n, m)).reshape(2, -1)
    g, k = np.indices((m, d)).reshape(2, -1)
    r, q = np.indices((n, d)).reshape(2, -1)
    return np.stack([np.r_[i, n + g, r], np.r_[n + j, n + m + k, n + m + q]])


def batch(items: list[Encoded]) -> Graph:
    """Stack same-size encodings into one `Graph` (edges in both directions)."""
    b = len(items)
    n, m, d = items[0].journey.shape
    per = n + m + d
    one = template_edges(n, m, d)
    both = np.concatenate([one, one[::-1]], axis=1)
    edges = (both[None] + per * np.arange(b)[:, None, None]).transpose(1, 0, 2).reshape(2, -1)
    w = np.concatenate([np.r_[e.weights, e.weights] for e in items])
    f32 = torch.float32
    return Graph(
        torch.as_tensor(np.concatenate([e.x for e in items]), dtype=f32),
        torch.as_tensor(edges, dtype=torch.long),
        torch.as_tensor(w, dtype=f32),
        torch.as_tensor(np.stack([e.rg for e in items]), dtype=f32),
        torch.as_tensor(np.stack([e.gd for e in items]), dtype=f32),
        (b, n, m, d),
    )


def _head(inputs: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(inputs, 64), nn.ReLU(), nn.Linear(64, 1))


class NodeLayer(nn.Module):
    """A GCNConv's parameters under GCNConv's own names (`lin`, `bias`), without PyG: the per-node
    computations of decentralized execution need only these, and an agent that skips PyG's import
    starts about 2.5 s of CPU sooner. The same weights file loads into either."""

    def __init__(self, inputs: int, outputs: int) -> None:
        super().__init__()
        self.lin = nn.Linear(inputs, outputs, bias=False)
        self.bias = nn.Parameter(torch.zeros(outputs))


class AllocatorGNN(nn.Module):
    """GCNConv(->128) ReLU, GCNConv(->64) ReLU, dropout 0.5; pair heads robot-goal and goal-dock.

    `pyg=False` builds the graph layers as `NodeLayer`s: enough for `node_layer`, `LocalGraph` and
    the heads (what agents run), not for the batched `embed` of training and evaluation."""

    def __init__(self, dropout: float = 0.5, pyg: bool = True) -> None:
        super().__init__()
        if pyg:
            from torch_geometric.nn import GCNConv

            layer: type[nn.Module] = GCNConv
        else:
            layer = NodeLayer
        self.convs = nn.ModuleList([layer(NODE_FEATURES, HIDDEN[0]), layer(HIDDEN[0], HIDDEN[1])])
        self.dropout = nn.Dropout(dropout)
        self.rg_head = _head(2 * HIDDEN[1] + RG_FEATURES)
        self.gd_head = _head(2 * HIDDEN[1] + GD_FEATURES)
        inner = {id(conv.lin) for conv in self.convs}
        for module in self.modules():
            if isinstance(module, layer) or (isinstance(module, nn.Linear) and id(module) not in inner):
                weight = module.get_parameter("lin.weight" if isinstance(module, layer) else "weight")
                nn.init.xavier_uniform_(weight)
                nn.init.zeros_(module.get_parameter("bias"))

    def embed(self, graph: Graph) -> Tensor:
        """Node embeddings (B * nodes, 64): both graph layers on every node at once."""
        h = graph.x
        for conv in self.convs:
            h = torch.relu(conv(h, graph.edge_index, graph.edge_weight))
        return self.dropout(h)

    def node_layer(
        self, layer: int, x_self: Tensor, x_neighbours: Tensor, w_neighbours: Tensor, deg_neighbours: Tensor
    ) -> Tensor:
        """One node's features after graph layer `layer` (0 or 1), from its own and its neighbours'
        features before it: what an agent computes for its node in each exchange round. `w_neighbours`
        are the weights of the edges to the neighbours and `deg_neighbours` their `degree`s."""
        conv = self.convs[layer]
        lin = conv.get_submodule("lin")
        deg_self = degree(w_neighbours)
        norm = w_neighbours / torch.sqrt(deg_self * deg_neighbours)
        out = lin(x_self) / deg_self + norm @ lin(x_neighbours) + conv.get_parameter("bias")
        return torch.relu(out)

    def scores(self, graph: Graph, h: Tensor) -> tuple[Tensor, Tensor]:
        """Robot-goal scores (B, N, M) and goal-dock scores (B, N, M, D) for the robot arriving at
        each goal: higher is better."""
        b, n, m, d = graph.sizes
        h = h.view(b, n + m + d, -1)
        return self.pair_scores(h[:, :n], h[:, n : n + m], h[:, n + m :], graph.rg, graph.gd)

    def pair_scores(
        self, robots: Tensor, goals: Tensor, docks: Tensor, rg: Tensor, gd: Tensor
    ) -> tuple[Tensor, Tensor]:
        """The heads on embeddings of robots (B, N, 64), goals (B, M, 64) and docks (B, D, 64) with
        their pair features: a robot scores its own row with N = 1."""
        n, m, d = robots.shape[1], goals.shape[1], docks.shape[1]
        pair_rg = torch.cat([robots[:, :, None].expand(-1, -1, m, -1), goals[:, None].expand(-1, n, -1, -1), rg], -1)
        pair_gd = torch.cat(
            [goals[:, None, :, None].expand(-1, n, -1, d, -1), docks[:, None, None].expand(-1, n, m, -1, -1), gd],
            dim=-1,
        )
        return self.rg_head(pair_rg).squeeze(-1), self.gd_head(pair_gd).squeeze(-1)

    def forward(self, graph: Graph) -> tuple[Tensor, Tensor]:
        return self.scores(graph, self.embed(graph))


class LocalGraph:
    """One instance's graph as every agent of a round holds it after the state exchange, for the
    per-node computations of decentralized execution: each robot computes its own node's layer-1
    features; once the robots' have been exchanged, everyone computes the goal and dock nodes, the
    second layer and the scores."""

    def __init__(self, net: AllocatorGNN, encoded: Encoded) -> None:
        self.net, self.enc = net, encoded
        n, m, d = encoded.journey.shape
        self.n, self.m = n, m
        src, dst = template_edges(n, m, d)
        w = np.zeros((n + m + d,) * 2)
        w[src, dst] = w[dst, src] = encoded.weights
        self.w = torch.as_tensor(w, dtype=torch.float32)
        self.deg = 1.0 + self.w.sum(1)
        self.x0 = torch.as_tensor(encoded.x, dtype=torch.float32)

    def _layer(self, layer: int, h: Tensor, rows: slice | list[int]) -> Tensor:
        """`node_layer` for the nodes `rows`, from the features `h` of every node."""
        conv = self.net.convs[layer]
        a = (self.w[rows] + torch.eye(len(self.deg))[rows]) / torch.sqrt(self.deg[rows, None] * self.deg[None])
        return torch.relu(a @ conv.get_submodule("lin")(h) + conv.get_parameter("bias"))

    @torch.no_grad()
    def robot_layer1(self, i: int) -> np.ndarray:
        """Robot i's features after the first graph layer: its contribution to the first exchange."""
        return self._layer(0, self.x0, [i])[0].numpy()

    @torch.no_grad()
    def scores(self, robots_h1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Every robot's robot-goal (N, M) and goal-dock (N, M, D) scores from every robot's exchanged
        layer-1 features (N, 128): the second graph layer and the heads, for the whole team."""
        n, m = self.n, self.m
        h1 = torch.cat([torch.as_tensor(robots_h1, dtype=torch.float32), self._layer(0, self.x0, slice(n, None))])
        h2 = self._layer(1, h1, slice(None))[None]
        rg = torch.as_tensor(self.enc.rg[None], dtype=torch.float32)
        gd = torch.as_tensor(self.enc.gd[None], dtype=torch.float32)
        s_rg, s_gd = self.net.pair_scores(h2[:, :n], h2[:, n : n + m], h2[:, n + m :], rg, gd)
        return s_rg[0].numpy(), s_gd[0].numpy()


def decide(costs: Costs, n_goals: int, s_rg: np.ndarray, s_gd: np.ndarray) -> Plan:
    """Scores (N, M') and (N, M', D) of an instance with virtual goals -> plan (`decode`, `repair`)."""
    goal, dock = decode(s_rg, s_gd, n_goals)
    goal, dock = repair(costs.journey, costs.budget, goal, dock, n_goals)
    return Plan(tuple(None if g >= n_goals else int(g) for g in goal), tuple(int(k) for k in dock))


def degree(w_neighbours: Tensor) -> Tensor:
    """A node's GCN degree: 1 (its self-loop) plus the weights of its edges."""
    return 1.0 + w_neighbours.sum()


def with_virtual_goals(instance: Instance) -> Instance:
    """With fewer goals than robots, one virtual goal per robot at its own position is appended."""
    if instance.n_goals >= instance.n_robots:
        return instance
    goals = np.vstack([instance.goals, instance.robots[:, :2]])
    return Instance(instance.robots, goals, instance.docks, instance.arena, instance.margin_wh)


def decode(s_rg: np.ndarray, s_gd: np.ndarray, n_goals: int, rounds: int = 20) -> tuple[np.ndarray, np.ndarray]:
    """Goal column and dock per robot from the scores. The Hungarian method on the robot-goal scores
    gives the goals, then on the goal-dock scores of the chosen goals the docks; then, while the total
    score (robot-goal plus goal-dock) grows, goals again given the docks and docks given the goals.
    Columns from `n_goals` on are virtual goals, robot i's at `n_goals + i`."""
    n = s_rg.shape[0]
    robots = np.arange(n)
    s = s_rg.astype(np.float64).copy()
    if s.shape[1] > n_goals:
        virtual = s[:, n_goals:]
        virtual[~np.eye(n, dtype=bool)] = -2 * NO_GOAL
        virtual[np.eye(n, dtype=bool)] -= NO_GOAL
    _, goal = linear_sum_assignment(-s)
    _, dock = linear_sum_assignment(-s_gd[robots, goal])
    total = (s[robots, goal] + s_gd[robots, goal, dock]).sum()
    for _ in range(rounds):
        _, new_goal = linear_sum_assignment(-(s + s_gd[robots, :, dock]))
        _, new_dock = linear_sum_assignment(-s_gd[robots, new_goal])
        new_total = (s[robots, new_goal] + s_gd[robots, new_goal, new_dock]).sum()
        if new_total <= total + 1e-9:
            break
        goal, dock, total = new_goal, new_dock, new_total
    return goal, dock


def repair(
    table: np.ndarray, budget: np.ndarray, goal: np.ndarray, dock: np.ndarray, n_goals: int
) -> tuple[np.ndarray, np.ndarray]:
    """Move goals and docks (swap with another robot, or take a free one) while a move reduces the
    number of stranded robots; among such moves the one with least energy. `table` holds the journey
    energies (N, M, D), virtual goals included."""
    n, cols, d = table.shape
    goal, dock = goal.copy(), dock.copy()
    robots = np.arange(n)

    def key(g: np.ndarray, k: np.ndarray) -> tuple[int, float]:
        e = table[robots, g, k]
        return int((e > budget).sum()), float(e.sum())

    current = key(goal, dock)
    while current[0] > 0:
        best, move = current, None
        for i in map(int, np.flatnonzero(table[robots, goal, dock] > budget)):
            free_goals = [c for c in range(n_goals) if c not in goal]
            free_docks = [k for k in range(d) if k not in dock]
            candidates = []
            for other in range(n):
                if other != i:
                    candidates += [(_swap(goal, i, other), dock), (goal, _swap(dock, i, other))]
            candidates += [(_put(goal, i, c), dock) for c in free_goals if goal[i] < n_goals]
            candidates += [(goal, _put(dock, i, c)) for c in free_docks]
            for g, k in candidates:
                if _legal(g, n_goals, cols) and (score := key(g, k)) < best:
                    best, move = score, (g, k)
        if move is None:
            break
        (goal, dock), current = move, best
    return goal, dock


def _swap(a: np.ndarray, i: int, j: int) -> np.ndarray:
    out = a.copy()
    out[[i, j]] = out[[j, i]]
    return out


def _put(a: np.ndarray, i: int, value: int) -> np.ndarray:
    out = a.copy()
    out[i] = value
    return out


def _legal(goal: np.ndarray, n_goals: int, cols: int) -> bool:
    """A robot may hold only a real goal or its own virtual one."""
    return all(c < n_goals or c == n_goals + i for i, c in enumerate(goal)) if cols > n_goals else True


class DecoderAllocator:
    """The GNN's decode and repair with no network: scored by minus the true energies (robot-goal:
    the first leg; goal-dock: the second leg after it), so that the decode's total score is minus the
    journeys' energy. The training-free baseline the network has to beat."""

    name = "hungarian"

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan:
        full = with_virtual_goals(instance)
        costs = Costs.of(full, model)
        return decide(costs, instance.n_goals, -costs.first, -(costs.journey - costs.first[..., None]))


class GNNAllocator:
    """The trained network as an `Allocator`: encode, score, decode, repair."""

    name = "gnn"

    def __init__(self, weights: Path = WEIGHTS, net: AllocatorGNN | None = None) -> None:
        if net is None:
            net = AllocatorGNN()
            net.load_state_dict(torch.load(weights, map_location="cpu", weights_only=True))
        self.net = net.eval()

    def allocate(self, instance: Instance, model: EnergyModel) -> Plan:
        full = with_virtual_goals(instance)
        costs = Costs.of(full, model)
        with torch.no_grad():
            s_rg, s_gd = self.net(batch([encode(full, model, costs)]))
        return decide(costs, instance.n_goals, s_rg[0].numpy(), s_gd[0].numpy())
