"""The summary's schema: made from its dataclasses, and the copy in docs/ is current (a real run's
summary is checked against it in test_fleet); agents' reports are parsed once, bad ones left out;
every lost message is counted, by sender and by kind (reliable or best-effort), and said."""

from __future__ import annotations

import json
import logging
import subprocess
from dataclasses import asdict, dataclass
from types import SimpleNamespace
from typing import Any

import jsonschema
import pytest
from conftest import DREAM, ROOT

from agents.agent import AgentReport
from base.schema import json_schema
from dream.monitor import Monitor
from dream.schema import summary_schema
from dream.summary import REALTIME_BEST_EFFORT, MessageCount, MessageCounter, print_messages
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import ClockTick, Message, ProcessReport, TaskState, VelocityCommand, WorldTruth, encode
from protocol.session import open_session


def test_the_schema_in_docs_is_the_one_the_code_makes() -> None:
    assert (ROOT / "docs" / "summary.schema.json").read_text() == summary_schema(), "run `dream schema`"


@dataclass
class Inner:
    """Nested."""

    n: int


@dataclass
class Outer:
    """Every kind of field the summary has."""

    x: float
    name: str | None
    inner: Inner | None
    items: list[Inner]
    pair: tuple[int, ...]
    by_key: dict[str, list[bool]]
    anything: Any


@dataclass
class IntKeys:
    """JSON has none."""

    by_number: dict[int, int]


def test_a_dataclass_schema_takes_what_asdict_makes_and_nothing_else() -> None:
    schema = json_schema(Outer)
    good = json.loads(json.dumps(asdict(Outer(1.5, None, Inner(2), [Inner(3)], (1, 2), {"a": [True]}, {"any": 1}))))
    jsonschema.validate(good, schema)
    jsonschema.validate({**good, "x": 1, "name": "n", "inner": None}, schema)  # an integer is a number
    for bad in (
        {k: v for k, v in good.items() if k != "pair"},  # a key missing
        {**good, "extra": 1},  # a key too many
        {**good, "x": "1.5"},
        {**good, "items": [{"n": 1.5}]},
        {**good, "inner": {"n": True}},  # a boolean is no integer
        {**good, "by_key": {"a": [1]}},
    ):
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(bad, schema)
    with pytest.raises(TypeError, match="no JSON schema"):
        json_schema(IntKeys)


def test_agent_reports_are_parsed_once_and_bad_ones_left_out(hub, caplog) -> None:
    good = AgentReport(
        allocation=[],
        rounds_total=2,
        peers_lost={"1": 3.0},
        watchdog_trips=[],
        claims_unconfirmed={},
        localization={},
        cpu={},
        radio_dropped=0,
    )
    with open_session(hub) as session:
        monitor = Monitor(Bus(session, Keys("summary-test"), "run"), robots=3)
        extras = [json.dumps(asdict(good)), "{not json", json.dumps({"rounds_total": 1}), "[1, 2]", ""]
        with caplog.at_level(logging.WARNING, logger="dream.monitor"):
            for k, extra in enumerate(extras):
                monitor.on_report(ProcessReport(role="agent", index=k, extra=extra))
        assert monitor.agent_reports == {"agent/0": good}
        assert len(monitor.reports) == 5
        assert sum("left out" in r.message for r in caplog.records) == 3
        monitor.on_report(ProcessReport(role="agent", index=0, extra="{}"))  # a later report, a bad one
        assert monitor.agent_reports == {}


def wire(topic: str, msg: Message) -> tuple[SimpleNamespace, SimpleNamespace]:
    """A raw message as `read_stream` hands it on: its channel and its record."""
    return SimpleNamespace(topic=f"dream/t/{topic}", message_encoding="msgpack"), SimpleNamespace(data=encode(msg))


