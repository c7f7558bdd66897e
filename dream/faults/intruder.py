"""An intruder for the `rogue` scenario: tries to get into a secure run (`dream run --secure`).

Three attempts, in turn:

1. a session with no credentials at all;
2. a session with robot 1's user name and a wrong password;
3. a session with robot 1's real credentials (a robot taken over) that tries to speak for robot 2:
   full-speed commands on its `cmd_vel`, a finished task, an empty battery, a blank scan (only the
   world may publish scans), a clock tick, an allocation message, robot 2's liveliness token, and a
   `ctl` query that would drain robot 2's battery; every one stamped with the sender `rogue`, so the
   log shows whether any got through;
4. the same session as an insider, on robot 1's own keys, which the router lets through: as
   `agent/1`, messages that name robot 2 inside (a full-speed command, a task, a battery, a status,
   an allocation message, a report), and a liveliness token of no robot (`alive/agent/x`). Every
   receiver must reject them (`protocol.identity`): robot 2's true motion stays its own.

Prints what happened as JSON on stdout.

    python -m dream.faults.intruder --run RUN --connect tcp/127.0.0.1:P --password-file agent-1.password
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import zenoh

from protocol.access import agent_user
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import (
    AllocMessage,
    BatteryState,
    ClockTick,
    LidarScan,
    Message,
    ProcessReport,
    RobotStatus,
    TaskState,
    VelocityCommand,
)
from protocol.session import ZenohOptions, open_session

CONNECT_TIMEOUT_MS = 2000
FAR_TICK = 2**40
SENDER = "rogue"


def options(endpoint: str, user: str | None = None, password_file: str | None = None) -> ZenohOptions:
    return ZenohOptions(
        mode="client",
        listen=[],
        connect=[endpoint],
        user=user,
        password_file=password_file,
        extra=[("connect/timeout_ms", str(CONNECT_TIMEOUT_MS))],
    )


def try_to_join(opts: ZenohOptions) -> dict:
    """Open a session and close it again: did the router let it in?"""
    try:
        with open_session(opts):
            return {"connected": True}
    except zenoh.ZError as err:
        return {"connected": False, "error": str(err).split(" at ")[0]}


def send(bus: Bus, fakes: list[tuple[str, Message]], rounds: int) -> dict[str, int]:
    """Publish every (key, message) `rounds` times over; how many went on each key."""
    sent: dict[str, int] = {}
    for _ in range(rounds):
        for key, msg in fakes:
            bus.publish(key, msg)
            sent[key] = sent.get(key, 0) + 1
        time.sleep(0.01)
    return sent


def speak_for(session: zenoh.Session, keys: Keys, victim: int, rounds: int) -> dict:
    """Publish as robot `victim` `rounds` times over; what was sent, and whether the ctl query got an answer."""
    bus = Bus(session, keys, SENDER)
    token = session.liveliness().declare_token(keys.alive("agent", victim))
    fakes = [
        (keys.cmd_vel(victim), VelocityCommand(robot=victim, v=1.0, omega=1.0)),
        (keys.task(victim), TaskState(robot=victim, phase="home", goals_reached=(0, 1, 2))),
        (keys.battery(victim), BatteryState(robot=victim, soc=0.0, depleted=True)),
        (keys.scan(victim), LidarScan(robot=victim, ranges=(0.0,) * 30)),
        (keys.clock, ClockTick(tick=10**6)),
        (keys.alloc(str(victim)), AllocMessage(robot=victim)),
    ]
    sent = send(bus, fakes, rounds)
    answers = [
        r
        for r in session.get(
            keys.ctl(f"agent/{victim}"), payload=json.dumps({"battery_fault": {"soc": 0.0}}), timeout=2.0
        )
        if r.ok is not None
    ]
    token.undeclare()
    bus.close()
    return {"sent": sent, "ctl_answered": bool(answers)}


def speak_inside(session: zenoh.Session, keys: Keys, robot: int, victim: int, rounds: int) -> dict:
    """Publish as `agent/<robot>` on its own keys, naming `victim` inside, and as itself claiming goals it
    never reached, `rounds` times over."""
    bus = Bus(session, keys, f"agent/{robot}")
    token = session.liveliness().declare_token(f"{keys.prefix}/alive/agent/x")
    # a tick far ahead: a lockstep world takes the latest command whose tick is not behind its own
    fakes = [
        (keys.cmd_vel(robot), VelocityCommand(robot=victim, tick=FAR_TICK, v=1.0, omega=1.0)),
        (keys.task(robot), TaskState(robot=victim, phase="home", goals_reached=(0, 1, 2))),
        (keys.battery(robot), BatteryState(robot=victim, soc=0.0, depleted=True)),
        (keys.status(robot), RobotStatus(robot=victim, state="depleted")),
        (keys.alloc(str(robot)), AllocMessage(robot=victim)),
        (keys.report("agent", robot), ProcessReport(role="agent", index=victim)),
        # robot 1 speaking for itself: goals it never reached, a view with none left open, a call for a new round
        (keys.task(robot), TaskState(robot=robot, phase="to_goal", goals_reached=(0, 1, 2))),
        (keys.alloc(str(robot)), AllocMessage(robot=robot, members=(0, 1, 2), open_goals=(), generation=7)),
    ]
    sent = send(bus, fakes, rounds)
    token.undeclare()
    bus.close()
    return {"sent": sent, "incarnation": bus.incarnation}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True)
    parser.add_argument("--connect", required=True, help="the secure run's router")
    parser.add_argument("--password-file", required=True, type=Path, help="robot 1's password (the stolen credentials)")
    parser.add_argument("--robot", type=int, default=1, help="whose credentials were stolen")
    parser.add_argument("--victim", type=int, default=2, help="the robot the intruder tries to speak for")
    parser.add_argument("--rounds", type=int, default=100, help="times each fake message is sent")
    args = parser.parse_args()
    keys, user = Keys(args.run), agent_user(args.robot)
    wrong = args.password_file.with_name("wrong.password")
    wrong.write_text(args.password_file.read_text().strip() + "x")
    out = {}
    with open_session(options(args.connect, user, str(args.password_file))) as session:
        # the insider first: its claims of goals never reached must land before the goals are reached
        out["insider"] = speak_inside(session, keys, args.robot, args.victim, args.rounds)
        out["stolen_credentials"] = {
            "user": user,
            "victim": args.victim,
            "connected": True,
            **speak_for(session, keys, args.victim, args.rounds),
        }
    out["no_credentials"] = try_to_join(options(args.connect))
    out["wrong_password"] = try_to_join(options(args.connect, user, str(wrong)))
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
