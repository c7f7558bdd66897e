"""Verdicts: from the record of a run with a fault, did the fleet handle it?

A record (what `dream faults run` writes) holds the scenario, what was injected and when
(`faults`), the run's summary (with the agents' own reports), and the log read back
(`dream.faults.record.read_log`). Goals reached, robots home, collisions and strandings in the
summary are the world's logged truth (`logs.truth`), not what the agents or a world's final report
say. Every check is a pure function of the record, so that a test can hand it the record of a run
where the fault was not handled and see `passed: false`.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from base.platform import OMEGA_MAX, V_MAX

#: How long after an injected fault a robot may still be moving, in ticks: its answer to the first
#: bad tick takes effect in the step after it.
REACTION_TICKS = 2
FAULT_EFFECT_S = 2.0  # wall seconds within which an injected battery fault must show in the robot's readings


def dead_robots(record: dict) -> set[int]:
    """Robots whose agent was killed and not started again."""
    return {
        int(f["target"].split("/")[1])
        for f in record["faults"]
        if f["action"] == "kill" and f["target"].startswith("agent/")
    }


def common(record: dict) -> dict:
    """What every scenario must show: every goal reached exactly once, every surviving robot home, no
    collision, no survivor stranded, nothing published missing from the log, no goal left with a dead
    robot; and the world's truth in the log to show it."""
    s = record["summary"]
    dead = dead_robots(record)
    reached = s["reached_by"]
    once = all(len(reached.get(str(g), [])) == 1 for g in range(s["goals_total"]))
    final = (s["allocation"] or {}).get("final_assignment") or {}
    with_dead = sorted(g for r, (g, _) in final.items() if int(r) in dead and g is not None and str(g) not in reached)
    home = all(r["home"] for r in s["per_robot"] if r["id"] not in dead)
    stranded = [r["id"] for r in s["per_robot"] if r["stranded"] and r["id"] not in dead]
    log = record["log"]
    logger_killed = any(f["action"] == "kill" and f["target"] == "logger" for f in record["faults"])
    # unless the scenario kills the logger, the log is whole: complete, with every process's report
    whole = logger_killed or (log["complete"] and all(role in log["published"] for role in s["reports"]))
    verdict = {
        "mission_complete": once and home,
        "collisions": s["collisions"],
        "stranded": stranded,
        "goals": {"reached_by": reached, "every_goal_once": once, "left_with_dead_robots": with_dead},
        "lost": log["lost"],
        "log_whole": whole,
        "truth_ticks": s["truth"]["ticks"],
    }
    verdict["passed"] = (
        verdict["mission_complete"]
        and not s["collisions"]
        and not stranded
        and not with_dead
        and not verdict["lost"]
        and whole
        and s["truth"]["ticks"] > 0
    )
    return verdict


def kill_agent(record: dict) -> dict:
    """The survivors notice (liveliness) within `detected_ms` and agree a new plan within `reallocated_ms`."""
    v = common(record)
    fault = next(f for f in record["faults"] if f["action"] == "kill")
    victim, t_kill = fault["target"].split("/")[1], fault["t_mono"]
    survivors = {k: rep for k, rep in record["summary"]["agent_reports"].items() if k != fault["target"]}
    seen = [rep["peers_lost"].get(victim) for rep in survivors.values()]
    agreed: list[float | None] = []
    for rep in survivors.values():
        after = [r for r in rep["allocation"] if r["started_at"] > t_kill and int(victim) not in r["members"]]
        agreed.append(after[0]["agreed_at"] if after else None)
    v["detected_ms"] = None if None in seen or not seen else round(1e3 * (max(seen) - t_kill), 1)
    v["reallocated_ms"] = (
        None if None in agreed or not agreed else round(1e3 * (max(a for a in agreed if a is not None) - t_kill), 1)
    )
    limits = record["check"]
    v["passed"] = bool(
        v["passed"]
        and v["detected_ms"] is not None
        and v["detected_ms"] <= limits["detected_ms"]
        and v["reallocated_ms"] is not None
        and v["reallocated_ms"] <= limits["reallocated_ms"]
    )
    return v


