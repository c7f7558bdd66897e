"""`dream faults list` and `dream faults run SCENARIO`: fly a mission, inject its faults, judge the run.

A scenario is a TOML file (the built-in ones are in `dream/faults/scenarios/`):

    description = "what is injected and what must happen"
    check = "kill-agent"                  # the verdict function (dream.faults.checks)
    [mission]                             # dream run options (robots, seed, allocator, soc, secure,
                                          # world_model: the ideal world unless it says realistic, ...)
    robots = 3
    [[fault]]                             # one or more, each at a sim time
    at = 2.0
    action = "kill"                       # kill | restart | pause | lidar | battery | garbage | intrude | cut | heal | netem | clear | loss | loss_clear | fill | kill_router
    target = "agent/1"                    # kill, restart, pause: a role; lidar, battery, cut, heal (loss: optional): robot = K
    [limits]                              # numbers the verdict compares with
    detected_ms = 200
    [network]                             # optional: every robot its own network namespace
    relay = { delay_ms = 100, jitter_ms = 20, loss = 0.1 }   # optional: robots' links through a relay
    transport = "tcp"                     # what the robots' links carry Zenoh over: tcp (default) or udp
    [disk]                                # optional: the logger writes on a tmpfs of this size (mount's size=)
    size = "4m"
    [control]                             # the negative control: the handling under test switched off
    why = "agents without their watchdog" # (`dream faults run NAME --control`: its verdict must fail)
    mission = { allocator = "fixed" }     # mission options that differ, and flags added to roles
    role_args = { "agent/*" = ["--disable", "watchdog"] }
    network = { transport = "udp" }       # and [network] settings that differ

Faults act through the real interfaces: SIGKILL of a process (`kill_router`: the router every process
of a secure or a [network] run is a client of, started again on the same endpoints `seconds` of
wall time later), SIGSTOP and SIGCONT (`pause`, for `seconds` of wall time: a paused world stops
the sim clock), the world's and agents' `ctl` queries (a broken lidar, a drained battery), a rogue
process on the bus, and (with `[network]`, `dream.faults.network`) a robot's veth link taken down
and up again, or a relay on its link that holds back and loses traffic, or nftables rules that drop
a share of its packets (`loss`, with `percent`, until `loss_clear`), and (with `[disk]`,
`dream.faults.disk`) the logger's disk filled up (`fill`).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
import tomllib
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from base.platform import DT as SIM_DT  # the world's tick: faults also record the tick they came at
from base.runtime import free_port, machine
from dream.config import FleetConfig, parse_soc
from dream.faults.checks import CHECKS
from dream.faults.command import SCENARIOS
from dream.faults.disk import SmallDisk
from dream.faults.network import LEASE_MS, Network, NetworkUnavailable
from dream.faults.record import read_log
from dream.fleet import Flight, fly
from dream.secure import SecureRouter
from logs.logger import CHUNK_BYTES
from logs.stream import recover
from protocol.access import agent_user

STALL_AFTER_S = 1.0  # how long after a pause ends the clock is still timed
RESUME_S = 30.0  # how long after a router's restart the clock may take to be heard again


def scenario_path(name: str) -> Path:
    path = Path(name)
    if path.suffix == ".toml" and path.exists():
        return path
    builtin = SCENARIOS / f"{name}.toml"
    if not builtin.exists():
        raise SystemExit(f"no scenario {name!r}: `dream faults list` shows the built-in ones")
    return builtin


def query(flight: Flight, name: str, payload: dict) -> dict:
    """Ask a process's `ctl` queryable; its JSON answer."""
    for reply in flight.session.get(flight.keys.ctl(name), payload=json.dumps(payload), timeout=5.0):
        if reply.ok is not None:
            return json.loads(reply.ok.payload.to_bytes())
    raise RuntimeError(f"ctl/{name} did not answer")


