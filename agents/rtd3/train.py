"""`dream train policy`: train the RTD3 navigation policy (or the plain TD3 baseline) on one CPU core.

One robot in `NavEnv`, a curriculum over `world.scenario.CURRICULUM` (promotion when the success
rate over the last `--window` episodes at a level reaches `--promote`; `--dense` adds
`world.scenario.DENSE` as its last rung), and every `--eval-every`
steps a validation at the top level on fixed layouts that neither training nor `dream eval policy`
uses. The validation success is the learning curve (`curve.csv`, `curve.png`) and decides the
checkpoints: `actor.pt` (the actor alone, small) is rewritten whenever it improves. `last.pt` holds
everything needed to `--resume`: networks, optimisers, replay buffer, RNG states, curriculum; an
episode cut by an interruption is dropped.
"""

from __future__ import annotations

import argparse
import csv
import logging
import os
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from agents.rtd3.buffers import make_buffer
from agents.rtd3.env import VALIDATION_SEED_BASE, NavEnv
from agents.rtd3.evaluate import actor_controller, evaluate, reactive_controller
from agents.rtd3.networks import ACT_DIM, OBS_DIM, build, from_command
from agents.rtd3.td3 import TD3, TD3Config
from agents.rtd3.train_cli import build_parser as build_parser  # re-exported: the options live in a light module
from world.scenario import CURRICULUM, DENSE

log = logging.getLogger(__name__)

CURVE_FIELDS = ("env_steps", "episodes", "level", "success_rate", "val_success_rate", "val_collision_rate", "wall_s")


class Run:
    """Everything a training run carries from step to step, and its save/restore."""

    def __init__(self, args: argparse.Namespace) -> None:
        self.args = args
        torch.manual_seed(args.seed)
        actor, critic = build(args.arch)
        self.agent = TD3(actor, critic, TD3Config(gamma=args.gamma, tau=args.tau))
        self.buffer = make_buffer(args.buffer, args.buffer_size, OBS_DIM, ACT_DIM)
        self.rng = np.random.default_rng(args.seed)
        self.curriculum = CURRICULUM + ((DENSE,) if args.dense else ())
        self.top = len(self.curriculum) - 1
        self.level = 0 if args.curriculum else self.top
        self.env = NavEnv(
            self.curriculum[self.level],
            collision=args.collision,
            shaping=args.shaping,
            peers=args.peers,
            peer_policy=self.peer_actions,
            world_model=args.world,
        )
        self.env.reset(seed=args.seed)
        self.step = self.episode = 0
        self.window: deque[bool] = deque(maxlen=args.window)
        self.best = (-1.0, 0.0)  # (validation success, -collision rate) of actor.pt
        self.wall = 0.0  # training seconds before this process (resumed runs)

    def peer_actions(self, obs: np.ndarray) -> np.ndarray:
        """The peers drive with the learner's current actor, without exploration noise."""
        return self.agent.act(torch.from_numpy(obs.astype(np.float32))).numpy()

    def state_dict(self) -> dict:
        return {
            "agent": self.agent.state_dict(),
            "buffer": self.buffer.state_dict(),
            "step": self.step,
            "episode": self.episode,
            "level": self.level,
            "window": list(self.window),
            "best": list(self.best),
            "wall": self.wall,
            "rng": self.rng.bit_generator.state,
            "env_rng": self.env.np_random.bit_generator.state,
            "torch_rng": torch.get_rng_state(),
            "arch": self.args.arch,
            "buffer_kind": self.args.buffer,
            "eval_episodes": self.args.eval_episodes,
            "dense": self.args.dense,
        }

    def load_state_dict(self, state: dict) -> None:
        if (state["arch"], state["buffer_kind"]) != (self.args.arch, self.args.buffer):
            raise SystemExit(f"--resume: the run was {state['arch']} with a {state['buffer_kind']} buffer")
        if state.get("dense", False) != self.args.dense:
            raise SystemExit(f"--resume: the run was {'' if state.get('dense') else 'not '}trained with --dense")
        self.agent.load_state_dict(state["agent"])
        self.buffer.load_state_dict(state["buffer"])
        self.step, self.episode, self.level = int(state["step"]), int(state["episode"]), int(state["level"])
        self.window.extend(bool(s) for s in state["window"])
        self.best, self.wall = (float(state["best"][0]), float(state["best"][1])), float(state["wall"])
        if state.get("eval_episodes", 30) != self.args.eval_episodes:
            # a best measured on other validation layouts is no yardstick: the next validation sets it
            log.info("--eval-episodes changed: actor.pt is replaced by the next validation's actor")
            self.best = (-1.0, 0.0)
        self.rng.bit_generator.state = state["rng"]
        self.env.np_random.bit_generator.state = state["env_rng"]
        torch.set_rng_state(state["torch_rng"])
        self.env.set_level(self.curriculum[self.level])

    def noise(self) -> float:
        a = self.args
        frac = min(1.0, self.step / max(1, a.steps))
        return a.expl_noise + frac * (a.expl_noise_end - a.expl_noise)


def save(obj: dict, path: Path) -> None:
    """Write atomically, so that an interrupted save never leaves a broken checkpoint."""
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