def watchdog_reported(record: dict, fault: dict) -> dict[int, bool]:
    """Per robot: whether its agent's `watchdog` status is in the log within the watchdog's timeout
    (and `slack_s`) of `fault`."""
    limit_ns = fault["t_wall_ns"] + int(1e9 * (record["check"]["watchdog_s"] + record["check"]["slack_s"]))
    return {
        k: any(
            st["robot"] == k and st["state"] == "watchdog" and fault["t_wall_ns"] <= st["wall_ns"] <= limit_ns
            for st in record["log"]["statuses"]
        )
        for k in range(record["summary"]["robots"])
    }


def kill_world(record: dict) -> dict:
    """Every agent commands zero velocity and reports the fault within its watchdog; the run then ends
    cleanly (every agent and the logger exit normally with their reports), nothing logged is lost, and
    no robot collided: by the world's truth, logged up to the kill (the dead world sent no report)."""
    s, log = record["summary"], record["log"]
    fault = next(f for f in record["faults"] if f["action"] == "kill")
    robots = range(s["robots"])
    tripped = watchdog_reported(record, fault)
    stopped = {k: bool(log["commands"].get(str(k))) and log["commands"][str(k)][-1][1:3] == [0.0, 0.0] for k in robots}
    clean = all(code == 0 for role, code in s["exit_codes"].items() if role != "world")
    reports = all(f"agent/{k}" in s["reports"] for k in robots)
    # the truth must reach the tick the world was killed in (it may not have sent that tick's truth)
    truth_to_kill = s["truth"]["last_tick"] is not None and s["truth"]["last_tick"] >= fault["tick"] - 1
    v = {
        "watchdog_reported": tripped,
        "last_command_zero": stopped,
        "clean_exit": clean,
        "every_agent_reported": reports,
        "collisions": s["collisions"],
        "truth_until_tick": s["truth"]["last_tick"],
        "truth_to_kill": truth_to_kill,
        "lost": log["lost"],
        "mission_complete": False,
    }
    v["passed"] = (
        all(tripped.values())
        and all(stopped.values())
        and clean
        and reports
        and not log["lost"]
        and not s["collisions"]
        and truth_to_kill
    )
    return v


def kill_logger(record: dict) -> dict:
    """The mission is not disturbed; the file is recoverable and loses at most its last chunk (only a
    tail of each sender's messages, no holes, and no more than one chunk's worth of what was written)."""
    v = common(record)
    fault = next(f for f in record["faults"] if f["action"] == "kill")
    written, saved = fault["written_before"], record["log"]["messages"]
    v["written_before_kill"], v["recovered"] = written, saved
    v["lost_in_last_chunk"] = max(0, written - saved)
    v["passed"] = bool(v["passed"] and saved > 0 and v["lost_in_last_chunk"] <= record["check"]["chunk_messages"])
    return v


def garbage(record: dict) -> dict:
    """No process crashed, every bad payload was counted as rejected by each process that receives its
    key, and the mission completed."""
    v = common(record)
    s, log = record["summary"], record["log"]
    sent: dict[str, int] = next(f for f in record["faults"] if f["action"] == "garbage")["sent"]

    def on(topic: str, robot: str = "*") -> int:
        return sum(
            n for key, n in sent.items() if key.endswith(f"/{topic}") and (robot == "*" or f"/robot/{robot}/" in key)
        )

    alloc = sum(n for key, n in sent.items() if "/alloc/" in key)
    # an agent hears its own scans and odometry, every robot's pose estimate, every task state and
    # allocation message; exploring, also every robot's map bands
    explore = s.get("mission") == "explore"
    expected = {
        f"agent/{k}": on("scan", str(k))
        + on("odom", str(k))
        + on("pose")
        + (on("map") if explore else 0)
        + on("task")
        + alloc
        for k in range(s["robots"])
    }
    expected["world"] = on("cmd_vel") + on("task")  # the task states: tick 0 waits for the first plan
    rejected = log["rejected"]
    v["sent"] = sum(sent.values())
    v["rejected"] = {p: {"expected": n, "counted": rejected.get(p)} for p, n in expected.items()}
    v["crashed"] = sorted(role for role, code in s["exit_codes"].items() if code != 0)
    v["passed"] = bool(
        v["passed"]
        and not v["crashed"]
        and v["sent"] >= record["check"]["min_sent"]
        and all(rejected.get(p) == n for p, n in expected.items())
    )
    return v


