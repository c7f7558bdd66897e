"""What the robot's PyBaMM battery costs, and what stepping it at its own pace gives up.

Four parts, chosen with `--parts` (each writes its own section of docs/benchmarks.md):

- `step` (the default): the step cost of each model as an agent steps it (`Battery.draw` at the
  nominal power, one 0.1 s tick a step) on fresh packs, repeats interleaved across models so that
  load from other processes on a shared machine falls on all of them alike: for wall time and for
  the CPU time of the stepping thread, the median over repeats of each repeat's p50 and p95, with
  the spread (min to max) over repeats; and the lockstep speed of whole missions with each model.
- `accuracy`: a paced pack (`interval`, 1 s by default) against one stepped every tick
  (`interval=0`) on the same power trace down to cut-off, every tick compared: how far pacing moves
  the readings an agent publishes.
- `cpu`: the CPU per tick of the two, side by side, repeats interleaved: what pacing saves.
- `fork`: the CPU to build a `Battery` in a fresh process against after `os.fork()` from a parent
  that ran `prepare_battery`: what the fork server saves each agent at start-up.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import shlex
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.battery import INTERVAL, MODELS, Battery, load_pybamm, prepare_battery
from agents.power import nominal_power, power
from base.options import bounded
from base.platform import DT, OMEGA_MAX, V_MAX
from base.runtime import machine
from benchmarks.report import add_docs_argument, spread, write_section

#: part -> the section of docs/benchmarks.md it writes. `fork` runs first, while this process has
#: set up no solver (forking a process that has is what `prepare_battery` exists to avoid).
SECTIONS = {"fork": "battery-fork", "step": "battery", "accuracy": "battery-pacing", "cpu": "battery-pacing-cpu"}
#: (label, model, mesh points): PyBaMM's default mesh for each model, and the DFN's coarser option.
CASES = (("DFN", "dfn", None), ("SPMe", "spme", None), ("SPM", "spm", None), ("DFN, 10-point mesh", "dfn", 10))
#: States of charge that the fork part's builds cycle through (a build must not depend on it).
BUILD_SOCS = (1.0, 0.6, 0.2)
REPO = Path(__file__).resolve().parents[1]


def _loadavg() -> str:
    return " ".join(f"{x:.2f}" for x in os.getloadavg())


def _command() -> str:
    """The command as typed, for the report: `dream bench battery` and its options."""
    return "dream bench battery " + shlex.join(sys.argv[3:])


def _report(title: str, command: str, load_start: str, body: list[str]) -> str:
    """A part's markdown: what made it (command, machine, load at its start and end), then `body`."""
    where = f"Machine: {machine()}; load average {load_start} at start, {_loadavg()} at end."
    return "\n".join([f"## {title}", "", f"`{command}`", "", where, *body]) + "\n"


# --- step: the cost of one tick at the nominal power ------------------------------------------


def step_times_ms(model: str, steps: int, mesh_points: int | None = None) -> dict[str, np.ndarray]:
    """Wall and CPU time of `steps` nominal-power ticks on a fresh pack, after the set-up step.

    The CPU time of this thread is what the step itself costs; wall time adds the waits for a
    core that other processes hold, which is what an agent on a loaded machine sees.
    """
    battery = Battery(model, mesh_points=mesh_points)
    battery.draw(nominal_power(), DT)
    wall, cpu = np.empty(steps), np.empty(steps)
    for k in range(steps):
        w0, c0 = time.perf_counter(), time.thread_time()
        battery.draw(nominal_power(), DT)
        wall[k], cpu[k] = time.perf_counter() - w0, time.thread_time() - c0
    return {"wall": wall * 1e3, "cpu": cpu * 1e3}


def _cell(stats: dict[str, float], key: str) -> str:
    return f"{stats[key]:.2f} [{stats[key + '_min']:.2f}, {stats[key + '_max']:.2f}]"


