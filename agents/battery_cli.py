"""`dream battery discharge`: a constant-current discharge of the robot's pack to cut-off.

It steps the same `Battery` an agent steps, at the control tick, so the time it prints is what a
robot would see and the step cost it prints is what each agent tick pays for its battery.
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from dataclasses import dataclass

import numpy as np
from tqdm import tqdm

from agents.battery import INTERVAL, MODELS, Battery, nominal_current
from base.options import bounded
from base.platform import DT

log = logging.getLogger(__name__)


@dataclass
class Discharge:
    """The result of one discharge and its curves (one point per step, and the start)."""

    summary: dict
    time_s: list[float]
    voltage: list[float]
    soc: list[float]


def _current(text: str) -> float:
    if text == "nominal":
        return nominal_current()
    try:
        amps = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected 'nominal' or a current in A, got {text!r}") from None
    if not amps > 0:
        raise argparse.ArgumentTypeError(f"the discharge current must be > 0 A, got {text}")
    return amps


def _soc(text: str) -> float:
    soc = float(text)
    if not 0.0 <= soc <= 1.0:
        raise argparse.ArgumentTypeError(f"state of charge must be in 0..1, got {text}")
    return soc


def build_parser(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", choices=sorted(MODELS), default="dfn", help="PyBaMM cell model")
    parser.add_argument(
        "--current",
        type=_current,
        default="nominal",
        help="'nominal' (the robot's nominal power over the pack's mean loaded voltage) or A",
    )
    parser.add_argument("--soc", type=_soc, default=1.0, help="initial state of charge, 0..1")
    parser.add_argument("--mesh-points", type=int, help="mesh points per domain (PyBaMM's default: 20)")
    parser.add_argument(
        "--interval",
        type=bounded(float, 0),
        default=INTERVAL,
        help="s between the model's steps (0: step it every tick, as a model of its own)",
    )
    parser.add_argument(
        "--max-time",
        type=float,
        default=7200.0,
        help="give up after this much simulated time (s) if cut-off is not reached",
    )
    parser.add_argument("--json", metavar="PATH", help="write the result as JSON here")
    parser.add_argument("--plot", metavar="PATH.png", help="plot voltage and state of charge here")


def discharge(
    model: str,
    current_a: float,
    soc: float = 1.0,
    dt: float = DT,
    max_time_s: float = 7200.0,
    mesh_points: int | None = None,
    progress: bool = True,
    interval: float = INTERVAL,
) -> Discharge:
    """Draw `current_a` from a fresh pack in steps of `dt` until cut-off or `max_time_s`, the
    model stepped every `interval` s (0: every step)."""
    t0 = time.perf_counter()
    battery = Battery(model, initial_soc=soc, mesh_points=mesh_points, interval=interval)
    setup_s = time.perf_counter() - t0
    reading = battery.reading
    times, volts, socs, step_ms = [0.0], [reading.voltage], [reading.soc], []
    estimate = soc * battery.capacity_ah * 3600 / current_a
    with tqdm(
        total=round(min(estimate, max_time_s)),
        unit="s",
        file=sys.stderr,
        disable=not progress,
        desc=f"{model} discharge",
    ) as bar:
        while not reading.depleted and battery.time_s < max_time_s:
            start = time.perf_counter()
            reading = battery.draw_current(current_a, dt)
            step_ms.append((time.perf_counter() - start) * 1e3)
            times.append(battery.time_s)
            volts.append(reading.voltage)
            socs.append(reading.soc)
            bar.update(round(battery.time_s) - bar.n)
    # The first step also sets the solver up; it is counted in setup_s, not in the step cost.
    steady = np.array(step_ms[1:] or step_ms)
    summary = {
        "model": model,
        "current_a": current_a,
        "initial_soc": soc,
        "mesh_points": mesh_points,
        "interval_s": interval,
        "time_to_cutoff_s": battery.time_s if reading.depleted else None,
        "capacity_ah": current_a * battery.time_s / 3600,
        "energy_wh": reading.energy_wh,
        "pack_capacity_ah": battery.capacity_ah,
        "cutoff_v": battery.cutoff_v,
        "soc_at_cutoff": reading.soc,
        "steps": len(step_ms),
        "setup_s": setup_s + step_ms[0] / 1e3 if step_ms else setup_s,
        "step_ms_p50": float(np.percentile(steady, 50)) if steady.size else None,
        "step_ms_p95": float(np.percentile(steady, 95)) if steady.size else None,
    }
    return Discharge(summary, times, volts, socs)


def plot(result: Discharge, path: str) -> None:
    """Terminal voltage and state of charge against time, the paper's battery figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.summary
    fig, (ax_v, ax_soc) = plt.subplots(2, 1, sharex=True, figsize=(7, 5))
    ax_v.plot(result.time_s, result.voltage, color="tab:blue")
    ax_v.axhline(s["cutoff_v"], color="tab:red", linestyle="--", linewidth=1, label="cut-off")
    ax_v.set_ylabel("pack terminal voltage (V)")
    ax_v.legend(loc="upper right")
    ax_soc.plot(result.time_s, np.array(result.soc) * 100, color="tab:green")
    ax_soc.set_ylabel("state of charge (%)")
    ax_soc.set_xlabel("time (s)")
    ax_soc.set_ylim(0, 100)
    for ax in (ax_v, ax_soc):
        ax.grid(alpha=0.3)
    end = f"cut-off at {s['time_to_cutoff_s']:.0f} s" if s["time_to_cutoff_s"] else "no cut-off"
    fig.suptitle(f"{s['model'].upper()} constant-current discharge, {s['current_a']:.2f} A: {end}")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    result = discharge(
        args.model,
        args.current,
        args.soc,
        max_time_s=args.max_time,
        mesh_points=args.mesh_points,
        interval=args.interval,
    )
    s = result.summary
    if s["time_to_cutoff_s"] is None:
        log.warning("no cut-off within %.0f s of simulated time", args.max_time)
    else:
        print(
            f"{s['model']}: {s['current_a']:.3f} A from SoC {s['initial_soc']:.2f} reached cut-off "
            f"({s['cutoff_v']:.2f} V) at {s['time_to_cutoff_s']:.1f} s: {s['capacity_ah']:.3f} Ah, "
            f"{s['energy_wh']:.2f} Wh, SoC left {s['soc_at_cutoff']:.3f}"
        )
    print(
        f"step cost ({s['steps']} steps of {DT} s): p50 {s['step_ms_p50']:.2f} ms, "
        f"p95 {s['step_ms_p95']:.2f} ms; setup {s['setup_s']:.2f} s"
    )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(s, f, indent=2)
    if args.plot:
        plot(result, args.plot)
    return 0 if s["time_to_cutoff_s"] is not None else 1