def rogue(record: dict) -> dict:
    """The router turned the intruder away without credentials and with a wrong password; with robot
    1's it reached nobody as robot 2: not one of its messages is in the log, its `ctl` query went
    unanswered; and the mission completed as if nothing had happened."""
    v = common(record)
    attempts = next(f for f in record["faults"] if f["action"] == "intrude")["attempts"]
    stolen = attempts.get("stolen_credentials", {})
    v["refused"] = {
        name: not attempts.get(name, {"connected": True})["connected"] for name in ("no_credentials", "wrong_password")
    }
    v["sent_as_victim"] = sum(stolen.get("sent", {}).values())
    v["logged_from_intruder"] = record["log"]["logged_by"].get("rogue", 0)
    v["ctl_answered"] = stolen.get("ctl_answered")
    insider = attempts.get("insider", {})
    v["sent_inside"] = sum(insider.get("sent", {}).values())
    v["victim_moved_by_others"] = moved_unbidden(record["log"], stolen.get("victim", 2))
    v["passed"] = bool(
        v["passed"]
        and all(v["refused"].values())
        and stolen.get("connected")
        and v["sent_as_victim"] >= record["check"]["min_sent"]
        and v["logged_from_intruder"] == 0
        and v["ctl_answered"] is False
        and v["sent_inside"] >= record["check"]["min_sent"]
        and not v["victim_moved_by_others"]
    )
    return v


def commands_by_tick(log: dict, robot: int) -> dict[int, list[tuple[float, float]]]:
    """What robot `robot`'s own agent asked for, per tick, as the world applies it."""
    out: dict[int, list[tuple[float, float]]] = {}
    for tick, speed, turn, _ in log["commands"].get(str(robot), []):
        out.setdefault(tick, []).append(_applied(speed, turn))
    return out


def moved_unbidden(log: dict, robot: int) -> list[int]:
    """Ticks (the first 20) at which the world moved `robot` in a way none of its own agent's
    commands for the tick before asked for (lockstep: a command acts in the step after its tick)."""
    asked = commands_by_tick(log, robot)
    return [
        t
        for t, speed, turn in log["odom"].get(str(robot), [])
        if (speed, turn) != (0.0, 0.0)
        and not any(abs(speed - a) < 1e-6 and abs(turn - b) < 1e-6 for a, b in asked.get(t - 1, []))
    ][:20]


def lidar_fault(record: dict) -> dict:
    """While its lidar reads garbage the robot stands still and says why; then it goes on and the
    mission completes."""
    v = common(record)
    log = record["log"]
    windows = []
    for f in (f for f in record["faults"] if f["action"] == "lidar"):
        k, first, last = f["robot"], f["first_tick"], f["last_tick"]
        moving = [
            t
            for t, speed, turn in log["odom"].get(str(k), [])
            if first + REACTION_TICKS <= t <= last and (speed != 0.0 or turn != 0.0)
        ]
        # said so while its lidar was broken: logged from the tick before the fault (the logger may have
        # a robot's status before the world's clock of the tick it answers) to REACTION_TICKS after it
        # (a NaN scan is rejected, so the robot goes on watchdog, stamped with its last good scan)
        since = log["clock"].get(str(first - 1), math.inf)
        until = log["clock"].get(str(last + REACTION_TICKS), math.inf)  # (the mission may end first)
        said = sorted(
            {
                st["state"]
                for st in log["statuses"]
                if st["robot"] == k and st["state"] in ("sensor", "watchdog") and since <= st["wall_ns"] <= until
            }
        )
        windows.append(
            {"robot": k, "mode": f["mode"], "ticks": [first, last], "moving_ticks": moving[:20], "reported": said}
        )
    v["faults"] = windows
    v["passed"] = bool(v["passed"] and windows and all(not w["moving_ticks"] and w["reported"] for w in windows))
    return v