def save_actor(run: Run, path: Path, val: dict) -> None:
    save(
        {
            "arch": run.args.arch,
            "state_dict": run.agent.actor.state_dict(),
            "meta": {
                "env_steps": run.step,
                "episodes": run.episode,
                "level": run.level,
                "seed": run.args.seed,
                "buffer": run.args.buffer,
                "val_success_rate": val["success_rate"],
                "val_collision_rate": val["collision_rate"],
            },
        },
        path,
    )


def plot_curve(csv_path: Path, png_path: Path, rungs: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    with csv_path.open() as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return
    steps = [int(r["env_steps"]) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(steps, [float(r["val_success_rate"]) for r in rows], label="validation success (top level)")
    ax.plot(steps, [float(r["success_rate"]) for r in rows], label="training success (current level)", alpha=0.6)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(0, 1.02)
    ax2 = ax.twinx()
    ax2.step(steps, [int(r["level"]) for r in rows], where="post", color="grey", ls=":", label="level")
    ax2.set_ylabel("curriculum level")
    ax2.set_yticks(range(rungs))
    fig.legend(loc="upper left", bbox_to_anchor=(0.08, 0.97), fontsize=8)
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


def validate(run: Run, val_env: NavEnv) -> dict:
    seeds = [VALIDATION_SEED_BASE + i for i in range(run.args.eval_episodes)]
    result = evaluate(val_env, actor_controller(run.agent.actor), seeds)
    run.agent.actor.eval()
    return result


def main(args: argparse.Namespace) -> int:
    torch.set_num_threads(args.threads)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    run = Run(args)
    last, curve = out / "last.pt", out / "curve.csv"
    if args.resume:
        if not last.is_file():
            raise SystemExit(f"--resume: no {last}")
        run.load_state_dict(torch.load(last, map_location="cpu", weights_only=True))
        log.info("resumed at step %d, level %d", run.step, run.level)
    else:
        with curve.open("w", newline="") as f:
            csv.writer(f).writerow(CURVE_FIELDS)
    val_env = NavEnv(CURRICULUM[-1], collision=args.collision, world_model=args.world)
    obs, _ = run.env.reset()
    warmup_steps = args.learning_starts if args.warmup_steps is None else args.warmup_steps
    reactive = reactive_controller() if args.warmup == "reactive" else None
    warmup = reactive(run.env.raw_observation) if reactive else None
    credit, t0 = 0.0, time.perf_counter()
    bar = tqdm(total=args.steps, initial=run.step, unit="step", mininterval=1.0, dynamic_ncols=True)
    try:
        while run.step < args.steps:
            if run.step < warmup_steps and warmup is None:
                action = run.rng.uniform(-1.0, 1.0, ACT_DIM).astype(np.float32)
            elif run.step < warmup_steps and warmup is not None:
                a = from_command(*warmup(obs))  # forward only: the learner's action space
                action = np.clip(a + run.rng.normal(0.0, run.noise(), ACT_DIM), -1.0, 1.0).astype(np.float32)
            else:
                a = run.agent.act(torch.from_numpy(obs).unsqueeze(0))[0].numpy()
                action = np.clip(a + run.rng.normal(0.0, run.noise(), ACT_DIM), -1.0, 1.0).astype(np.float32)
            next_obs, reward, terminated, truncated, info = run.env.step(action)
            run.buffer.add(obs, action, reward, next_obs, terminated, key=info["paper_reward"])
            obs = next_obs
            run.step += 1
            bar.update(1)
            if terminated or truncated:
                run.episode += 1
                if run.step > warmup_steps:  # the curriculum follows the learner, not the warm-up controller
                    run.window.append(info["outcome"] == "goal")
                if run.level < run.top and len(run.window) == args.window and np.mean(run.window) >= args.promote:
                    run.level += 1
                    run.window.clear()
                    run.env.set_level(run.curriculum[run.level])
                    log.info("step %d: promoted to level %d", run.step, run.level)
                obs, _ = run.env.reset()
                warmup = reactive(run.env.raw_observation) if reactive else None
                bar.set_postfix(
                    ep=run.episode, succ=f"{np.mean(run.window) if run.window else 0:.2f}", lvl=run.level, refresh=False
                )
            if run.step >= args.learning_starts:
                credit += args.utd
                while credit >= 1.0:
                    run.agent.update(run.buffer.sample(args.batch_size, run.rng))
                    credit -= 1.0
            if run.step % args.eval_every == 0 or run.step == args.steps:
                val = validate(run, val_env)
                wall = run.wall + time.perf_counter() - t0
                with curve.open("a", newline="") as f:
                    csv.writer(f).writerow(
                        [
                            run.step,
                            run.episode,
                            run.level,
                            f"{np.mean(run.window) if run.window else 0:.4f}",
                            f"{val['success_rate']:.4f}",
                            f"{val['collision_rate']:.4f}",
                            f"{wall:.1f}",
                        ]
                    )
                plot_curve(curve, out / "curve.png", len(run.curriculum))
                score = (val["success_rate"], -val["collision_rate"])
                if score > run.best:
                    run.best = score
                    save_actor(run, out / "actor.pt", val)
                bar.write(
                    f"step {run.step}: level {run.level}, validation success {val['success_rate']:.2f}, "
                    f"collisions {val['collision_rate']:.2f} (best {run.best[0]:.2f})"
                )
                run.wall, t0 = wall, time.perf_counter()
                save(run.state_dict(), last)
    finally:
        bar.close()
        run.env.close()
        val_env.close()
    return 0
