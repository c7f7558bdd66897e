"""Fault scenarios: each runs a real fleet with its fault, passes, and its checker fails the record of
a run in which the fault was not handled."""

from __future__ import annotations

import copy
import json
import subprocess
import tomllib

import pytest
from conftest import DREAM, ROOT

from dream.faults import nemesis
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


def unhandled_said_only_later(record: dict) -> None:
    """Robot statuses about the broken lidar logged only a minute after the fault."""
    for st in record["log"]["statuses"]:
        st["wall_ns"] += 60 * 10**9


def unhandled_charge_kept(record: dict) -> None:
    k = next(f for f in record["faults"] if f["action"] == "battery")["robot"]
    record["log"]["charge"][str(k)] = [[ns, 0.9] for ns, _ in record["log"]["charge"][str(k)]]


def unhandled_goal_done_by_the_drained_robot(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "battery")
    goal = [
        g
        for ns, r, phase, g in sorted(record["log"]["tasks"])
        if r == f["robot"] and phase == "to_goal" and ns < f["t_wall_ns"]
    ][-1]
    record["summary"]["reached_by"][str(goal)] = [f["robot"]]


def unhandled_never_rejoined(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "restart")
    rounds = record["summary"]["agent_reports"][f["target"]]["allocation"]
    rounds[:] = [r for r in rounds if r["started_at"] <= f["t_restart_mono"]]


def unhandled_drove_while_cut(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "cut")
    record["log"]["odom"][str(f["robot"])].append([f["tick"] + REACTION_TICKS + 2, 0.3, 0.0])


def unhandled_no_round_without_it(record: dict) -> None:
    k = next(f for f in record["faults"] if f["action"] == "cut")["robot"]
    for rep in record["summary"]["agent_reports"].values():
        rep["allocation"] = [r for r in rep["allocation"] if k in r["members"]]


def unhandled_not_back_after_heal(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "heal")
    for rep in record["summary"]["agent_reports"].values():
        rep["allocation"] = [
            r for r in rep["allocation"] if r["started_at"] <= f["t_mono"] or f["robot"] not in r["members"]
        ]


def unhandled_stale_command(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "netem")
    record["log"]["odom"]["0"].append([f["tick"] + 5, 0.4321, 0.0])  # matches no command robot 0 sent


def unhandled_collision(record: dict) -> None:
    record["summary"]["collisions"] = 1


def unhandled_no_truth(record: dict) -> None:
    record["summary"]["truth"].update(ticks=0, last_tick=None, until_s=None)  # the world logged none


def unhandled_no_delay(record: dict) -> None:
    for st in record["network"]["relay_stats"].values():
        st["held_ms"]["p50"] = 0.0


def unhandled_intruder_logged(record: dict) -> None:
    record["log"]["logged_by"]["rogue"] = 1  # one forged message reached the logger


def unhandled_intruder_joined(record: dict) -> None:
    next(f for f in record["faults"] if f["action"] == "intrude")["attempts"]["wrong_password"]["connected"] = True


def unhandled_intruder_answered(record: dict) -> None:
    next(f for f in record["faults"] if f["action"] == "intrude")["attempts"]["stolen_credentials"]["ctl_answered"] = (
        True
    )


def unhandled_no_footer(record: dict) -> None:
    record["log"]["complete"] = False  # the logger died on the full disk before it could close the file


def unhandled_logger_died(record: dict) -> None:
    record["summary"]["exit_codes"]["logger"] = 1


def unhandled_drop_uncounted(record: dict) -> None:
    record["summary"]["logger"]["dropped"] -= 1  # one message that found no room went unsaid


def unhandled_stalled(record: dict) -> None:
    next(f for f in record["faults"] if f["action"] == "pause")["stall"]["longest_gap_s"] = 2.0


def unhandled_goal_held_twice(record: dict) -> None:
    """Robot 0 bound for the goal robot 1 holds, at the moment robot 1 set out for it."""
    wall_ns, _, _, goal = next(t for t in sorted(record["log"]["tasks"]) if t[1] == 1 and t[2] == "to_goal")
    record["log"]["tasks"].append([wall_ns + 1, 0, "to_goal", goal])


def unhandled_insider_drove_victim(record: dict) -> None:
    victim = str(next(f for f in record["faults"] if f["action"] == "intrude").get("victim", 2))
    tick = record["log"]["odom"][victim][-1][0] + 1
    record["log"]["odom"][victim].append([tick, 0.7, 1.0])  # a speed its own agent never asked for


def _router_kill(record: dict) -> dict:
    return next(f for f in record["faults"] if f["action"] == "kill_router")


def unhandled_no_watchdog_stop(record: dict) -> None:
    record["summary"]["agent_reports"]["agent/1"]["watchdog_trips"] = []  # robot 1 was never stopped


def unhandled_clock_ran_on(record: dict) -> None:
    f = _router_kill(record)
    f["resumed_tick"] = f["tick"] + 1000  # the world stepped its robots on while the fleet was cut off