def battery_fault(record: dict) -> dict:
    """After a sudden loss of charge (its battery reports the charge fell to the fault's level) the
    team re-plans, the robot gets home (it could), the goal it was bound for is reached by another
    robot (by the truth), and nobody is stranded."""
    v = common(record)
    log = record["log"]
    f = next(f for f in record["faults"] if f["action"] == "battery")
    k = f["robot"]
    rounds = record["summary"]["agent_reports"].get(f"agent/{k}", {}).get("allocation", [])
    v["replanned"] = any(r["started_at"] > f["t_mono"] for r in rounds)
    v["robot_home"] = record["summary"]["per_robot"][k]["home"]
    # (a reading or two sent before the agent took the fault in may still arrive after it)
    after = [
        soc
        for wall_ns, soc in log["charge"].get(str(k), [])
        if f["t_wall_ns"] < wall_ns <= f["t_wall_ns"] + FAULT_EFFECT_S * 1e9
    ]
    v["charge_after"] = min(after, default=None)
    v["charge_fell"] = bool(after) and min(after) <= f["soc"] + 1e-3
    bound = [
        goal
        for wall_ns, robot, phase, goal in sorted(log["tasks"])
        if robot == k and phase == "to_goal" and wall_ns < f["t_wall_ns"]
    ]
    v["goal_at_fault"] = bound[-1] if bound else None
    v["goal_taken_by"] = record["summary"]["reached_by"].get(str(v["goal_at_fault"]))
    v["passed"] = bool(
        v["passed"]
        and v["replanned"]
        and v["robot_home"]
        and v["charge_fell"]
        and v["goal_at_fault"] is not None
        and v["goal_taken_by"]
        and k not in v["goal_taken_by"]
    )
    return v


def restart_agent(record: dict) -> dict:
    """The restarted agent rejoins (a round after its restart counts it in), takes up work from what
    the others know, gets home, and the mission completes."""
    v = common(record)
    f = next(f for f in record["faults"] if f["action"] == "restart")
    k = int(f["target"].split("/")[1])
    rounds = record["summary"]["agent_reports"].get(f["target"], {}).get("allocation", [])
    v["rejoined"] = any(r["started_at"] > f["t_restart_mono"] and k in r["members"] for r in rounds)
    v["robot_home"] = record["summary"]["per_robot"][k]["home"]
    v["passed"] = bool(v["passed"] and v["rejoined"] and v["robot_home"])
    return v


def partition(record: dict) -> dict:
    """Robot K's link is cut, then healed. While cut off it stands still (the world hears no command
    from it, and its own watchdog stops it: the clearing of that stop is logged after the heal; the
    stop itself was published into the cut link). Its peers see it go and agree a round without it;
    after the heal a round counts it in again, it gets home, and every goal is reached once.
    Only what robot K published while cut off may be missing from the log: that is what a cut destroys."""
    s, log, limits = record["summary"], record["log"], record["check"]
    cut = next(f for f in record["faults"] if f["action"] == "cut")
    k = cut["robot"]
    heal = next(f for f in record["faults"] if f["action"] == "heal" and f["robot"] == k)
    role = f"agent/{k}"
    lost = {sender: x for sender, x in log["lost"].items() if sender != role}
    destroyed = log["lost"].get(role)
    v = common({**record, "log": {**log, "lost": lost}})
    v["destroyed_while_cut"] = destroyed
    # standing still: the world's odometry of robot K from the first tick the cut can act on to the heal
    first, last = cut["tick"] + REACTION_TICKS + 1, heal["tick"]
    seen = [(t, speed, turn) for t, speed, turn in log["odom"].get(str(k), []) if first <= t <= last]
    v["cut_ticks"] = [first, last]
    v["odom_ticks_while_cut"] = len(seen)
    v["moving_while_cut"] = [t for t, speed, turn in seen if speed != 0.0 or turn != 0.0][:20]
    v["watchdog_cleared_after_heal"] = any(
        st["robot"] == k and st["state"] == "ok" and st["wall_ns"] >= heal["t_wall_ns"] for st in log["statuses"]
    )
    reports = s["agent_reports"]
    peers = {r: rep for r, rep in reports.items() if r != role}
    noticed = [rep["peers_lost"].get(str(k)) for rep in peers.values()]
    v["detected_ms"] = (
        round(1e3 * (max(noticed) - cut["t_mono"]), 1) if noticed and all(t is not None for t in noticed) else None
    )
    v["round_without_it"] = any(
        cut["t_mono"] < r["started_at"] < heal["t_mono"] and k not in r["members"]
        for rep in peers.values()
        for r in rep.get("allocation", [])
    )
    v["round_with_it_after_heal"] = any(
        r["started_at"] > heal["t_mono"] and k in r["members"]
        for rep in reports.values()
        for r in rep.get("allocation", [])
    )
    v["robot_home"] = s["per_robot"][k]["home"]
    v["passed"] = bool(
        v["passed"]
        and seen
        and not v["moving_while_cut"]
        and v["watchdog_cleared_after_heal"]
        and v["detected_ms"] is not None
        and v["detected_ms"] <= limits["detected_ms"]
        and v["round_without_it"]
        and v["round_with_it_after_heal"]
        and v["robot_home"]
        and (destroyed is None or destroyed["count"] <= limits["max_destroyed"])
    )
    return v


