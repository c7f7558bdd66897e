"""The battery: a real PyBaMM pack fed by the power model, driven by scripted paths in the world core.

Fast tests use the SPM (a step costs well under a millisecond); the DFN's 900 s discharge is slow.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from dataclasses import astuple, replace

import numpy as np
import pytest

import agents.battery
from agents import battery_cli
from agents.battery import CELLS_SERIES, Battery, BatteryReading, nominal_current, prepare_battery
from agents.power import K_OMEGA, K_V, P_IDLE, nominal_power, power
from base.platform import DT, OMEGA_MAX, V_MAX
from benchmarks.battery import Drawn, compare, power_trace
from protocol.messages import Pose2D
from world import scenario
from world.core import World
from world.scenario import Level


def test_power_model_is_idle_plus_motion() -> None:
    assert power(0.0, 0.0) == P_IDLE
    assert power(V_MAX, 0.0) == pytest.approx(P_IDLE + K_V * V_MAX)
    assert power(0.0, -OMEGA_MAX) == power(0.0, OMEGA_MAX) == pytest.approx(P_IDLE + K_OMEGA * OMEGA_MAX)
    assert P_IDLE < nominal_power() < power(V_MAX, OMEGA_MAX)


def test_soc_never_rises_while_drawing_current() -> None:
    battery = Battery("spm")
    readings = [battery.reading]
    for k in range(300):
        readings.append(battery.draw(power(V_MAX * (k % 7) / 6, OMEGA_MAX * (k % 3 - 1)), DT))
    socs = [r.soc for r in readings]
    assert all(b < a for a, b in zip(socs, socs[1:]))
    assert all(r.current > 0 for r in readings[1:])
    energies = [r.energy_wh for r in readings]
    assert all(b > a for a, b in zip(energies, energies[1:]))


def test_energy_drawn_grows_with_power() -> None:
    low, high = Battery("spm"), Battery("spm")
    for _ in range(200):
        a, b = low.draw(30.0, DT), high.draw(60.0, DT)
    # 20 s at 30 W is 0.1667 Wh; the model's energy is the integral of the pack's V·I.
    assert a.energy_wh == pytest.approx(30.0 * 20 / 3600, rel=0.02)
    assert b.energy_wh == pytest.approx(2 * a.energy_wh, rel=0.02)
    assert b.soc < a.soc


def test_depleted_at_cutoff_and_draw_is_safe_afterwards() -> None:
    battery = Battery("spm", initial_soc=0.05)
    for _ in range(2000):
        reading = battery.draw(nominal_power(), DT)
        if reading.depleted:
            break
    assert reading.depleted
    assert reading.voltage == pytest.approx(battery.cutoff_v, abs=0.01)
    assert 0.0 <= reading.soc < 0.05
    for _ in range(3):
        after = battery.draw(nominal_power(), DT)
        assert after.depleted and after.current == 0.0
        assert (after.soc, after.voltage) == (reading.soc, reading.voltage)
        assert after.energy_wh == reading.energy_wh


def test_empty_pack_is_depleted_at_the_first_load() -> None:
    reading = Battery("spm", initial_soc=0.0).draw(nominal_power(), DT)
    assert reading.depleted and reading.soc == 0.0
    # A load that pulls a nearly empty pack under cut-off at once: the solver cannot even start.
    overloaded = Battery("spm", initial_soc=0.01)
    assert overloaded.draw_current(100.0, DT).depleted
    assert overloaded.draw(nominal_power(), DT).depleted


def test_initial_soc_is_respected() -> None:
    full, half = Battery("spm", initial_soc=1.0), Battery("spm", initial_soc=0.5)
    # (less the 1 ms warm-up step at 0.1 A that every battery takes when built)
    assert (full.reading.soc, half.reading.soc) == (pytest.approx(1.0, abs=1e-6), pytest.approx(0.5, abs=1e-6))
    assert half.reading.voltage < full.reading.voltage  # open-circuit voltage falls with charge
    r = half.draw_current(2.0, 1.0)
    assert r.soc == pytest.approx(0.5 - 2.0 / 3600 / half.capacity_ah, rel=1e-3)


def test_dfn_on_a_coarse_mesh_steps_like_the_default() -> None:
    coarse, default = Battery("dfn", mesh_points=10), Battery("dfn")
    for _ in range(20):
        a, b = coarse.draw(nominal_power(), DT), default.draw(nominal_power(), DT)
    assert a.soc < 1.0 and a.soc == pytest.approx(b.soc, rel=1e-3)
    assert a.voltage == pytest.approx(b.voltage, abs=0.1)


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError):
        Battery("lead-acid")
    with pytest.raises(ValueError):
        Battery("spm", initial_soc=1.5)
    battery = Battery("spm")
    for bad in (-1.0, math.nan):
        with pytest.raises(ValueError):
            battery.draw(bad, DT)
    with pytest.raises(ValueError):
        battery.draw(10.0, 0.0)


def mission_power(ticks: int) -> list[float]:
    """What a robot on a mission draws each tick: driving, turning and standing in turn, 2-4 s each."""
    legs = ((0.8 * V_MAX, 0.1 * OMEGA_MAX), (0.0, OMEGA_MAX), (0.0, 0.0), (V_MAX, 0.0), (0.5 * V_MAX, -0.3 * OMEGA_MAX))
    out: list[float] = []
    while len(out) < ticks:
        v, omega = legs[len(out) // 30 % len(legs)]
        out += [power(v, omega)] * (20 + 10 * (len(out) // 30 % 3))
    return out[:ticks]


def discharge(pack: Battery, powers: list[float]) -> list[BatteryReading]:
    """The readings of `pack` drawing `powers` tick by tick, up to and with the first depleted one."""
    readings = []
    for p in powers:
        readings.append(pack.draw(p, DT))
        if readings[-1].depleted:
            break
    return readings


def flat(readings: list[BatteryReading]) -> list[float]:
    """The readings' fields one after another, as numbers."""
    return [float(x) for r in readings for x in astuple(r)]


