"""Repeated log lines collapsed (#21): the first goes out, repeats within the window are counted."""

from __future__ import annotations

import logging
import subprocess
import sys
from collections.abc import Iterator

import pytest

from base.logrepeats import CollapseRepeats

MISSING = "robot %d: robot %d did not answer in the allocation round: leaving it out"


class Lines(logging.Handler):
    """The messages that got through, as they would be written."""

    def __init__(self) -> None:
        super().__init__()
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.lines.append(record.getMessage())
        except Exception:  # as logging's own handlers do
            self.handleError(record)


@pytest.fixture
def logger() -> Iterator[tuple[logging.Logger, Lines, CollapseRepeats]]:
    log = logging.getLogger("tests.repeats")
    lines, repeats = Lines(), CollapseRepeats(window=10.0)
    lines.addFilter(repeats)
    log.addHandler(lines)
    log.propagate = False
    yield log, lines, repeats
    log.removeHandler(lines)
    log.propagate = True


def at(log: logging.Logger, created: float, msg: str, *args: object, level: int = logging.WARNING) -> None:
    """Log a record as if made `created` s into the run (the filter goes by records' times)."""
    record = log.makeRecord(log.name, level, __file__, 0, msg, args, None)
    record.created = created
    log.handle(record)


def test_a_flood_of_one_warning_reads_as_its_first_line_and_a_count_every_window(logger) -> None:
    """One warning every 5 ms for 25 s, as in #21's exploration: one line per 10 s, each after the
    first saying how many it stands for."""
    log, lines, _ = logger
    for i in range(5000):
        at(log, 100.0 + i * 0.005, MISSING, 0, 1)
    first = "robot 0: robot 1 did not answer in the allocation round: leaving it out"
    assert lines.lines == [first, f"{first} (… 1999 more in the last 10 s)", f"{first} (… 1999 more in the last 10 s)"]


def test_other_messages_go_out_and_a_late_repeat_says_how_long_it_counted(logger) -> None:
    """Other messages, those of one template with other arguments too, and other levels go out at
    once; a repeat after a quiet spell carries the count of the window before it, and its length."""
    log, lines, _ = logger
    at(log, 0.0, MISSING, 0, 1)
    at(log, 0.1, MISSING, 0, 2)  # another robot: another message
    at(log, 0.2, "agent %d %s", 1, "joined")
    at(log, 0.3, "agent %d %s", 2, "joined")
    at(log, 0.4, MISSING, 0, 1, level=logging.INFO)
    for t in (1.0, 2.0, 3.0):
        at(log, t, MISSING, 0, 1)
    at(log, 9.9, MISSING, 0, 1)  # still inside the window
    at(log, 42.0, MISSING, 0, 1)
    at(log, 43.0, MISSING, 0, 1)  # a new window began at 42 s
    at(log, 60.0, MISSING, 0, 1)  # nothing held back since 43 s: no count
    miss = "robot 0: robot 1 did not answer in the allocation round: leaving it out"
    assert lines.lines == [
        miss,
        "robot 0: robot 2 did not answer in the allocation round: leaving it out",
        "agent 1 joined",
        "agent 2 joined",
        miss,  # at INFO
        f"{miss} (… 4 more in the last 42 s)",
        f"{miss} (… 1 more in the last 18 s)",
    ]


def test_what_is_held_back_at_the_end_is_written_with_its_count(logger) -> None:
    log, lines, repeats = logger
    for i in range(5):
        at(log, 1.0 + i, MISSING, 0, 1)
    at(log, 2.5, "robot %d: %s %s", 0, "watchdog", "no scan for 0.5 s: stopping")
    at(log, 3.5, "robot %d: %s %s", 0, "watchdog", "no scan for 0.5 s: stopping")
    repeats.flush(log.handlers)
    miss = "robot 0: robot 1 did not answer in the allocation round: leaving it out"
    stop = "robot 0: watchdog no scan for 0.5 s: stopping"
    # the last held-back line of each kind, saying how many others it stands for
    assert lines.lines == [miss, stop, stop, f"{miss} (… 3 more in the last 4 s)"]
    repeats.flush(log.handlers)  # nothing held back any more
    assert len(lines.lines) == 4


def test_one_filter_on_two_handlers_decides_each_record_once(logger) -> None:
    log, lines, repeats = logger
    other = Lines()
    other.addFilter(repeats)
    log.addHandler(other)
    try:
        for t in (0.0, 1.0, 11.0):
            at(log, t, MISSING, 0, 1)
    finally:
        log.removeHandler(other)
    assert (
        lines.lines == other.lines and len(lines.lines) == 2 and lines.lines[1].endswith("(… 1 more in the last 11 s)")
    )


def test_a_malformed_call_is_left_to_the_handler() -> None:
    """Arguments that do not fit the template: the handler reports it, as it would without the
    filter; the filter itself does not raise."""
    lines, errors = Lines(), []
    lines.addFilter(CollapseRepeats())
    lines.handleError = errors.append  # type: ignore[method-assign]
    record = logging.makeLogRecord({"msg": "robot %d: %s", "args": ("not a number", "x")})
    lines.handle(record)
    assert errors == [record] and not lines.lines


def test_a_process_that_floods_writes_its_first_line_and_at_exit_the_count() -> None:
    """As `dream` sets logging up: basicConfig, then the filter on the root's handler; the lines held
    back when the process ends are written at exit."""
    code = (
        "import logging, sys\n"
        "from base.logrepeats import collapse_repeats\n"
        "logging.basicConfig(level='INFO', format='%(levelname)s %(message)s', stream=sys.stderr)\n"
        "collapse_repeats()\n"
        "log = logging.getLogger('agents.allocation')\n"
        f"for _ in range(1000): log.warning({MISSING!r}, 0, 1)\n"
        "log.info('done')\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    miss = "WARNING robot 0: robot 1 did not answer in the allocation round: leaving it out"
    assert proc.stderr.splitlines() == [miss, "INFO done", f"{miss} (… 998 more in the last 0 s)"]