def _applied(v: float, omega: float) -> tuple[float, float]:
    """What the world makes of a command (world.core.World.step)."""
    return min(max(v, 0.0), V_MAX), min(max(omega, -OMEGA_MAX), OMEGA_MAX)


def netem(record: dict) -> dict:
    """Every robot's link delays and loses traffic (from the `netem` fault to the `clear`, if any).
    The mission completes with no collision and nothing lost, more slowly: the scan-to-command loop
    takes at least the round trip, the world ticks slower than before the fault, and no robot ever
    moves on stale data: what the world applied to robot K in tick t is K's command for tick t, or a
    stop when that command came too late (the lockstep world waits for it only so long)."""
    s, log, limits = record["summary"], record["log"], record["check"]
    v = common(record)
    fault = next(f for f in record["faults"] if f["action"] == "netem")
    end = next((f["tick"] for f in record["faults"] if f["action"] == "clear"), None)
    stats = record.get("network", {}).get("relay_stats", {})
    v["relays"] = {
        name: {key: st[key] for key in ("impaired_chunks", "lost_chunks", "loss_fraction", "held_ms")}
        for name, st in sorted(stats.items())
    }
    # a relay's "lost" chunk is TCP's lost segment: it arrives a retransmission timeout late; what
    # never arrived is a message published and not logged
    v["arrived_late"] = {
        "chunks": sum(st["impaired_chunks"] for st in stats.values()),
        "of_them_a_timeout_later": sum(st["lost_chunks"] for st in stats.values()),
    }
    v["dropped_messages"] = sum(x["count"] for x in log["lost"].values())
    real = len(stats) == s["robots"] and all(
        st["impaired_chunks"] > 0 and st["held_ms"]["p50"] is not None and st["held_ms"]["p50"] >= limits["min_held_ms"]
        for st in stats.values()
    )
    v["scan_to_command_ms"] = s["world"].get("scan_to_command_ms")
    # (the world's numbers cover the whole run: its slowest answers must have taken a round trip)
    slow_loop = bool(v["scan_to_command_ms"] and v["scan_to_command_ms"]["p99"] >= limits["min_loop_ms"])
    stale, stood = [], 0
    stamps: dict[int, list[int]] = {}
    for key, cmds in log["commands"].items():
        by_tick = commands_by_tick(log, int(key))
        for tick, _, _, wall_ns in cmds:
            if fault["tick"] < tick <= (end if end is not None else tick):
                stamps.setdefault(tick, []).append(wall_ns)
        for t, speed, turn in log["odom"].get(key, []):
            sent = by_tick.get(t - 1)
            if t - 1 <= fault["tick"] or sent is None:
                continue
            if speed == 0.0 and turn == 0.0:
                stood += any(c != (0.0, 0.0) for c in sent)
            elif not any(abs(speed - a) < 1e-6 and abs(turn - b) < 1e-6 for a, b in sent):
                stale.append([int(key), t])
    v["moved_on_stale_command"] = stale[:20]
    v["stood_for_late_command"] = stood
    v["watchdog_trips"] = sum(st["state"] == "watchdog" for st in log["statuses"])
    before = [
        ns for tick, ns in ((c[0], c[3]) for cmds in log["commands"].values() for c in cmds) if tick <= fault["tick"]
    ]
    after = [min(ns) for ns in stamps.values()]

    def rate(ns: list[int], n: int) -> float | None:
        return round(n / ((max(ns) - min(ns)) / 1e9), 2) if len(ns) > 1 and max(ns) > min(ns) else None

    v["ticks_per_wall_s"] = {"before": rate(before, fault["tick"]), "impaired": rate(after, len(stamps))}
    v["impaired_ticks"] = [fault["tick"], end]
    slower = bool(
        v["ticks_per_wall_s"]["before"]
        and v["ticks_per_wall_s"]["impaired"]
        and v["ticks_per_wall_s"]["impaired"] < v["ticks_per_wall_s"]["before"]
    )
    v["impairment_real"], v["loop_slowed"], v["ticks_slowed"] = real, slow_loop, slower
    v["sim_time_s"], v["wall_time_s"] = s["sim_time_s"], s["wall_time_s"]
    v["passed"] = bool(v["passed"] and real and slow_loop and slower and not stale)
    return v