def step_part(command: str, steps: int = 400, repeats: int = 3, fleet_runs: int = 3) -> tuple[str, dict]:
    """Every case's step cost and the fleet's lockstep speed: the markdown, and the figures."""
    load_start = _loadavg()
    per_case: dict[str, list[dict[str, float]]] = {label: [] for label, _, _ in CASES}
    for _ in range(repeats):
        for label, model, mesh_points in CASES:
            t = step_times_ms(model, steps, mesh_points)
            per_case[label].append(
                {f"{clock}_p{q}": float(np.percentile(t[clock], q)) for clock in ("wall", "cpu") for q in (50, 95)}
            )
    results: dict[str, dict[str, float]] = {}
    for label, runs in per_case.items():
        results[label] = {}
        for key in runs[0]:
            values = np.array([r[key] for r in runs])
            results[label].update(
                {key: float(np.median(values)), f"{key}_min": float(values.min()), f"{key}_max": float(values.max())}
            )
    body = [
        f"{steps} steps of {DT} s at the nominal {nominal_power():.0f} W per repeat, {repeats} repeats; "
        "milliseconds per step, median over repeats [min, max].",
        "",
        "| model | wall p50 | wall p95 | CPU p50 | CPU p95 |",
        "|---|---|---|---|---|",
    ]
    for label, r in results.items():
        cells = " | ".join(_cell(r, key) for key in ("wall_p50", "wall_p95", "cpu_p50", "cpu_p95"))
        body.append(f"| {label} | {cells} |")
    speeds = fleet_speeds(runs=fleet_runs) if fleet_runs else {}
    if speeds:
        body += [
            "",
            "Lockstep speed of whole missions with each battery model (sim s per wall s, "
            f"median [min-max] over seeds 0-{fleet_runs - 1}):",
            "",
            "| model | 3 robots | 8 robots |",
            "|---|---|---|",
        ]
        body += [f"| {m} | {spread(v[3])} | {spread(v[8])} |" for m, v in speeds.items()]
    markdown = _report("Battery models", command, load_start, body)
    return markdown, {"steps": steps, "repeats": repeats, "cases": results, "lockstep": speeds}


def fleet_speeds(runs: int) -> dict[str, dict[int, list[float]]]:
    """Sim seconds per wall second of real missions (world, agents, logger) with each model."""
    from benchmarks.system import fleet  # Zenoh and the fleet harness: only this part needs them

    tmp = Path(tempfile.mkdtemp(prefix="dream-battery-"))
    out: dict[str, dict[int, list[float]]] = {}
    for model in ("dfn", "spme", "spm"):
        out[model] = {}
        for robots in (3, 8):
            summaries = [
                fleet(tmp, "--robots", str(robots), "--seed", str(seed), "--battery-model", model)
                for seed in range(runs)
            ]
            out[model][robots] = [s["sim_time_s"] / s["world"]["wall_s"] for s in summaries]
    return out


# --- accuracy and cpu: paced against per-tick stepping ----------------------------------------


def power_trace(name: str, ticks: int) -> np.ndarray:
    """W each tick. 'constant': the nominal power. 'mission:SEED': what a robot on a mission draws
    through `agents.power.power`, driving (0.4-1 of top speed, turning a little), turning on the
    spot (0.5-1 of top turn rate) or standing, switching every 2-8 s, drawn from `SEED` so that
    every run and both packs see the same trace."""
    if name == "constant":
        return np.full(ticks, nominal_power())
    kind, _, seed = name.partition(":")
    if kind != "mission" or not seed.isdigit():
        raise ValueError(f"unknown power trace {name!r}: 'constant' or 'mission:SEED'")
    rng = random.Random(int(seed))
    out: list[float] = []
    while len(out) < ticks:
        leg, ticks_of_leg = rng.choice(("drive", "turn", "stand", "drive")), round(rng.uniform(2.0, 8.0) / DT)
        if leg == "drive":
            v, omega = rng.uniform(0.4, 1.0) * V_MAX, rng.uniform(-0.2, 0.2) * OMEGA_MAX
        elif leg == "turn":
            v, omega = 0.0, rng.choice((-1.0, 1.0)) * rng.uniform(0.5, 1.0) * OMEGA_MAX
        else:
            v, omega = 0.0, 0.0
        out += [power(v, omega)] * ticks_of_leg
    return np.array(out[:ticks])


@dataclass(frozen=True)
class Drawn:
    """One pack's readings over a power trace, tick by tick, and what drawing them cost."""

    soc: np.ndarray
    voltage: np.ndarray  # V, pack
    energy_wh: np.ndarray
    cutoff: int | None  # the tick at which it was depleted, if it was
    cpu_s: float  # CPU time of this thread over the draws (not the build)