def unhandled_left_out_after_restart(record: dict) -> None:
    restart = _router_kill(record)["restart_mono"]
    for rep in record["summary"]["agent_reports"].values():  # robot 2's liveliness never came back
        rep["allocation"] = [r for r in rep["allocation"] if r["started_at"] <= restart or 2 not in r["members"]]


def unhandled_lost_beyond_outage(record: dict) -> None:
    record["log"]["lost"]["world"] = {"count": record["check"]["max_lost"] + 1, "first": [17], "reported": True}


#: kill-router, secure and on many hosts alike
ROUTER_KILLED_UNHANDLED = [
    unhandled_no_watchdog_stop,
    unhandled_clock_ran_on,
    unhandled_left_out_after_restart,
    unhandled_lost_beyond_outage,
    unhandled_goal_never,
    unhandled_collision,
]


def unhandled_nothing_dropped(record: dict) -> None:
    record["network"]["loss"][0]["dropped"]["to_robot"] = 0  # robot 0's rule never dropped a packet


def unhandled_not_resent(record: dict) -> None:
    record["network"]["loss"][-1]["retransmitted"]["from_robot"] = 0  # no TCP resend: the loss never hit data


def unhandled_moved_on_lost_command(record: dict) -> None:
    f = next(f for f in record["faults"] if f["action"] == "loss")
    record["log"]["odom"]["0"].append([f["tick"] + 5, 0.4321, 0.0])  # matches no command robot 0 sent


def unhandled_truth_gap(record: dict) -> None:
    record["summary"]["truth"]["ticks"] = record["summary"]["truth"]["last_tick"]  # one tick's truth missing


#: loss, on the lockstep clock (the realtime world may apply an earlier tick's command: no stale check)
LOSS_UNHANDLED = [
    unhandled_nothing_dropped,
    unhandled_not_resent,
    unhandled_moved_on_lost_command,
    unhandled_lost_message,
    unhandled_collision,
    unhandled_goal_never,
]


#: scenario -> ways the record of a run looks when the fault was not handled
UNHANDLED = {
    "kill-agent": [
        unhandled_goal_twice,
        unhandled_goal_never,
        unhandled_lost_message,
        unhandled_slow_detection,
        unhandled_no_truth,
    ],
    "kill-world": [
        unhandled_kept_driving,
        unhandled_watchdog_silent,
        unhandled_lost_message,
        unhandled_collision,
        unhandled_no_truth,
    ],
    "kill-logger": [unhandled_lost_chunks, unhandled_goal_never],
    "garbage": [unhandled_uncounted_garbage, unhandled_lost_message],
    "lidar-fault": [unhandled_drove_blind, unhandled_goal_twice, unhandled_said_only_later],
    "battery-fault": [
        unhandled_stranded,
        unhandled_goal_never,
        unhandled_charge_kept,
        unhandled_goal_done_by_the_drained_robot,
    ],
    "restart-agent": [unhandled_never_rejoined, unhandled_goal_twice],
    "partition": [
        unhandled_drove_while_cut,
        unhandled_no_round_without_it,
        unhandled_not_back_after_heal,
        unhandled_goal_twice,
        unhandled_lost_message,
    ],
    "netem": [unhandled_stale_command, unhandled_collision, unhandled_no_delay, unhandled_lost_message],
    "rogue": [
        unhandled_intruder_logged,
        unhandled_intruder_joined,
        unhandled_intruder_answered,
        unhandled_goal_never,
        unhandled_insider_drove_victim,
    ],
    "pause-logger": [unhandled_stalled, unhandled_lost_message, unhandled_goal_never],
    "pause-logger-long": [unhandled_stalled, unhandled_lost_message, unhandled_goal_never],
    "disk-full": [unhandled_no_footer, unhandled_logger_died, unhandled_drop_uncounted, unhandled_goal_never],
    "pause-world": [unhandled_watchdog_silent, unhandled_goal_never],
    "pause-world-long": [unhandled_watchdog_silent, unhandled_goal_never],
    "pause-agent": [unhandled_stalled, unhandled_goal_held_twice, unhandled_goal_twice],
    "pause-agent-long": [unhandled_stalled, unhandled_goal_held_twice, unhandled_goal_twice],
    "kill-router": ROUTER_KILLED_UNHANDLED,
    "kill-router-hosts": ROUTER_KILLED_UNHANDLED,
    "loss": LOSS_UNHANDLED,
    "loss-5": LOSS_UNHANDLED,
    "loss-20": LOSS_UNHANDLED,
    "loss-realtime": [
        unhandled_nothing_dropped,
        unhandled_not_resent,
        unhandled_truth_gap,
        unhandled_lost_message,
        unhandled_collision,
        unhandled_goal_never,
    ],
}


