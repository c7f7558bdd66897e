"""RTD3 navigation: the real environments, real torch networks and the real training entry point."""

from __future__ import annotations

import argparse
import csv
import functools
import json
import math
import subprocess
import sys
from collections.abc import Callable

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test

from agents.controller import DEFAULT_WEIGHTS, load_actor
from agents.observation import Observation
from agents.policy_api import load_policy
from agents.rtd3 import evaluate as rtd3_eval
from agents.rtd3 import train
from agents.rtd3.buffers import CategorizedReplayBuffer, ReplayBuffer, balanced_split, proportional_split
from agents.rtd3.env import COLLISION_REWARD, GOAL_REWARD, NavEnv, step_limit
from agents.rtd3.multi_env import MultiNavEnv
from agents.rtd3.networks import build, parameter_counts, to_command
from agents.rtd3.td3 import TD3
from agents.shield import SafetyShield
from agents.turn_first import TurnFirst
from base.platform import DT, OMEGA_MAX, V_MAX
from mapping.grid import CELL
from protocol.messages import MissionSpec, Obstacle, Pose2D
from world.scenario import Level, generate

torch.set_num_threads(1)


def test_nav_env_passes_gymnasium_checker() -> None:
    for level in (0, "top"):
        env = NavEnv(level)
        check_env(env, skip_render_check=True)
        env.close()


def test_multi_env_passes_pettingzoo_parallel_api_test() -> None:
    env = MultiNavEnv(robots=3)
    parallel_api_test(env, num_cycles=200)
    env.close()


def test_lone_robot_reaches_goal_and_wall_is_a_collision() -> None:
    env = NavEnv(Level(obstacles=0, goal_distance=(2.0, 4.0)))
    obs, _ = env.reset(seed=1)
    total, info, done = 0.0, {}, False
    while not done:
        o = env.raw_observation()
        action = np.array([1.0 if abs(o.goal_angle) < 0.3 else -1.0, np.clip(2 * o.goal_angle, -1, 1)])
        obs, reward, terminated, truncated, info = env.step(action)
        total += reward
        done = terminated or truncated
    assert info["outcome"] == "goal" and reward == GOAL_REWARD
    assert info["path_length"] >= info["start_distance"] - env.mission.goal_radius
    env.reset(options={"layout_seed": 3})
    while True:  # full speed ahead, no turning: the wall comes, at the latest
        _, reward, terminated, truncated, info = env.step(np.array([1.0, 0.0]))
        if terminated or truncated:
            break
    assert info["outcome"] == "collision" and reward == COLLISION_REWARD
    env.close()


def test_peers_drive_with_their_policy_and_stop_when_done() -> None:
    """Training with peers: they get the policy's actions for their own observations, stand still
    once at their goal or in contact; the learner is left to its own actions."""

    def toward_goal(obs: np.ndarray) -> np.ndarray:  # obs[:, 31] is the goal angle over pi
        return np.stack([np.ones(len(obs)), np.clip(4 * obs[:, 31], -1, 1)], axis=1)

    env = NavEnv(Level(obstacles=0, goal_distance=(2.0, 4.0)), peers=3, peer_policy=toward_goal)
    check_env(env, skip_render_check=True)
    env.reset(seed=2)
    starts = [(r.x, r.y) for r in env.world.robots]
    for _ in range(300):  # the learner stands still; the peers drive to their goals and stop
        env.step(np.array([-1.0, 0.0]))
        if not env._moving:
            break
    assert not env._moving
    assert all(math.hypot(r.x - x, r.y - y) > 1.0 for r, (x, y) in zip(env.world.robots[1:], starts[1:]))
    assert env.world.robots[0].distance == 0.0
    with pytest.raises(ValueError):
        NavEnv(peers=1)
    env.close()


def test_shaping_pays_progress_and_is_off_by_default() -> None:
    rewards = {}
    for k in (0.0, 10.0):
        env = NavEnv(0, shaping=k)
        env.reset(options={"layout_seed": 5})
        total, paper = 0.0, 0.0
        for _ in range(30):
            _, r, terminated, truncated, info = env.step(np.array([0.5, 0.3]))
            total, paper = total + r, paper + info["paper_reward"]
            if terminated or truncated:
                break
        rewards[k] = (total, paper, env.start_distance - env.raw_observation().goal_distance)
        env.close()
    assert rewards[0.0][0] == pytest.approx(rewards[0.0][1])
    total, paper, progress = rewards[10.0]
    assert total - paper == pytest.approx(10.0 * progress, abs=1e-6)