class ClockWatch:
    """The wall-clock (monotonic) arrival of every world clock tick at the runner, from now on."""

    def __init__(self, flight: Flight) -> None:
        self.arrivals: list[float] = []
        self._sub = flight.session.declare_subscriber(
            flight.keys.clock, lambda sample: self.arrivals.append(time.monotonic())
        )

    def close(self) -> None:
        self._sub.undeclare()


class Injector:
    """Does each fault once its sim time has come, and records what it did and when."""

    def __init__(
        self,
        faults: list[dict],
        garbage_seed: int,
        network: Network | None = None,
        router: SecureRouter | None = None,
        disk: SmallDisk | None = None,
    ) -> None:
        self.pending = sorted(faults, key=lambda f: f["at"])
        self.flight: Flight | None = None
        self.done: list[dict] = []
        self.garbage_seed = garbage_seed
        self.network = network
        self.router = router
        self.disk = disk
        self.pauses: list[tuple[threading.Timer, ClockWatch, float, dict]] = []

    def finish(self) -> None:
        """End every pause (a mission can end while a process is stopped) and say how long the clock
        stood still from the pause to a second after the resume: its longest gap between two ticks
        (or from the pause to the end of that window, if no tick came at all; a mission that ended
        meanwhile is no stall)."""
        for timer, ticks, t_stop, stall in self.pauses:
            timer.join()
            time.sleep(max(0.0, stall["resumed_mono"] + STALL_AFTER_S - time.monotonic()))
            ticks.close()
            end = stall["resumed_mono"] + STALL_AFTER_S
            window = [t_stop] + [t for t in ticks.arrivals if t <= end]
            stall["ticks"] = len(window) - 1
            gaps = [b - a for a, b in zip(window, window[1:])] or [end - t_stop]
            stall["longest_gap_s"] = round(max(gaps), 3)

    def __call__(self, flight: Flight) -> None:
        self.flight = flight  # for what the run heard, once it is over
        while self.pending and flight.monitor.sim_time >= self.pending[0]["at"]:
            fault = self.pending.pop(0)
            record = {**fault, "sim_time": flight.monitor.sim_time, "tick": round(flight.monitor.sim_time / SIM_DT)}
            record.update(getattr(self, fault["action"])(flight, fault))
            record.setdefault("t_mono", time.monotonic())
            self.done.append(record)

    def kill(self, flight: Flight, fault: dict) -> dict:
        extra = {}
        if fault["target"] == "logger":  # how far the file had got: what a recovery must save
            for reply in flight.session.get(flight.keys.ctl("logger"), timeout=5.0):
                if reply.ok is not None:
                    extra["written_before"] = json.loads(reply.ok.payload.to_bytes())["written"]
        t_wall, t_mono = time.time_ns(), time.monotonic()
        flight.fleet.procs[fault["target"]].kill()
        return {"t_wall_ns": t_wall, "t_mono": t_mono, **extra}

    def heard(self) -> dict[tuple[str, int], int]:
        """(sender, incarnation) -> how many messages its final report says it published, as `dream run`
        heard the reports (the log may have lost some)."""
        reports = self.flight.monitor.reports.values() if self.flight else ()
        return {(r.sender, r.incarnation): r.published for r in reports}

    def restart(self, flight: Flight, fault: dict) -> dict:
        """SIGKILL an agent, wait until the others have seen it go, start it again. Its battery is the
        same physical pack: the new process starts from the charge the old one last reported."""
        role = fault["target"]
        k = int(role.split("/")[1])
        done = self.kill(flight, fault)
        deadline = time.monotonic() + 10
        while k in flight.monitor.live and time.monotonic() < deadline:
            time.sleep(0.02)
        last = flight.monitor.battery.get(k)
        if last is not None:
            cfg = flight.cfg
            socs = list(cfg.soc_per_robot) or [cfg.agent.soc] * cfg.robots
            socs[k] = round(last.soc, 4)
            flight.fleet.commands[role] = replace(cfg, soc_per_robot=socs).commands()[role]
        flight.fleet.start(role)
        return {**done, "t_restart_mono": time.monotonic(), "soc_restart": last.soc if last else None}

    def kill_router(self, flight: Flight, fault: dict) -> dict:
        """SIGKILL the router every process is a client of (a secure run's, or the [network]'s), and
        start it again `seconds` later (wall time) on the same endpoints with the same passwords, rules
        and config: the fleet is cut off from itself meanwhile, and its clients must reconnect."""
        router = self.router or self.network
        if router is None:
            raise RuntimeError("the kill_router fault needs a secure mission (secure = true) or a [network] table")
        t_wall, t_mono = time.time_ns(), time.monotonic()
        router.kill_router()
        time.sleep(fault["seconds"])
        router.start_router()
        done = {
            "t_wall_ns": t_wall,
            "t_mono": t_mono,
            "restart_wall_ns": time.time_ns(),
            "restart_mono": time.monotonic(),
        }
        # The world's tick at the restart cannot be heard (this process was cut off too): the first one
        # heard after it is, once the world and this process are back (none: the clock never resumed).
        before, deadline = flight.monitor.sim_time, time.monotonic() + RESUME_S
        while flight.monitor.sim_time == before and time.monotonic() < deadline:
            time.sleep(0.01)
        resumed = flight.monitor.sim_time != before
        return {
            **done,
            "resumed_tick": round(flight.monitor.sim_time / SIM_DT) if resumed else None,
            "resumed_mono": time.monotonic() if resumed else None,
        }

    def pause(self, flight: Flight, fault: dict) -> dict:
        """SIGSTOP a process, and SIGCONT it `seconds` later (wall time, from a timer: a paused world
        stops the sim clock that other faults wait for). From then on the clock's arrivals at this
        process are timed, so that the verdict can say how long the fleet stood still."""
        proc = flight.fleet.procs[fault["target"]]
        ticks = ClockWatch(flight)
        os.kill(proc.pid, signal.SIGSTOP)
        t_stop = time.monotonic()
        stall: dict = {}  # filled in by `finish`

        def resume() -> None:
            os.kill(proc.pid, signal.SIGCONT)
            stall["resumed_mono"] = time.monotonic()

        timer = threading.Timer(fault["seconds"], resume)
        timer.start()
        self.pauses.append((timer, ticks, t_stop, stall))
        return {"t_mono": t_stop, "t_wall_ns": time.time_ns(), "stall": stall}

    def fill(self, flight: Flight, fault: dict) -> dict:
        """Take all the room left on the logger's disk (the scenario's `[disk]`): its next write fails."""
        if self.disk is None:
            raise RuntimeError("the fill fault needs the scenario's [disk] table: the small disk the logger writes on")
        return self.disk.fill()

    def lidar(self, flight: Flight, fault: dict) -> dict:
        answer = query(
            flight, "world", {"lidar_fault": {"robot": fault["robot"], "mode": fault["mode"], "ticks": fault["ticks"]}}
        )
        if not answer.get("ok"):
            raise RuntimeError(f"the world refused the lidar fault: {answer}")
        return answer

    def battery(self, flight: Flight, fault: dict) -> dict:
        t_wall = time.time_ns()
        answer = query(flight, f"agent/{fault['robot']}", {"battery_fault": {"soc": fault["soc"]}})
        if not answer.get("ok"):
            raise RuntimeError(f"agent {fault['robot']} refused the battery fault: {answer}")
        return {"t_wall_ns": t_wall}

    def _net(self, fault: dict) -> Network:
        if self.network is None:
            raise RuntimeError(f"the {fault['action']} fault needs the scenario's [network] table")
        return self.network

    def cut(self, flight: Flight, fault: dict) -> dict:
        """Robot K's veth link goes down: its agent can neither hear nor be heard."""
        return self._net(fault).cut(fault["robot"])

    def heal(self, flight: Flight, fault: dict) -> dict:
        return self._net(fault).heal(fault["robot"])

    def loss(self, flight: Flight, fault: dict) -> dict:
        """Every robot's link (or robot K's) starts to drop `percent` % of its packets each way (nftables)."""
        return self._net(fault).loss(fault["percent"], fault.get("robot"))

    def loss_clear(self, flight: Flight, fault: dict) -> dict:
        """The links drop nothing again; what their rules dropped is recorded."""
        return self._net(fault).loss_clear(fault.get("robot"))

    def netem(self, flight: Flight, fault: dict) -> dict:
        """Every robot's relay starts to delay and lose its traffic."""
        return self._net(fault).netem(on=True)

    def clear(self, flight: Flight, fault: dict) -> dict:
        """The relays pass traffic straight through again: the network has recovered."""
        return self._net(fault).netem(on=False)

    def intrude(self, flight: Flight, fault: dict) -> dict:
        """An intruder tries to join a secure run without (right) credentials, then with robot K's
        stolen ones to speak for another robot (`dream.faults.intruder`)."""
        if self.router is None:
            raise RuntimeError("the intrude fault needs a secure mission (secure = true)")
        robot = fault.get("robot", 1)
        attempts, code = run_tool(
            "dream.faults.intruder",
            [
                "--run",
                flight.cfg.run,
                "--connect",
                self.router.endpoint,
                "--password-file",
                str(self.router.passwords[agent_user(robot)]),
                "--robot",
                str(robot),
                "--victim",
                str(fault.get("victim", 2)),
                "--rounds",
                str(fault.get("rounds", 100)),
            ],
            timeout=120,
        )
        return {"attempts": attempts, "intruder_exit": code}

    def garbage(self, flight: Flight, fault: dict) -> dict:
        """A rogue process floods the bus; the mission flies on meanwhile, but is not let end before
        the flood is over (the reject counts are checked against what was sent)."""
        poison = (
            ["--poison", fault["poison"], "--poison-per-key", str(fault.get("poison_per_key", 1000))]
            if "poison" in fault
            else []
        )
        sent, code = run_tool(
            "dream.faults.rogue",
            [
                "--run",
                flight.cfg.run,
                "--robots",
                str(flight.cfg.robots),
                "--count",
                str(fault["count"]),
                "--seed",
                str(self.garbage_seed),
                "--connect",
                flight.cfg.endpoint,
                *poison,
            ],
            timeout=300,
        )
        return {"sent": sent, "rogue_exit": code}