#: Flown by `make test-slow` only, so that `make test` stays under its 10 minutes on 2 cores (544 s
#: with all but the first seven, 521 s on a fresh clone without the next four): slow ones (netem,
#: partition), ones alike enough to one in `make test` (pause-logger, loss, kill-agent), the
#: kill-router pair (25 s each), and ones whose handling `tests/test_fleet.py` also shows (the
#: watchdog when the world dies, a low battery's new plan)
SLOW_SCENARIOS = (
    "netem",
    "partition",
    "pause-agent",
    "pause-world",
    "loss-5",
    "loss-20",
    "loss-realtime",
    "kill-router-hosts",
    "kill-router",
    "restart-agent",
    "lidar-fault",
    "kill-world",
    "battery-fault",
    "pause-agent-long",
    "pause-logger-long",
    "pause-world-long",
)


@pytest.fixture(
    scope="module",
    params=[pytest.param(name, marks=pytest.mark.slow) if name in SLOW_SCENARIOS else name for name in SCENARIO_NAMES],
)
def record(request) -> dict:
    try:
        return run_scenario(request.param, seed=None, out=None, progress=False)
    except NetworkUnavailable as why:  # partition, netem: one network namespace per robot
        pytest.skip(f"{request.param} needs Linux network namespaces, which cannot be made here: {why}")


def test_every_builtin_scenario_has_checks_and_failure_cases() -> None:
    assert set(SCENARIO_NAMES) <= set(CHECKS) and set(SCENARIO_NAMES) == set(UNHANDLED)


#: Scenarios whose verdict fails for a reason known and written down (docs/reliability.md).
FALLS_SHORT = {
    "pause-logger-long": "peers cut off a logger stopped past the lease: the log lacks the world's truth "
    "for that span, though every message it lost is named and the fleet does not stall",
}


def test_the_fleet_survives_the_fault(record: dict) -> None:
    assert not record["not_done"], "every fault was injected"
    if record["scenario"] in FALLS_SHORT:
        v = record["verdict"]
        assert v["stall_s"] <= record["check"]["max_stall_s"] and v["log_lost"] == v["published_not_logged"], v
        pytest.xfail(FALLS_SHORT[record["scenario"]])
    assert record["verdict"]["passed"], json.dumps(record["verdict"], indent=1)[:3000]


def test_the_checker_fails_a_run_where_the_fault_was_not_handled(record: dict) -> None:
    if record["scenario"] in FALLS_SHORT:
        pytest.skip("its verdict fails as flown (FALLS_SHORT); its check is pause-logger's, shown there")
    check = CHECKS[record["scenario"]]
    for unhandled in UNHANDLED[record["scenario"]]:
        broken = copy.deepcopy(record)
        unhandled(broken)
        assert check(broken)["passed"] is False, unhandled.__name__


def test_faults_command_lists_the_scenarios() -> None:
    out = subprocess.run(DREAM + ["faults", "list"], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    assert [line.split()[0] for line in out.splitlines()] == SCENARIO_NAMES


CONTROLLED = [name for name in SCENARIO_NAMES if "control" in tomllib.loads((SCENARIOS / f"{name}.toml").read_text())]


def test_every_scenario_has_a_negative_control() -> None:
    assert set(SCENARIO_NAMES) == set(CONTROLLED)


@pytest.mark.slow
@pytest.mark.parametrize("name", CONTROLLED)
def test_the_negative_control_fails_its_verdict(name: str) -> None:
    """The scenario flown for real with its handling switched off (its `[control]`): the verdict fails."""
    try:
        record = run_scenario(name, seed=None, out=None, progress=False, control=True)
    except NetworkUnavailable as why:
        pytest.skip(f"{name} needs Linux network namespaces, which cannot be made here: {why}")
    assert record["verdict"]["passed"] is False, json.dumps(record["verdict"], indent=1)[:3000]


def test_the_nemesis_draws_each_fault_on_its_own_target_by_seed() -> None:
    for seed in range(200):
        faults = nemesis.draw(seed, 3)
        assert faults == nemesis.draw(seed, 3) and len(faults) == 3
        assert sum(f["action"] == "kill" for f in faults) < nemesis.ROBOTS, "a robot is left to finish"
        targets = [f.get("target", f"agent/{f['robot']}" if "robot" in f else f["action"]) for f in faults]
        assert len(set(targets)) == 3, faults
        assert all(nemesis.FIRST_S <= f["at"] <= nemesis.LAST_S for f in faults)
    assert len({json.dumps(nemesis.draw(s, 3)) for s in range(50)}) == 50


@pytest.mark.slow
def test_nemesis_command_writes_its_json(tmp_path) -> None:
    out = tmp_path / "nemesis.json"
    proc = subprocess.run(
        DREAM + ["faults", "nemesis", "--seeds", "2", "--faults", "3", "--json", str(out), "--quiet"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    result = json.loads(out.read_text())
    assert set(result) == {"missions", "passed", "total"} and result["total"] == 2
    assert proc.returncode == (0 if result["passed"] == 2 else 1) and "nemesis: " in proc.stdout