@pytest.mark.parametrize("soc", [0.12, 0.117])  # two alignments of the model's steps with cut-off
def test_a_paced_battery_reads_as_one_stepped_every_tick_down_to_cut_off(soc: float) -> None:
    # From 12 % at about 37 W the pack is cut off after about 50 s, through the knee where the
    # voltage falls fastest, with the current jumping by up to 1 A every 2-4 s.
    powers = mission_power(1500)
    every = discharge(Battery("spm", soc, interval=0.0), powers)
    pack = Battery("spm", soc, interval=1.0)
    steps = 0
    solve = pack._solve

    def counted(*args: float) -> object:
        nonlocal steps
        steps += 1
        return solve(*args)

    pack._solve = counted  # type: ignore[method-assign]
    paced = discharge(pack, powers)
    assert every[-1].depleted and paced[-1].depleted and 300 < len(every) < 1500
    assert abs(len(paced) - len(every)) <= 1  # cut off within a tick
    for a, b in zip(every, paced):
        assert b.soc == pytest.approx(a.soc, abs=1e-3)
        assert b.voltage == pytest.approx(a.voltage, rel=1e-3)
        assert b.energy_wh == pytest.approx(a.energy_wh, rel=1e-3)
    assert steps < len(paced) / 2  # the model stepped at its own pace, not every tick


def test_a_prepared_model_builds_the_same_battery_for_any_state_of_charge(monkeypatch) -> None:
    monkeypatch.setattr(agents.battery, "_PREPARED", {})
    socs = (1.0, 0.5, 0.1)
    powers = mission_power(50)
    fresh = [discharge(Battery("spm", soc), powers) for soc in socs]
    prepare_battery("spm")
    assert agents.battery._PREPARED
    packs = [Battery("spm", soc) for soc in socs]  # one shared model, drawn from in turn
    cached: list[list[BatteryReading]] = [[] for _ in socs]
    for p in powers:
        for pack, readings in zip(packs, cached):
            readings.append(pack.draw(p, DT))
    for a, b in zip(fresh, cached):
        assert flat(b) == pytest.approx(flat(a), rel=1e-9, abs=0.0)


def test_a_battery_built_after_a_fork_from_the_prepared_model_reads_as_a_fresh_one(monkeypatch) -> None:
    """What the fork server does: prepare once, fork, build and step in the child."""
    monkeypatch.setattr(agents.battery, "_PREPARED", {})
    powers = mission_power(40)
    prepare_battery("spm")
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: never back into pytest
        code = 1
        try:
            readings = discharge(Battery("spm", 0.4), powers)
            os.write(write, json.dumps(flat(readings)).encode())
            code = 0
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read, "rb") as pipe:
        child = json.loads(pipe.read())
    assert os.waitpid(pid, 0)[1] == 0
    monkeypatch.setattr(agents.battery, "_PREPARED", {})
    fresh = discharge(Battery("spm", 0.4), powers)
    assert child == pytest.approx(flat(fresh), rel=1e-9, abs=0.0)


@pytest.fixture(scope="module")
def world() -> World:
    with World(scenario.generate(robots=1, seed=0, level=Level(obstacles=0))) as w:
        yield w