def draw_trace(model: str, soc: float, powers: np.ndarray, interval: float) -> Drawn:
    """Draw `powers` tick by tick from a fresh pack stepped every `interval` s, up to and with the
    first depleted tick. The build and the warm-up step are outside the CPU time."""
    battery = Battery(model, soc, interval=interval)
    rows: list[tuple[float, float, float]] = []
    cutoff = None
    start = time.thread_time()
    for p in powers:
        reading = battery.draw(float(p), DT)
        rows.append((reading.soc, reading.voltage, reading.energy_wh))
        if reading.depleted:
            cutoff = len(rows) - 1
            break
    cpu_s = time.thread_time() - start
    soc_, voltage, energy = np.array(rows).T
    return Drawn(soc_, voltage, energy, cutoff, cpu_s)


def compare(ref: Drawn, got: Drawn) -> dict[str, float | int | None]:
    """How far `got`'s readings are from `ref`'s over the ticks both have: state of charge (absolute),
    voltage (relative, per tick, in %), energy (relative, at the last such tick), cut-off (ticks)."""
    n = min(len(ref.soc), len(got.soc))
    v_err = np.abs(got.voltage[:n] / ref.voltage[:n] - 1.0) * 100
    later = None if ref.cutoff is None or got.cutoff is None else got.cutoff - ref.cutoff
    return {
        "ticks": len(ref.soc),
        "cutoff_ticks_later": later,
        "soc_err_max": float(np.max(np.abs(got.soc[:n] - ref.soc[:n]))),
        "v_err_max_pct": float(np.max(v_err)),
        "v_err_p99_pct": float(np.percentile(v_err, 99)),
        "energy_err": float(got.energy_wh[n - 1] / ref.energy_wh[n - 1] - 1.0),
    }


def _ms_per_tick(drawn: Drawn) -> float:
    return drawn.cpu_s / len(drawn.soc) * 1e3