def goals_held_twice(log: dict, frozen: tuple[int, int] | None = None) -> list[dict]:
    """Moments, from the robots' logged task states, at which two robots were bound for one goal.
    `frozen` = (robot, ns): from then on that robot's last word binds it to nothing until it speaks
    again (a stopped process cannot drive, and once its liveliness lease ran out its peers rightly
    shared out its goal)."""
    holding: dict[int, int] = {}
    twice = []
    stop = [(frozen[1], frozen[0], "frozen", -1)] if frozen else []
    for wall_ns, robot, phase, goal in sorted([*map(tuple, log["tasks"]), *stop]):
        holding.pop(robot, None)
        if phase == "to_goal" and goal >= 0:
            others = [r for r, g in holding.items() if g == goal]
            if others:
                twice.append({"goal": goal, "robots": sorted([robot, *others]), "wall_ns": wall_ns})
            holding[robot] = goal
    return twice[:20]


def _pause(record: dict) -> dict:
    return next(f for f in record["faults"] if f["action"] == "pause")


def pause_logger(record: dict) -> dict:
    """While the logger is stopped the fleet flies on: the clock never stands still longer than
    `max_stall_s`; the mission completes; what the log lost (if anything) is every message the
    summary finds missing: holes named by the log's sequence numbers, and what came after the last
    number it has of a sender whose report it lacks (`unlogged`, from the reports `dream run` heard)."""
    v = common(record)
    s, log, stall = record["summary"], record["log"], _pause(record)["stall"]
    lost = sum(x["count"] for x in log["lost"].values()) + sum(log["unlogged"].values())
    v["stall_s"], v["clock_ticks_in_pause"] = stall["longest_gap_s"], stall["ticks"]
    v["log_lost"], v["published_not_logged"] = lost, s["messages_published"] - s["messages_logged"]
    v["passed"] = bool(
        v["mission_complete"]
        and not s["collisions"]
        and not v["stranded"]
        and stall["longest_gap_s"] <= record["check"]["max_stall_s"]
        and lost == v["published_not_logged"]
    )
    return v


def _paused_common(record: dict) -> dict:
    """`common`, except for what the paused process lost itself, at most `max_destroyed` (default
    none): paused past its liveliness lease, its peers closed its links, and what it publishes on
    waking, before it has reconnected, goes nowhere (`destroyed_on_waking`)."""
    role, log = _pause(record)["target"], record["log"]
    v = common({**record, "log": {**log, "lost": {s: x for s, x in log["lost"].items() if s != role}}})
    v["destroyed_on_waking"] = destroyed = log["lost"].get(role)
    v["passed"] = bool(
        v["passed"] and (destroyed is None or destroyed["count"] <= record["check"].get("max_destroyed", 0))
    )
    return v


def pause_world(record: dict) -> dict:
    """Every agent's watchdog stops its robot (zero velocity, `watchdog` status) within its timeout
    of the world's stop; after the resume the mission completes."""
    v = _paused_common(record)
    v["watchdog_reported"] = watchdog_reported(record, _pause(record))
    v["passed"] = bool(v["passed"] and all(v["watchdog_reported"].values()))
    return v