def drive(world: World, v: float, omega: float, seconds: float) -> tuple[float, float]:
    """Drive a fresh pack from the arena centre with a constant command: (distance m, energy Wh)."""
    world.place_robot(0, Pose2D(x=0.0, y=0.0, yaw=0.0))
    battery = Battery("spm")
    for _ in range(round(seconds / world.dt)):
        world.step({0: (v, omega)})
        robot = world.robots[0]
        reading = battery.draw(power(robot.v, robot.omega), world.dt)
    assert world.robots[0].collisions == 0
    return world.robots[0].distance, reading.energy_wh


def test_driving_farther_and_turning_cost_more_energy(world: World) -> None:
    still = drive(world, 0.0, 0.0, 6.0)
    slow = drive(world, 0.25 * V_MAX, 0.0, 6.0)
    fast = drive(world, V_MAX, 0.0, 6.0)
    longer = drive(world, V_MAX, 0.0, 7.0)
    turning = drive(world, V_MAX, 0.5 * OMEGA_MAX, 6.0)
    assert still[0] == 0.0 < slow[0] < fast[0] < longer[0]
    assert still[1] < slow[1] < fast[1] < longer[1]
    assert turning[0] == pytest.approx(fast[0], rel=1e-3)
    assert turning[1] > fast[1]


def test_discharge_command_writes_json_and_plot(tmp_path) -> None:
    parser = argparse.ArgumentParser()
    battery_cli.build_parser(parser)
    out, png = tmp_path / "d.json", tmp_path / "d.png"
    args = parser.parse_args(["--model", "spm", "--soc", "0.05", "--json", str(out), "--plot", str(png)])
    assert battery_cli.main(args) == 0
    result = json.loads(out.read_text())
    keys = {"model", "time_to_cutoff_s", "capacity_ah", "energy_wh", "step_ms_p50", "step_ms_p95"}
    assert keys <= set(result)
    assert result["model"] == "spm"
    assert 0 < result["time_to_cutoff_s"] < 0.05 * result["pack_capacity_ah"] * 3600 / result["current_a"]
    assert png.stat().st_size > 10_000


def test_discharge_command_can_step_the_model_every_tick() -> None:
    parser = argparse.ArgumentParser()
    battery_cli.build_parser(parser)
    assert parser.parse_args([]).interval == agents.battery.INTERVAL
    assert parser.parse_args(["--interval", "0"]).interval == 0.0
    with pytest.raises(SystemExit):
        parser.parse_args(["--interval", "-1"])


def test_benchmark_power_traces_are_seeded_legs_of_the_power_model() -> None:
    a, b, c = (power_trace(name, 3000) for name in ("mission:1", "mission:1", "mission:2"))
    assert len(a) == 3000 and (a == b).all() and not (a == c).all()
    assert P_IDLE <= a.min() and a.max() <= power(V_MAX, OMEGA_MAX)
    changes = np.flatnonzero(np.diff(a))
    assert len(changes) > 20 and np.diff(changes).min() >= 2.0 / DT  # legs of 2 s at least
    assert (power_trace("constant", 5) == nominal_power()).all()
    with pytest.raises(ValueError):
        power_trace("mission", 5)


def test_benchmark_compares_a_paced_pack_over_the_ticks_both_have() -> None:
    every = Drawn(np.array([0.5, 0.4, 0.3]), np.array([10.0, 10.0, 9.5]), np.array([1.0, 2.0, 3.0]), 2, 0.0)
    paced = Drawn(np.array([0.5, 0.41]), np.array([10.0, 10.1]), np.array([1.0, 2.2]), 1, 0.0)
    errors = compare(every, paced)
    assert errors["ticks"] == 3 and errors["cutoff_ticks_later"] == -1
    assert errors["soc_err_max"] == pytest.approx(0.01)
    assert errors["v_err_max_pct"] == pytest.approx(1.0)
    assert errors["energy_err"] == pytest.approx(0.1)
    assert compare(every, replace(paced, cutoff=None))["cutoff_ticks_later"] is None


@pytest.mark.slow
def test_dfn_nominal_discharge_lasts_about_900_s() -> None:
    result = battery_cli.discharge("dfn", nominal_current(), progress=False).summary
    assert 810 <= result["time_to_cutoff_s"] <= 990
    # The pack's voltage lies between cut-off and a full cell's 4.1 V during the whole discharge.
    assert result["cutoff_v"] < result["energy_wh"] / result["capacity_ah"] < CELLS_SERIES * 4.1


@pytest.mark.slow
def test_dfn_at_constant_nominal_power_lasts_about_900_s() -> None:
    battery = Battery("dfn")
    while not battery.draw(nominal_power(), DT).depleted:
        assert battery.time_s < 1200
    assert 810 <= battery.time_s <= 990