def accuracy_part(
    command: str, models: list[str], traces: list[str], start_soc: float, interval: float, max_ticks: int
) -> tuple[str, dict]:
    """Every model on every trace, stepped every tick and paced: their readings compared."""
    load_start = _loadavg()
    rows: list[dict[str, Any]] = []
    for model in models:
        for name in traces:
            powers = power_trace(name, max_ticks)
            ref, got = draw_trace(model, start_soc, powers, 0.0), draw_trace(model, start_soc, powers, interval)
            cpu = {"cpu_ms_per_tick_every": _ms_per_tick(ref), "cpu_ms_per_tick_paced": _ms_per_tick(got)}
            rows.append({"model": model, "trace": name, **compare(ref, got), **cpu})
    body = [
        f"From state of charge {start_soc} to cut-off (or {max_ticks} ticks of {DT} s), a pack stepped every "
        f"{interval:g} s against one stepped every tick (`interval=0`) on the same trace, every tick compared: "
        "state of charge error absolute, voltage error relative per tick, energy relative at the last tick "
        "both have; CPU of the draws over the trace, per tick, each way (one run each).",
        "",
        "| model | trace | ticks | cut-off (ticks later) | max SoC error | max voltage error | p99 | energy "
        "| CPU ms/tick, every tick | paced |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        cut = "no cut-off" if r["cutoff_ticks_later"] is None else f"{r['cutoff_ticks_later']:+d}"
        body.append(
            f"| {MODELS[r['model']]} | {r['trace']} | {r['ticks']} | {cut} | {r['soc_err_max']:.1e} "
            f"| {r['v_err_max_pct']:.3f} % | {r['v_err_p99_pct']:.3f} % | {r['energy_err']:+.1e} "
            f"| {r['cpu_ms_per_tick_every']:.2f} | {r['cpu_ms_per_tick_paced']:.2f} |"
        )
    markdown = _report("Battery: paced against per-tick stepping", command, load_start, body)
    return markdown, {"start_soc": start_soc, "interval": interval, "max_ticks": max_ticks, "rows": rows}


def cpu_part(
    command: str, models: list[str], trace: str, start_soc: float, interval: float, ticks: int, repeats: int
) -> tuple[str, dict]:
    """CPU per tick stepped every tick and paced, on fresh packs, repeats interleaved across both
    and the models so that a busy moment of the machine falls on all of them alike."""
    load_start = _loadavg()
    powers = power_trace(trace, ticks)
    ms: dict[str, dict[float, list[float]]] = {m: {0.0: [], interval: []} for m in models}
    for _ in range(repeats):
        for model in models:
            for each in ms[model]:
                ms[model][each].append(_ms_per_tick(draw_trace(model, start_soc, powers, each)))
    body = [
        f"Thread CPU per tick (ms) over the first {ticks} ticks of {trace} from state of charge {start_soc} "
        f"(fewer if cut off), median [min-max] of {repeats} fresh packs each way, interleaved.",
        "",
        f"| model | every tick (`interval=0`) | `interval={interval:g}` | ratio of medians |",
        "|---|---|---|---|",
    ]
    for model, by in ms.items():
        ratio = np.median(by[0.0]) / np.median(by[interval])
        body.append(f"| {MODELS[model]} | {spread(by[0.0])} | {spread(by[interval])} | {ratio:.1f}x |")
    markdown = _report("Battery: CPU per tick, paced against per-tick stepping", command, load_start, body)
    figures = {m: {"every_tick_ms": by[0.0], "paced_ms": by[interval]} for m, by in ms.items()}
    return markdown, {"trace": trace, "start_soc": start_soc, "interval": interval, "ticks": ticks, "ms": figures}


# --- fork: building a Battery in a fresh process, and after a fork from a prepared parent ----


def build_cost(model: str, soc: float) -> dict[str, float]:
    """CPU (all of this process's threads) and wall seconds to build one `Battery`, its solver and
    warm-up step included: what an agent pays before its first tick."""
    c0, w0 = time.process_time(), time.perf_counter()
    Battery(model, soc)
    return {"cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0}


def fresh_child(model: str, soc: float) -> None:
    """In a new interpreter: import PyBaMM, then build; print both costs as JSON."""
    c0 = time.process_time()
    load_pybamm()
    print(json.dumps({"import_cpu_s": time.process_time() - c0, **build_cost(model, soc)}))


def fresh_build(model: str, soc: float) -> dict[str, float]:
    """`build_cost` in a fresh process, as an agent started on its own pays it."""
    code = "import sys; from benchmarks.battery import fresh_child; fresh_child(sys.argv[1], float(sys.argv[2]))"
    out = subprocess.run(
        [sys.executable, "-c", code, model, str(soc)], cwd=REPO, capture_output=True, text=True, check=True
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def forked_build(model: str, soc: float) -> dict[str, float]:
    """`build_cost` in a child forked from this process, as the fork server's agents pay it; the
    child sends it through a pipe and leaves with `os._exit`, never back into this program."""
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            os.close(read)
            os.write(write, json.dumps(build_cost(model, soc)).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        data = pipe.read()
    _, status = os.waitpid(pid, 0)
    if status != 0 or not data:
        raise RuntimeError(f"the forked build of {model} failed (wait status {status})")
    return json.loads(data)


def fork_part(command: str, models: list[str], repeats: int) -> tuple[str, dict]:
    """Per model: builds in fresh processes, `prepare_battery` once here, then builds in forked
    children, cycling through `BUILD_SOCS`."""
    load_start = _loadavg()
    load_pybamm()
    figures: dict[str, dict] = {}
    for model in models:
        socs = [BUILD_SOCS[k % len(BUILD_SOCS)] for k in range(repeats)]
        fresh = [fresh_build(model, soc) for soc in socs]
        c0 = time.process_time()
        prepare_battery(model)
        prepare_cpu = time.process_time() - c0
        forked = [forked_build(model, soc) for soc in socs]
        figures[model] = {"fresh": fresh, "prepare_cpu_s": prepare_cpu, "forked": forked}
    body = [
        f"CPU seconds (all threads of the process) to build a `Battery` and take its warm-up step, median "
        f"[min-max] of {repeats} builds at states of charge {', '.join(map(str, BUILD_SOCS))} in turn: "
        "in a fresh process (after importing PyBaMM, whose import is shown apart: numpy was loaded before it), and in a child forked "
        "from this process after `prepare_battery` (run once, here: its CPU).",
        "",
        "| model | import PyBaMM, fresh | build, fresh process | `prepare_battery`, once | build, forked child "
        "| wall, fresh | wall, forked |",
        "|---|---|---|---|---|---|---|",
    ]
    for model, f in figures.items():
        cells = [
            spread([b["import_cpu_s"] for b in f["fresh"]]),
            spread([b["cpu_s"] for b in f["fresh"]]),
            f"{f['prepare_cpu_s']:.3g}",
            spread([b["cpu_s"] for b in f["forked"]]),
            spread([b["wall_s"] for b in f["fresh"]]),
            spread([b["wall_s"] for b in f["forked"]]),
        ]
        body.append(f"| {MODELS[model]} | " + " | ".join(cells) + " |")
    markdown = _report("Battery: build in a fresh process, and after a fork", command, load_start, body)
    return markdown, {"repeats": repeats, "models": figures}


# --- the command ------------------------------------------------------------------------------


def _choices(allowed: tuple[str, ...] | list[str]) -> Callable[[str], list[str]]:
    """An argparse type: a comma-separated list of some of `allowed`."""

    def parse(text: str) -> list[str]:
        items = [s.strip() for s in text.split(",") if s.strip()]
        wrong = [s for s in items if s not in allowed]
        if wrong or not items:
            raise argparse.ArgumentTypeError(f"choose from {', '.join(allowed)}, comma-separated; got {text!r}")
        return items

    return parse


def _trace(text: str) -> str:
    try:
        power_trace(text, 1)
    except ValueError as err:
        raise argparse.ArgumentTypeError(str(err)) from None
    return text


def _traces(text: str) -> list[str]:
    return [_trace(s.strip()) for s in text.split(",") if s.strip()]


def _soc(text: str) -> float:
    soc = float(text)
    if not 0.0 < soc <= 1.0:
        raise argparse.ArgumentTypeError(f"state of charge must be in (0, 1], got {text}")
    return soc


def build_parser(parser: argparse.ArgumentParser) -> None:
    add_docs_argument(parser, *SECTIONS.values())
    parser.add_argument(
        "--parts",
        type=_choices(tuple(SECTIONS)),
        default="step",
        help="comma-separated: step (step cost, lockstep speed), accuracy and cpu (paced against per-tick "
        "stepping), fork (build in a fresh process against after a fork)",
    )
    parser.add_argument("--json", type=Path, default=None, metavar="PATH", help="write the figures as JSON here")
    parser.add_argument("--fleet-runs", type=int, default=3, help="step: missions per model and fleet size (0: none)")
    parser.add_argument("--steps", type=int, default=400, help="step: steps per model and repeat (>= 300)")
    parser.add_argument("--repeats", type=int, default=3, help="step, cpu: fresh packs per model; fork: builds")
    parser.add_argument("--models", type=_choices(list(MODELS)), default="dfn,spm", help="accuracy, cpu, fork: models")
    parser.add_argument("--start-soc", type=_soc, default=1.0, help="accuracy, cpu: initial state of charge")
    parser.add_argument(
        "--interval", type=bounded(float, 0, strict=True), default=INTERVAL, help="accuracy, cpu: the paced pack's s"
    )
    parser.add_argument(
        "--traces",
        type=_traces,
        default="constant,mission:1,mission:2,mission:3",
        help="accuracy: power traces, 'constant' (nominal power) or 'mission:SEED', comma-separated",
    )
    parser.add_argument("--max-ticks", type=int, default=12000, help="accuracy: give up after this many ticks")
    parser.add_argument("--cpu-trace", type=_trace, default="mission:1", help="cpu: the power trace")
    parser.add_argument("--cpu-ticks", type=int, default=1000, help="cpu: ticks per pack")


def main(args: argparse.Namespace) -> int:
    command = _command()
    parts = {
        "fork": lambda: fork_part(command, args.models, args.repeats),
        "step": lambda: step_part(command, args.steps, args.repeats, args.fleet_runs),
        "accuracy": lambda: accuracy_part(
            command, args.models, args.traces, args.start_soc, args.interval, args.max_ticks
        ),
        "cpu": lambda: cpu_part(
            command, args.models, args.cpu_trace, args.start_soc, args.interval, args.cpu_ticks, args.repeats
        ),
    }
    figures: dict[str, object] = {"command": command, "machine": machine()}
    for part in (p for p in SECTIONS if p in args.parts):
        markdown, figures[part] = parts[part]()
        print(markdown, flush=True)
        if args.out:
            write_section(SECTIONS[part], markdown, args.out)
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))
    return 0