def test_losses_are_counted_by_sender_and_kind_and_a_reliable_one_is_a_warning(capsys) -> None:
    counter = MessageCounter(REALTIME_BEST_EFFORT)
    logged = [
        *(
            wire("robot/0/cmd_vel", VelocityCommand(sender="agent/0", incarnation=1, seq=i))
            for i in range(10)
            if i != 4
        ),
        # killed: no report, so its count is up to its last number logged
        *(wire("robot/1/task", TaskState(sender="agent/1", incarnation=2, robot=1, seq=i)) for i in (0, 1, 2, 5)),
        # both kinds: clock ticks (best-effort) at even numbers, truth (reliable) at odd ones; 2 and 3 lost
        *(wire("world/clock", ClockTick(sender="world", incarnation=3, seq=i)) for i in (0, 4, 6, 8)),
        *(wire("world/truth", WorldTruth(sender="world", incarnation=3, seq=i)) for i in (1, 5, 7, 9)),
        wire("report/world/0", ProcessReport(sender="world", incarnation=3, seq=10, role="world", published=11)),
        (SimpleNamespace(topic="dream/t/robot/0/cmd_vel", message_encoding="msgpack"), SimpleNamespace(data=b"\0")),
        wire("robot/0/cmd_vel", VelocityCommand(sender="agent/1", incarnation=2, seq=3)),  # not its key
    ]
    for channel, record in logged:
        counter.on_message(None, channel, record)
    m = counter.tally({("agent/0", 1): 10}, {"world": 1})  # the world's one truth missing: seq 3
    assert m.reliable == MessageCount(22, 18, 4, {"agent/0": 1, "agent/1": 2, "world": 1})
    assert m.best_effort == MessageCount(5, 4, 1, {"world": 1})
    assert m.unnumbered == 2
    print_messages(m, 24, 5, "x.mcap")
    out = capsys.readouterr().out.splitlines()
    assert out[0] == "messages: 27 published, 24 logged in 5 channels, 5 lost -> x.mcap"
    assert out[1] == "  reliable: 22 published, 18 logged, 4 lost (agent/0 1, agent/1 2, world 1)"
    assert out[2].startswith("  best-effort: 5 published, 4 logged, 1 lost (world 1): world/clock, robot/*/odom")
    assert out[-1].startswith("WARNING: 4 messages sent reliably were lost (agent/0 1, agent/1 2, world 1)")


@pytest.fixture(scope="module")
def realtime_mission(tmp_path_factory) -> tuple[dict, str, str]:
    """One short realtime mission (the world sends its clock, odometry and scans best-effort there):
    its summary, its stdout and its stderr."""
    tmp = tmp_path_factory.mktemp("realtime")
    proc = subprocess.run(
        DREAM
        + ["run", "--quiet", "--robots", "3", "--seed", "1", "--world", "ideal", "--clock", "realtime"]
        + ["--out", str(tmp / "run.mcap"), "--summary", str(tmp / "summary.json")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert (tmp / "summary.json").exists(), proc.stderr[-3000:]
    return json.loads((tmp / "summary.json").read_text()), proc.stdout, proc.stderr


def test_a_real_mission_names_every_loss_by_kind(realtime_mission) -> None:
    summary, stdout, _ = realtime_mission
    m = summary["messages"]
    for kind in ("reliable", "best_effort"):
        c = m[kind]
        assert c["published"] == c["logged"] + c["lost"] and c["lost"] == sum(c["lost_by_sender"].values()), kind
    # the reports' count, split by kind; the log's, less what no process sent
    assert m["reliable"]["published"] + m["best_effort"]["published"] == summary["messages_published"]
    assert m["reliable"]["logged"] + m["best_effort"]["logged"] == summary["messages_logged"] - m["unnumbered"]
    assert m["reliable"]["lost"] == 0 and m["best_effort"]["logged"] > 0
    assert set(m["best_effort"]["lost_by_sender"]) <= {"world"}
    lines = stdout.splitlines()
    lost = m["reliable"]["lost"] + m["best_effort"]["lost"]
    assert any(line.startswith("messages: ") and line.endswith(f", {lost} lost -> {summary['mcap']}") for line in lines)
    assert f"  reliable: {m['reliable']['published']} published, {m['reliable']['logged']} logged, 0 lost" in lines
    assert any(line.startswith(f"  best-effort: {m['best_effort']['published']} published") for line in lines)
    assert "WARNING" not in stdout


def test_a_mission_that_reaches_every_goal_ended_complete_and_quiet_shows_no_bar(realtime_mission) -> None:
    summary, stdout, stderr = realtime_mission
    assert summary["ended"] == "complete" and summary["goals_reached"] == 3
    assert stdout.splitlines()[1].startswith("mission goals complete: 3/3 goals")
    assert "live [" not in stderr and "robots |" not in stderr and "ended (" not in stderr