def pause_agent(record: dict) -> dict:
    """While agent K is stopped the others fly on (the clock stalls at most `max_stall_s`); K rejoins
    after the resume, gets home, and no two robots that can drive are ever bound for one goal. Only
    K may have lost messages (`_paused_common`)."""
    fault, log, limits = _pause(record), record["log"], record["check"]
    v = _paused_common(record)
    v["stall_s"] = fault["stall"]["longest_gap_s"]
    v["goals_held_twice"] = goals_held_twice(log, frozen=(int(fault["target"].split("/")[1]), fault["t_wall_ns"]))
    v["passed"] = bool(v["passed"] and not v["goals_held_twice"] and v["stall_s"] <= limits["max_stall_s"])
    return v


def kill_router(record: dict) -> dict:
    """The router every process is a client of is SIGKILLed, and started again `seconds` later. While
    it is down, every agent's watchdog stops its robot within `watchdog_s` (+ `slack_s`) of the kill
    (its stop and its status go into a dead link: the time is the agent's own report), and the
    lockstep world holds its clock: it steps at most `max_ticks_down` ticks from the kill to the first
    tick heard after the restart, so no robot moves while the fleet is cut off. After the restart
    every agent agrees a round with every robot (liveliness is back: nobody is left out), and the
    mission completes with no collision. What was published while the router was down, or before
    the logger was back, is lost: counted per sender, at most `max_lost` in all."""
    s, log, limits = record["summary"], record["log"], record["check"]
    fault = next(f for f in record["faults"] if f["action"] == "kill_router")
    v = common({**record, "log": {**log, "lost": {}}})
    v["lost"] = log["lost"]
    v["lost_in_all"] = sum(x["count"] for x in log["lost"].values())
    reports = s["agent_reports"]
    trips = {
        k: [t for t in reports.get(f"agent/{k}", {}).get("watchdog_trips", []) if t >= fault["t_mono"]]
        for k in range(s["robots"])
    }
    v["watchdog_ms"] = {str(k): round(1e3 * (ts[0] - fault["t_mono"]), 1) if ts else None for k, ts in trips.items()}
    in_time = all(
        ms is not None and ms <= 1e3 * (limits["watchdog_s"] + limits["slack_s"]) for ms in v["watchdog_ms"].values()
    )
    resumed = fault["resumed_tick"]
    v["ticks_while_down"] = None if resumed is None else resumed - fault["tick"]
    v["clock_resumed_s"] = None if resumed is None else round(fault["resumed_mono"] - fault["restart_mono"], 2)
    v["round_with_every_robot_after_restart"] = {
        role: any(
            r["started_at"] > fault["restart_mono"] and len(r["members"]) == s["robots"] for r in rep["allocation"]
        )
        for role, rep in reports.items()
    }
    v["passed"] = bool(
        v["passed"]
        and in_time
        and resumed is not None
        and v["ticks_while_down"] <= limits["max_ticks_down"]
        and len(reports) == s["robots"]
        and all(v["round_with_every_robot_after_restart"].values())
        and v["lost_in_all"] <= limits["max_lost"]
    )
    return v


def tick_rate(log: dict, first: int, last: int | None) -> float | None:
    """Ticks per wall second from tick `first` to tick `last` (None: the last one), by when the log
    got each tick's first command."""
    seen: dict[int, int] = {}
    for cmds in log["commands"].values():
        for tick, _, _, wall_ns in cmds:
            if first <= tick and (last is None or tick <= last):
                seen[tick] = min(wall_ns, seen.get(tick, wall_ns))
    if len(seen) < 2:
        return None
    (t0, ns0), (t1, ns1) = min(seen.items()), max(seen.items())
    return round((t1 - t0) / ((ns1 - ns0) / 1e9), 2) if ns1 > ns0 else None