def run_tool(module: str, args: list[str], timeout: float) -> tuple[dict, int]:
    """Run a fault tool to its end: the JSON it printed (empty if it failed), and its exit code."""
    proc = subprocess.run(
        [sys.executable, "-m", module, *args], capture_output=True, stdin=subprocess.DEVNULL, text=True, timeout=timeout
    )
    return (json.loads(proc.stdout) if proc.returncode == 0 else {}), proc.returncode


def run_scenario(name: str, seed: int | None, out: Path | None, progress: bool = True, control: bool = False) -> dict:
    """Fly scenario `name` and judge it. `control`: its negative control instead, the same mission
    with the handling it tests switched off (the scenario's `[control]` table), whose verdict must fail."""
    path = scenario_path(name)
    return fly_scenario(tomllib.loads(path.read_text()), path, seed, out, progress, control)


def fly_scenario(
    spec: dict, path: Path, seed: int | None, out: Path | None, progress: bool = True, control: bool = False
) -> dict:
    """`run_scenario` for a scenario already read (`path` names it: a file, or a made-up one)."""
    mission = dict(spec.get("mission", {}))
    switch = spec.get("control", {}) if control else {}
    if control and not switch:
        raise SystemExit(f"{path}: no [control] table: nothing says how to switch its handling off")
    mission.update(switch.get("mission", {}))
    if seed is not None:
        mission["seed"] = seed
    # The ideal world unless the scenario says otherwise: the checks hold what the world applied to
    # what was commanded, tick by tick, and in the realistic world a commanded velocity is only
    # approached (a stop too), and the odometry that says what was applied is noisy.
    mission.setdefault("world_model", "ideal")
    soc = mission.pop("soc", None)
    secure = mission.pop("secure", False)
    try:
        cfg = FleetConfig.of(**mission)
    except TypeError as err:
        raise SystemExit(f"{path}: {err} in [mission]") from None
    cfg.soc_per_robot = parse_soc(soc, cfg.robots, cfg.world.seed)
    cfg.logger.out = out or Path(tempfile.mkdtemp(prefix="dream-faults-")) / f"{path.stem}.mcap"
    cfg.endpoint = f"tcp/127.0.0.1:{free_port()}"
    network = router = disk = None
    with ExitStack() as stack:
        if "network" in spec:  # raises NetworkUnavailable where namespaces cannot be made
            net = {**spec["network"], **switch.get("network", {})}
            network = stack.enter_context(
                Network(
                    cfg.robots,
                    relay=net.get("relay"),
                    seed=cfg.world.seed,
                    transport=net.get("transport", "tcp"),
                    nftables=any(f["action"] == "loss" for f in spec["fault"]),
                    lease_ms=net.get("lease_ms", LEASE_MS),
                )
            )
            network.configure(cfg)
        if secure:
            # `secure = "open"`: the router's rules default to allow (the rogue scenario's negative control)
            router = stack.enter_context(
                SecureRouter(cfg.run, cfg.robots, default="allow" if secure == "open" else "deny")
            )
            router.configure(cfg)
        if "disk" in spec:  # raises DiskUnavailable where a tmpfs cannot be mounted (it needs root)
            disk = stack.enter_context(SmallDisk(spec["disk"]["size"]))
            disk.configure(cfg)
        for role, args in switch.get("role_args", {}).items():  # "agent/*": every agent
            for each in [f"agent/{k}" for k in range(cfg.robots)] if role == "agent/*" else [role]:
                cfg.role_args[each] = cfg.role_args.get(each, []) + list(args)
        injector = Injector(spec["fault"], cfg.world.seed, network, router, disk)
        try:
            summary = fly(cfg, progress=progress, inject=injector)
        finally:
            injector.finish()
    log_path = cfg.out
    if any(f["action"] == "kill" and f["target"] == "logger" for f in injector.done):
        log_path = cfg.out.with_name(cfg.out.stem + "-recovered.mcap")  # read what a recovery saves
        recover(cfg.out, log_path)
    limits = dict(spec.get("limits", {}))
    limits.setdefault("chunk_messages", CHUNK_BYTES // 64)
    record = {
        "scenario": path.stem,
        "description": spec.get("description", ""),
        "seed": cfg.world.seed,
        "control": switch.get("why") if control else None,
        "check": limits,
        "faults": injector.done,
        "not_done": injector.pending,
        "summary": summary.to_dict(),
        "log": read_log(log_path, injector.heard()),
    }
    if network is not None:
        record["network"] = network.report()
    record = json.loads(json.dumps(record))  # the checkers see what a saved record holds
    record["verdict"] = CHECKS[spec.get("check", path.stem)](record)
    if injector.pending:
        record["verdict"]["passed"] = False
        record["verdict"]["error"] = f"the mission ended before {len(injector.pending)} fault(s) were injected"
    return record


def print_verdict(record: dict) -> None:
    v = record["verdict"]
    control = f" [negative control: {record['control']}]" if record.get("control") else ""
    print(f"{record['scenario']} (seed {record['seed']}){control}: {'PASSED' if v['passed'] else 'FAILED'}")
    for f in record["faults"]:
        what = {k: f[k] for k in ("action", "target", "robot", "mode", "soc", "count", "percent") if k in f}
        print(f"  injected at {f['sim_time']:.1f} s sim: {what}")
    for key, value in v.items():
        if key not in ("passed", "goals"):
            print(f"  {key}: {json.dumps(value)[:300]}")
    print(f"  goals reached by: {json.dumps(v.get('goals', {}).get('reached_by', {}))}")


#: verdict keys that, when not empty or not zero, say what went wrong (besides any `false`)
BAD_WHEN_SET = (
    "collisions",
    "stranded",
    "lost",
    "crashed",
    "goals_held_twice",
    "victim_moved_by_others",
    "moved_on_stale_command",
    "left_with_dead_robots",
    "error",
    "not_injected",
)
NOTES_MARK = "<!-- notes below: kept when `dream faults all` writes this file again -->"


def why_failed(verdict: dict) -> list[str]:
    """The parts of a failed verdict that failed: every `false`, and every non-empty sign of trouble."""
    out = [key for key, value in verdict.items() if value is False and key != "passed"]
    out += [f"{key}={json.dumps(verdict[key])[:120]}" for key in BAD_WHEN_SET if verdict.get(key)]
    goals = verdict.get("goals", {})
    if goals and not goals.get("every_goal_once", True):
        out.append(f"reached_by={json.dumps(goals['reached_by'])}")
    return out


def injected(record: dict) -> str:
    return "; ".join(
        f"{f['action']} "
        + ", ".join(
            f"{k}={f[k]}"
            for k in (
                "target",
                "robot",
                "victim",
                "mode",
                "ticks",
                "soc",
                "count",
                "seconds",
                "rounds",
                "delay_ms",
                "jitter_ms",
                "loss",
                "percent",
            )
            if k in f
        )
        + f" at {f['sim_time']:.1f} s sim"
        for f in record["faults"]
    )


def reliability_markdown(
    records: list[dict], nemesis: dict | None, command: str, skipped: dict[str, str] | None = None, notes: str = ""
) -> str:
    """`docs/reliability.md`: pass counts per scenario over its seeds (and of the nemesis), the commit,
    what failed in every failed run; then each run's measurements."""
    by_name: dict[str, list[dict]] = {}
    for r in records:
        by_name.setdefault(r["scenario"], []).append(r)
    lines = [
        "# Reliability: fault-injection scenarios",
        "",
        f"Written by `{command}` at commit {commit()} on {machine()}. Each run is one real mission (world, "
        "agents with PyBaMM batteries, logger, all separate processes on loopback Zenoh) with the fault injected "
        "through a real interface; the verdict is `dream.faults.checks`, on the world's logged truth. Run one with "
        "`dream faults run NAME --seed S --json PATH`; its negative control (the handling switched off, the "
        "verdict must fail) with `--control`.",
        "",
        "| scenario | passed | failed runs: what failed |",
        "|---|---|---|",
    ]
    for name, runs in by_name.items():
        failed = [
            f"seed {r['seed']}: " + ", ".join(why_failed(r["verdict"])) for r in runs if not r["verdict"]["passed"]
        ]
        lines.append(
            f"| {name} | {sum(r['verdict']['passed'] for r in runs)}/{len(runs)} | {'; '.join(failed) or '-'} |"
        )
    for name, why in (skipped or {}).items():
        lines.append(f"| {name} | skipped | {why} |")
    if nemesis is not None:
        failed = [
            f"seed {m['seed']} ({', '.join(f['action'] + ' ' + str(f.get('target', f.get('robot', ''))) for f in m['faults'])}): "
            + ", ".join(why_failed(m))
            for m in nemesis["missions"]
            if not m["passed"]
        ]
        lines.append(
            f"| nemesis, {len(nemesis['missions'][0]['faults']) if nemesis['missions'] else 0} random faults "
            f"a mission | {nemesis['passed']}/{nemesis['total']} | {'; '.join(failed) or '-'} |"
        )
    lines += ["", "## Every run", "", "| scenario | injected | measured | verdict |", "|---|---|---|---|"]
    for r in records:
        v = r["verdict"]
        measured = {k: val for k, val in v.items() if k not in ("passed", "goals", "lost", "faults", "rejected")}
        if "rejected" in v:
            measured["rejected (counted/expected)"] = {
                p: f"{x['counted']}/{x['expected']}" for p, x in v["rejected"].items()
            }
        if "faults" in v:
            measured["faults"] = [{k: w[k] for k in ("robot", "mode", "ticks", "reported")} for w in v["faults"]]
        measured["lost"] = v.get("lost", {})
        lines.append(
            f"| {r['scenario']} (seed {r['seed']}) | {injected(r)} | `{json.dumps(measured)}` | "
            f"{'passed' if v['passed'] else '**failed**'} |"
        )
    return "\n".join(lines + ["", NOTES_MARK, notes.strip(), ""])


def commit() -> str:
    """The commit this tree is at (with `+` if it has uncommitted changes), for the report."""

    def git(*args: str) -> str:
        return subprocess.run(["git", *args], capture_output=True, text=True, cwd=SCENARIOS).stdout.strip()

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+" if git("status", "--porcelain", "--untracked-files=no") else "")


def main(args: argparse.Namespace) -> int:
    if args.verb == "nemesis":
        from dream.faults import nemesis

        return nemesis.main(args)
    if args.verb == "list":  # by name: a path sorts `kill-router-hosts.toml` before `kill-router.toml`
        for path in sorted(SCENARIOS.glob("*.toml"), key=lambda p: p.stem):
            print(f"{path.stem:<14} {tomllib.loads(path.read_text()).get('description', '')}")
        return 0
    if args.verb == "all":
        records, skipped = [], {}
        names = args.scenarios.split(",") if args.scenarios else sorted(p.stem for p in SCENARIOS.glob("*.toml"))
        for name in tqdm(names, unit="scenario", disable=args.quiet, file=sys.stderr, desc="scenarios"):
            for seed in range(args.seeds) if args.seeds > 1 else [None]:  # one run: the scenario's own seed
                try:
                    records.append(run_scenario(name, seed, None, progress=False))
                except NetworkUnavailable as why:
                    skipped[name] = f"network namespaces cannot be made here ({why})"
                    break
                print_verdict(records[-1])
        nemesis_out = None
        if args.nemesis:
            from dream.faults import nemesis

            nemesis_out = nemesis.run(list(range(args.nemesis)), 3, progress=not args.quiet)
        notes = (
            args.out.read_text().split(NOTES_MARK, 1)[1]
            if args.out.exists() and NOTES_MARK in args.out.read_text()
            else ""
        )
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(
            reliability_markdown(records, nemesis_out, "dream faults all " + shlex.join(sys.argv[3:]), skipped, notes)
        )
        if args.json:
            args.json.write_text(json.dumps({"scenarios": records, "nemesis": nemesis_out}, indent=2))
        if nemesis_out is not None and nemesis_out["passed"] < nemesis_out["total"]:
            return 1
        return 0 if all(r["verdict"]["passed"] for r in records) else 1
    try:
        record = run_scenario(args.scenario, args.seed, args.out, progress=not args.quiet, control=args.control)
    except NetworkUnavailable as why:
        print(f"{args.scenario}: SKIPPED: network namespaces cannot be made here ({why})")
        return 0
    print_verdict(record)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(record, indent=2))
    if args.control:  # the control shows the verdict can fail: it succeeds when the verdict fails
        print(
            "negative control: the verdict failed, as it must"
            if not record["verdict"]["passed"]
            else "negative control: the verdict PASSED with the handling off: it cannot tell"
        )
        return 1 if record["verdict"]["passed"] else 0
    return 0 if record["verdict"]["passed"] else 1