def test_step_limit_scales_with_far_goals() -> None:
    assert step_limit(3.0) == 250
    assert step_limit(8.0) == 320


def test_proportional_split_arithmetic() -> None:
    assert proportional_split((3, 5, 2), 64) == (19, 32, 13)  # 19.2 -> 19, 32 -> 32, rest 13
    assert proportional_split((10, 80, 10), 100) == (10, 80, 10)
    assert proportional_split((0, 7, 0), 32) == (0, 32, 0)
    assert proportional_split((1, 2, 0), 2) == (0, 2, 0)  # B- empty: its remainder goes to B0
    for sizes in [(1, 1000, 3), (17, 5, 900), (0, 1, 1)]:
        n = proportional_split(sizes, 256)
        assert sum(n) == 256 and all(k == 0 for k, s in zip(n, sizes) if s == 0)


def test_balanced_split_arithmetic() -> None:
    assert balanced_split((5, 100, 7), 64) == (21, 22, 21)
    assert balanced_split((5, 100, 0), 64) == (32, 32, 0)
    assert balanced_split((0, 0, 9), 10) == (0, 0, 10)


def test_categorized_buffer_samples_the_split_by_reward() -> None:
    buf = CategorizedReplayBuffer(100, 34, 2, split="proportional")
    for reward, count in ((GOAL_REWARD, 3), (0.3, 5), (COLLISION_REWARD, 2)):
        for _ in range(count):
            buf.add(np.zeros(34), np.zeros(2), reward, np.zeros(34), reward != 0.3)
    assert buf.sizes() == (3, 5, 2)
    batch = buf.sample(64, np.random.default_rng(0))
    assert batch.obs.shape == (64, 34) and batch.obs.dtype == torch.float32
    r = batch.rewards
    assert ((r == GOAL_REWARD).sum(), (r == 0.3).sum(), (r == COLLISION_REWARD).sum()) == (19, 32, 13)
    assert torch.equal(batch.dones, (r != torch.tensor(0.3)).float())
    uniform = ReplayBuffer(10, 34, 2)
    for i in range(15):
        uniform.add(np.full(34, i), np.zeros(2), float(i), np.zeros(34), False)
    assert len(uniform) == 10 and uniform.sample(50, np.random.default_rng(0)).rewards.min() >= 5


@pytest.mark.parametrize("arch", ["rtd3", "td3"])
def test_every_critic_parameter_gets_a_gradient_and_trains(arch: str) -> None:
    torch.manual_seed(0)
    actor, critic = build(arch)
    obs, act = torch.rand(16, 34), torch.rand(16, 2) * 2 - 1
    q1, q2 = critic(obs, act)
    (q1.sum() + q2.sum()).backward()
    for name, p in critic.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    agent = TD3(actor, critic)
    before = {n: p.detach().clone() for n, p in critic.named_parameters()}
    actor_before = {n: p.detach().clone() for n, p in actor.named_parameters()}
    batch = ReplayBuffer(32, 34, 2)
    rng = np.random.default_rng(0)
    for _ in range(32):
        batch.add(rng.random(34), rng.uniform(-1, 1, 2), rng.normal(), rng.random(34), False)
    for _ in range(2):  # the actor moves on every 2nd critic update
        agent.update(batch.sample(32, rng))
    for name, p in critic.named_parameters():
        assert not torch.equal(p, before[name]), f"critic {name} did not change"
    for name, p in actor.named_parameters():
        assert not torch.equal(p, actor_before[name]), f"actor {name} did not change"
    for name, p in agent.critic_target.named_parameters():
        assert not torch.equal(p, before[name]), f"target critic {name} did not move"


