"""Fault scenarios: each runs a real fleet with its fault, passes, and its checker fails the record of
a run in which the fault was not handled."""

from __future__ import annotations

import copy
import json
import subprocess
import tomllib

import pytest

from conftest import DREAM, ROOT
from dream.faults.checks import CHECKS, REACTION_TICKS
from dream.faults.network import NetworkUnavailable
from dream.faults.runner import SCENARIOS, run_scenario

SCENARIO_NAMES = sorted(p.stem for p in SCENARIOS.glob("*.toml"))


def unhandled_goal_twice(record: dict) -> None:
    record["summary"]["reached_by"]["0"] = [0, 2]


def unhandled_goal_never(record: dict) -> None:
    del record["summary"]["reached_by"]["1"]


def unhandled_lost_message(record: dict) -> None:
    record["log"]["lost"]["agent/0"] = {"count": 1, "first": [17], "reported": True}


def unhandled_slow_detection(record: dict) -> None:
    record["summary"]["agent_reports"]["agent/0"]["peers_lost"]["1"] += 1.0


def unhandled_kept_driving(record: dict) -> None:
    record["log"]["commands"]["1"][-1][1] = 0.4


def unhandled_watchdog_silent(record: dict) -> None:
    record["log"]["statuses"] = [s for s in record["log"]["statuses"] if s["robot"] != 2]


def unhandled_lost_chunks(record: dict) -> None:
    record["log"]["messages"] = record["faults"][0]["written_before"] - record["check"]["chunk_messages"] - 1


def unhandled_uncounted_garbage(record: dict) -> None:
    record["log"]["rejected"]["agent/1"] -= 1


def unhandled_drove_blind(record: dict) -> None:
    fault = next(f for f in record["faults"] if f["action"] == "lidar")
    odom = record["log"]["odom"][str(fault["robot"])]
    tick = fault["last_tick"] - 1
    odom.append([tick, 0.3, 0.0])


def unhandled_stranded(record: dict) -> None:
    k = next(f for f in record["faults"] if f["action"] == "battery")["robot"]
    record["summary"]["per_robot"][k]["home"] = False
    record["summary"]["stranded"] = 1


def unhandled_never_rejoined(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "restart")
    rounds = record["summary"]["agent_reports"][f["target"]]["allocation"]
    rounds[:] = [r for r in rounds if r["started_at"] <= f["t_restart_mono"]]


def unhandled_drove_while_cut(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "cut")
    record["log"]["odom"][str(f["robot"])].append([f["tick"] + REACTION_TICKS + 2, 0.3, 0.0])


def unhandled_no_round_without_it(record: dict) -> None:
    k = next(f for f in record["faults"] if f["action"] == "cut")["robot"]
    for role, rep in record["summary"]["agent_reports"].items():
        rep["allocation"] = [r for r in rep["allocation"] if k in r["members"]]


def unhandled_not_back_after_heal(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "heal")
    for rep in record["summary"]["agent_reports"].values():
        rep["allocation"] = [r for r in rep["allocation"] if r["started_at"] <= f["t_mono"] or f["robot"] not in r["members"]]


def unhandled_stale_command(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "netem")
    record["log"]["odom"]["0"].append([f["tick"] + 5, 0.4321, 0.0])   # matches no command robot 0 sent


def unhandled_collision(record: dict) -> None:
    record["summary"]["collisions"] = 1


def unhandled_no_truth(record: dict) -> None:
    record["summary"]["truth"].update(ticks=0, last_tick=None, until_s=None)   # the world logged none


def unhandled_no_delay(record: dict) -> None:
    for st in record["network"]["relay_stats"].values():
        st["held_ms"]["p50"] = 0.0


def unhandled_intruder_logged(record: dict) -> None:
    record["log"]["logged_by"]["rogue"] = 1   # one forged message reached the logger


def unhandled_intruder_joined(record: dict) -> None:
    next(f for f in record["faults"] if f["action"] == "intrude")["attempts"]["wrong_password"]["connected"] = True


def unhandled_intruder_answered(record: dict) -> None:
    next(f for f in record["faults"] if f["action"] == "intrude")["attempts"]["stolen_credentials"]["ctl_answered"] = True


def unhandled_stalled(record: dict) -> None:
    next(f for f in record["faults"] if f["action"] == "pause")["stall"]["longest_gap_s"] = 2.0


def unhandled_goal_held_twice(record: dict) -> None:
    """Robot 0 bound for the goal robot 1 holds, at the moment robot 1 set out for it."""
    log_ns, _, _, goal = next(t for t in sorted(record["log"]["tasks"]) if t[1] == 1 and t[2] == "to_goal")
    record["log"]["tasks"].append([log_ns + 1, 0, "to_goal", goal])