def loss(record: dict) -> dict:
    """The robots' links drop packets (nftables rules, from `loss` to `loss_clear`). TCP resends what
    was dropped, so the mission completes with no collision and nothing missing from the log, only
    more slowly where the clock waits for the agents (lockstep), and there no robot ever moves on a
    command that was not meant for its tick (the world stops it when the answer comes too late). The
    loss is shown real: on every link it was put on, its rules dropped packets each way, and each way
    TCP resent segments. (On the realtime clock the world publishes its clock, odometry and scans best
    effort, dropping rather than waiting, and the log misses some of them with no loss at all: there
    only the world's may be missing, counted, and its truth, sent reliably, must cover every tick.)"""
    s, log = record["summary"], record["log"]
    realtime = s["clock"] == "realtime"
    v = common(
        {
            **record,
            "log": {**log, "lost": {who: x for who, x in log["lost"].items() if not (realtime and who == "world")}},
        }
    )
    v["world_best_effort_missing"] = log["lost"].get("world", {}).get("count", 0) if realtime else None
    truth_whole = not realtime or (
        s["truth"]["last_tick"] is not None and s["truth"]["ticks"] >= s["truth"]["last_tick"] + 1
    )
    start = next(f for f in record["faults"] if f["action"] == "loss")
    end = next((f["tick"] for f in record["faults"] if f["action"] == "loss_clear"), None)
    windows = record.get("network", {}).get("loss", [])
    v["links"] = windows
    v["dropped"] = sum(n for w in windows for n in w["dropped"].values())
    v["retransmitted"] = sum(n for w in windows for n in w["retransmitted"].values())
    every = bool(windows) and {w["robot"] for w in windows} == set(start["robots"])
    v["loss_real"] = every and all(n > 0 for w in windows for n in w["dropped"].values())
    v["resent_by_tcp"] = every and all(n > 0 for w in windows for n in w["retransmitted"].values())
    v["ticks_per_wall_s"] = {
        "before": tick_rate(log, 0, start["tick"]),
        "lossy": tick_rate(log, start["tick"], end),
        "after": tick_rate(log, end, None) if end is not None else None,
    }
    v["lockstep_timeouts"], v["late_ticks"] = s["world"].get("lockstep_timeouts"), s["world"].get("late_ticks")
    # (realtime: the world applies a robot's latest command, of whichever tick, for STALE_COMMAND_S)
    v["moved_on_stale_command"] = (
        {str(k): ticks for k in range(s["robots"]) if (ticks := moved_unbidden(log, k))} if not realtime else None
    )
    v["passed"] = bool(
        v["passed"] and truth_whole and v["loss_real"] and v["resent_by_tcp"] and not v["moved_on_stale_command"]
    )
    return v


def disk_full(record: dict) -> dict:
    """The logger's disk filled up mid-run. The logger went on to the end (the fleet never noticed)
    and exited cleanly; its file is readable (its footer is there) and holds what fitted; it said
    how much that was and how much it dropped, and what it dropped is every message published and
    not in the file. The mission completed, by the world's truth as far as the log goes and the
    agents' word after it (`truth.taken_from_claims`), with no collision in what the log holds."""
    v = common(record)
    s, log = record["summary"], record["log"]
    logger = s.get("logger", {})
    v["log_readable"], v["disk_full"] = log["complete"], logger.get("disk_full")
    v["written"], v["dropped"] = logger.get("written"), logger.get("dropped")
    v["published_not_logged"] = s["messages_published"] - s["messages_logged"]
    v["logger_exit"] = s["exit_codes"].get("logger")
    v["passed"] = bool(
        v["mission_complete"]
        and not s["collisions"]
        and not v["stranded"]
        and not v["lost"]
        and s["truth"]["ticks"] > 0
        and log["complete"]
        and v["disk_full"]
        and v["logger_exit"] == 0
        and v["written"] == s["messages_logged"]
        and v["dropped"] == v["published_not_logged"]
        and v["published_not_logged"] > 0
    )
    return v


CHECKS: dict[str, Callable[[dict], dict]] = {
    "disk-full": disk_full,
    "common": common,
    "kill-agent": kill_agent,
    "kill-world": kill_world,
    "kill-logger": kill_logger,
    "garbage": garbage,
    "lidar-fault": lidar_fault,
    "battery-fault": battery_fault,
    "restart-agent": restart_agent,
    "partition": partition,
    "netem": netem,
    "rogue": rogue,
    "pause-logger": pause_logger,
    "pause-world": pause_world,
    "pause-agent": pause_agent,
    "pause-agent-long": pause_agent,
    "pause-logger-long": pause_logger,
    "pause-world-long": pause_world,
    "kill-router": kill_router,
    "kill-router-hosts": kill_router,
    "loss": loss,
    "loss-5": loss,
    "loss-20": loss,
    "loss-realtime": loss,
}