def test_actor_is_at_most_a_quarter_of_td3() -> None:
    rtd3, td3 = parameter_counts("rtd3"), parameter_counts("td3")
    assert rtd3["actor_params"] * 4 <= td3["actor_params"]
    assert rtd3["actor_params"] == 34 * 256 + 256 + 2 * 256 + 256 * 128 + 128 + 2 * 128 + 128 * 2 + 2


def _train_args(tmp_path, *more: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    train.build_parser(parser)
    argv = [
        "--steps",
        "300",
        "--seed",
        "3",
        "--out",
        str(tmp_path),
        "--learning-starts",
        "100",
        "--batch-size",
        "32",
        "--eval-every",
        "150",
        "--eval-episodes",
        "2",
        "--warmup",
        "reactive",
        "--warmup-steps",
        "150",
        "--shaping",
        "10",
    ]
    return parser.parse_args(argv + list(more))


def test_tiny_training_run_writes_checkpoint_curve_and_resumes(tmp_path) -> None:
    assert train.main(_train_args(tmp_path)) == 0
    for name in ("actor.pt", "last.pt", "curve.csv", "curve.png"):
        assert (tmp_path / name).is_file(), name
    assert (tmp_path / "actor.pt").stat().st_size < 400_000
    with (tmp_path / "curve.csv").open() as f:
        assert [int(r["env_steps"]) for r in csv.DictReader(f)] == [150, 300]
    actor = load_actor(tmp_path / "actor.pt")
    assert sum(p.numel() for p in actor.parameters()) == parameter_counts("rtd3")["actor_params"]
    assert train.main(_train_args(tmp_path, "--steps", "450", "--resume")) == 0
    with (tmp_path / "curve.csv").open() as f:
        assert [int(r["env_steps"]) for r in csv.DictReader(f)] == [150, 300, 450]


def test_policy_api_agrees_with_the_observation_code_path(tmp_path) -> None:
    torch.manual_seed(1)
    actor, _ = build("rtd3")
    torch.save({"arch": "rtd3", "state_dict": actor.state_dict()}, tmp_path / "a.pt")
    bare = load_policy(tmp_path / "a.pt", shield=False, turn_first=False)
    shielded = load_policy(tmp_path / "a.pt", turn_first=False)
    driven, align = load_policy(tmp_path / "a.pt"), TurnFirst()  # as the agents drive: turn first, shield
    actor.eval()
    rng = np.random.default_rng(0)
    for _ in range(5):
        ranges = rng.uniform(0.1, 6.0, 180)
        d, a, v, w = rng.uniform(0, 12), rng.uniform(-math.pi, math.pi), rng.uniform(0, 0.5), rng.uniform(-1, 1)
        obs = Observation.from_raw(ranges, d, a, v, w)
        expected = to_command(actor(torch.from_numpy(obs.vector())[None])[0].detach().numpy())
        assert np.allclose(bare(ranges, d, a, v, w), expected, atol=1e-6)
        assert np.allclose(shielded(ranges, d, a, v, w), SafetyShield().filter(obs, *expected), atol=1e-6)
        assert np.allclose(driven(ranges, d, a, v, w), SafetyShield().filter(obs, *align(obs, expected)), atol=1e-6)
        v_cmd, w_cmd = shielded(ranges, d, a, v, w)
        assert 0.0 <= v_cmd <= 0.5 and -1.0 <= w_cmd <= 1.0


def test_policy_api_imports_without_pybullet_or_zenoh() -> None:
    code = "import sys, agents.policy_api; sys.exit(any(m in sys.modules for m in ('pybullet', 'zenoh', 'world.core')))"
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_eval_seeds_are_disjoint_from_training_and_validation() -> None:
    from agents.rtd3.env import EVAL_SEED_BASE, VALIDATION_SEED_BASE

    assert min(rtd3_eval.eval_seeds(0, 10)) >= EVAL_SEED_BASE > VALIDATION_SEED_BASE
    assert set(rtd3_eval.eval_seeds(0, 200)).isdisjoint(rtd3_eval.eval_seeds(1, 200))
    validation = rtd3_eval.eval_seeds(0, 300, "validation")
    assert (
        min(validation) == VALIDATION_SEED_BASE and max(rtd3_eval.eval_seeds(999, 300, "validation")) < EVAL_SEED_BASE
    )


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no shipped weights yet")
def test_shipped_weights_pass_a_short_evaluation(tmp_path) -> None:
    parser = argparse.ArgumentParser()
    rtd3_eval.build_parser(parser)
    out = tmp_path / "eval.json"
    assert rtd3_eval.main(parser.parse_args(["--episodes", "30", "--seed", "7", "--json", str(out)])) == 0
    result = json.loads(out.read_text())
    # these 30 episodes gave 29 successes and 1 collision when the weights shipped; 200 episodes give
    # 100 % (seed 1), 97.5 % (seeds 2 and 3), docs/policy.md
    assert result["episodes"] == 30 and result["success_rate"] >= 0.9 and result["collision_rate"] <= 0.1


def _to_goal(raw: Callable[[], Observation], speed: float = 1.0) -> Callable[[np.ndarray], tuple[float, float]]:
    """Turns to the goal on the spot, then drives at `speed` times the top speed steering at it:
    reaches any goal in sight."""

    def control(obs: np.ndarray) -> tuple[float, float]:
        a = raw().goal_angle
        return (speed * V_MAX if abs(a) < 0.3 else 0.0), float(np.clip(2 * a, -1, 1)) * OMEGA_MAX

    return control


def test_score_of_an_episode_is_barns_formula() -> None:
    level = Level(obstacles=0, goal_distance=(2.0, 4.0))
    seeds = rtd3_eval.eval_seeds(0, 2)
    env = NavEnv(level)
    runs = [rtd3_eval.run_episode(env, _to_goal, s) for s in seeds]
    assert rtd3_eval.evaluate(env, _to_goal, seeds)["mean_score"] == pytest.approx(np.mean([r["score"] for r in runs]))
    slow = rtd3_eval.run_episode(env, functools.partial(_to_goal, speed=0.3), seeds[0])
    assert runs[0]["score"] == 0.5 and 0.25 < slow["score"] < 0.45  # full speed hits the clip, 30 % of it does not
    runs.append(slow)
    env.close()
    multi = MultiNavEnv(2, level)
    runs += rtd3_eval.run_multi_episode(multi, _to_goal, seeds[0])
    multi.close()
    for r in runs:
        t, t_opt = r["steps"] * DT, r["t_opt_s"]
        assert r["outcome"] == "goal" and not r["no_path"]
        assert r["score"] == pytest.approx(t_opt / min(max(t, 2 * t_opt), 8 * t_opt))
        assert 0.125 <= r["score"] <= 0.5


def test_optimal_time_on_an_empty_arena_is_the_straight_line() -> None:
    for seed in range(3):
        spec = generate(2, seed, Level(obstacles=0))
        for k, (s, g) in enumerate(zip(spec.starts, spec.goals)):
            t_opt, found = rtd3_eval.optimal_time(spec, k)
            assert found and t_opt * V_MAX == pytest.approx(math.hypot(g.x - s.x, g.y - s.y), abs=2 * CELL)


def test_optimal_time_goes_round_an_obstacle_and_falls_back_to_the_straight_line() -> None:
    box = Obstacle(shape="box", x=0.0, y=0.0, size_x=1.0, size_y=1.0)
    spec = MissionSpec(obstacles=(box,), starts=(Pose2D(x=-3.0), Pose2D(x=-0.6)), goals=(Pose2D(x=3.0),) * 2)
    t_opt, found = rtd3_eval.optimal_time(spec, 0)
    # round the box, kept half a robot width from it: 2 * hypot(2.5, 0.67) + 1.0 = 6.2 m
    assert found and 6.1 < t_opt * V_MAX < 6.3
    # robot 1 starts 0.1 m from the box, where no robot fits: the straight line, and it says so
    assert rtd3_eval.optimal_time(spec, 1) == (3.6 / V_MAX, False)


def test_a_failed_episode_scores_zero() -> None:
    env = NavEnv(Level(obstacles=0, goal_distance=(2.0, 4.0)))
    run = rtd3_eval.run_episode(env, lambda raw: lambda obs: (V_MAX, 0.0), 3)  # straight on, into the wall
    env.close()
    assert run["outcome"] == "collision" and run["score"] == 0.0 and run["t_opt_s"] > 0.0
