"""The summary's schema: made from its dataclasses, and the copy in docs/ is current (a real run's
summary is checked against it in test_fleet); agents' reports are parsed once, bad ones left out."""

from __future__ import annotations

import json
import logging
from dataclasses import asdict, dataclass
from typing import Any

import jsonschema
import pytest
from conftest import ROOT

from agents.agent import AgentReport
from base.schema import json_schema
from dream.monitor import Monitor
from dream.schema import summary_schema
from protocol.bus import Bus
from protocol.keys import Keys
from protocol.messages import ProcessReport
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
        allocation=[], rounds_total=2, peers_lost={"1": 3.0}, watchdog_trips=[], claims_unconfirmed={}, localization={}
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