def unhandled_insider_drove_victim(record: dict) -> None:
    victim = str(next(f for f in record["faults"] if f["action"] == "intrude").get("victim", 2))
    tick = record["log"]["odom"][victim][-1][0] + 1
    record["log"]["odom"][victim].append([tick, 0.7, 1.0])   # a speed its own agent never asked for


#: scenario -> ways the record of a run looks when the fault was not handled
UNHANDLED = {
    "kill-agent": [unhandled_goal_twice, unhandled_goal_never, unhandled_lost_message, unhandled_slow_detection,
                   unhandled_no_truth],
    "kill-world": [unhandled_kept_driving, unhandled_watchdog_silent, unhandled_lost_message, unhandled_collision,
                   unhandled_no_truth],
    "kill-logger": [unhandled_lost_chunks, unhandled_goal_never],
    "garbage": [unhandled_uncounted_garbage, unhandled_lost_message],
    "lidar-fault": [unhandled_drove_blind, unhandled_goal_twice],
    "battery-fault": [unhandled_stranded, unhandled_goal_never],
    "restart-agent": [unhandled_never_rejoined, unhandled_goal_twice],
    "partition": [unhandled_drove_while_cut, unhandled_no_round_without_it, unhandled_not_back_after_heal,
                  unhandled_goal_twice, unhandled_lost_message],
    "netem": [unhandled_stale_command, unhandled_collision, unhandled_no_delay, unhandled_lost_message],
    "rogue": [unhandled_intruder_logged, unhandled_intruder_joined, unhandled_intruder_answered, unhandled_goal_never,
              unhandled_insider_drove_victim],
    "pause-logger": [unhandled_stalled, unhandled_lost_message, unhandled_goal_never],
    "pause-world": [unhandled_watchdog_silent, unhandled_goal_never],
    "pause-agent": [unhandled_stalled, unhandled_goal_held_twice, unhandled_goal_twice],
}


#: a minute or more each (a namespace per robot, a delaying relay), or alike enough to one in `make
#: test` (pause-logger) to keep the suite under its 10 minutes: kept out of `make test`
SLOW_SCENARIOS = ("netem", "partition", "pause-agent", "pause-world")


@pytest.fixture(scope="module", params=[pytest.param(name, marks=pytest.mark.slow) if name in SLOW_SCENARIOS
                                        else name for name in SCENARIO_NAMES])
def record(request) -> dict:
    try:
        return run_scenario(request.param, seed=None, out=None, progress=False)
    except NetworkUnavailable as why:   # partition, netem: one network namespace per robot
        pytest.skip(f"{request.param} needs Linux network namespaces, which cannot be made here: {why}")


def test_every_builtin_scenario_has_checks_and_failure_cases() -> None:
    assert set(SCENARIO_NAMES) <= set(CHECKS) and set(SCENARIO_NAMES) == set(UNHANDLED)


def test_the_fleet_survives_the_fault(record: dict) -> None:
    assert record["verdict"]["passed"], json.dumps(record["verdict"], indent=1)[:3000]
    assert not record["not_done"], "every fault was injected"


def test_the_checker_fails_a_run_where_the_fault_was_not_handled(record: dict) -> None:
    check = CHECKS[record["scenario"]]
    for unhandled in UNHANDLED[record["scenario"]]:
        broken = copy.deepcopy(record)
        unhandled(broken)
        assert check(broken)["passed"] is False, unhandled.__name__


def test_faults_command_lists_the_scenarios() -> None:
    out = subprocess.run(DREAM + ["faults", "list"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert [line.split()[0] for line in out.splitlines()] == SCENARIO_NAMES


CONTROLLED = [name for name in SCENARIO_NAMES if "control" in tomllib.loads((SCENARIOS / f"{name}.toml").read_text())]


def test_every_scenario_but_netem_has_a_negative_control() -> None:
    assert set(SCENARIO_NAMES) - set(CONTROLLED) == {"netem"}


@pytest.mark.slow
@pytest.mark.parametrize("name", CONTROLLED)
def test_the_negative_control_fails_its_verdict(name: str) -> None:
    """The scenario flown for real with its handling switched off (its `[control]`): the verdict fails."""
    try:
        record = run_scenario(name, seed=None, out=None, progress=False, control=True)
    except NetworkUnavailable as why:
        pytest.skip(f"{name} needs Linux network namespaces, which cannot be made here: {why}")
    assert record["verdict"]["passed"] is False, json.dumps(record["verdict"], indent=1)[:3000]
