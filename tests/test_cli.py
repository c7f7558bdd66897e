"""`dream run` refuses what cannot work before it starts anything, ends its start-up at once when a
child fails or at Ctrl-C, and says why in one line: never a traceback. Every command's help tells
every option, `dream log` says in one line what is wrong with a file, and a bench writes docs only
when asked."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import resource
import signal
import subprocess
import time
from pathlib import Path

import psutil
import pytest
from conftest import DREAM, ROOT

from base.runtime import free_port
from benchmarks import report
from dream import cli, config
from dream.config import FleetConfig, no_room
from dream.fleet import fly
from dream.supervisor import Fleet, StartupError
from logs.logger import McapLog, Record
from protocol.messages import ClockTick, encode
from world.scenario import FLEET, LayoutError, generate

#: "At once": the interpreter and `dream run`'s imports take most of it, 3 s of a quiet machine's wall
#: time. On a busy one (other tests on its cores) the wall time is many times its CPU time: the wall
#: bound only shows that nothing waited (the old code waited 60 s for a dead logger, 600 s for no robots).
AT_ONCE_S = 5.0  # CPU seconds
WAITED_S = 30.0  # wall seconds


@pytest.fixture(autouse=True)
def signal_handlers():
    """`fly` in this process takes SIGINT and SIGTERM over: give them back to pytest."""
    handlers = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    yield
    for s, handler in handlers.items():
        signal.signal(s, handler)


def cpu_of_children() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def refused(tmp_path: Path, *args: str) -> tuple[int, str]:
    """`dream run ARGS` to its end: its exit code and its stderr. It must end at once, having started
    no process at all."""
    err = tmp_path / "stderr.txt"
    t0, cpu0 = time.monotonic(), cpu_of_children()
    with err.open("w") as stderr:
        proc = subprocess.Popen(
            DREAM + ["run", "--quiet", *args],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=stderr,
        )
    parent = psutil.Process(proc.pid)
    while proc.poll() is None:
        if children := parent.children(recursive=True):  # (in their own sessions: one by one)
            for p in [parent, *children]:
                with contextlib.suppress(psutil.Error):
                    p.kill()
            proc.wait()
            pytest.fail(f"dream run {' '.join(args)} started {len(children)} processes")
        time.sleep(0.02)
    wall, cpu = time.monotonic() - t0, cpu_of_children() - cpu0
    assert cpu < AT_ONCE_S and wall < WAITED_S, (cpu, wall, err.read_text())
    return proc.returncode, err.read_text()


def test_more_robots_than_fit_are_refused_at_once_saying_how_many_fit(tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    code, stderr = refused(tmp_path, "--robots", "1000", "--out", str(out))
    assert code == 2, stderr
    assert "Traceback" not in stderr and len(stderr.strip().splitlines()) == 1, stderr
    fit = int(re.search(r"only (\d+) of 1000 robots fit", stderr)[1])
    generate(fit, 0, FLEET)  # the world would start with these
    if f"memory holds {fit}" not in stderr:
        with pytest.raises(LayoutError):
            generate(fit + 1, 0, FLEET)
    assert not out.exists()


def test_more_agents_than_memory_holds_are_refused_unless_forced(tmp_path: Path, monkeypatch) -> None:
    code, stderr = refused(tmp_path, "--robots", "1000", "--arena", "100", "--out", str(tmp_path / "run.mcap"))
    assert code == 2 and "Traceback" not in stderr, stderr
    assert re.search(r"only \d+ of 1000 robots fit: memory holds \d+ .*--force", stderr), stderr
    monkeypatch.setattr(config, "AGENT_BYTES", dict.fromkeys(config.AGENT_BYTES, psutil.virtual_memory().total))
    assert no_room(FleetConfig.of(robots=3), force=False).startswith("only 0 of 3 robots fit: memory holds 0")
    assert no_room(FleetConfig.of(robots=3), force=True) is None  # --force skips only the memory check
    assert "layout" in no_room(FleetConfig.of(robots=1000), force=True)


@pytest.mark.parametrize(
    "args",
    [
        ("--robots", "0"),
        ("--robots", "-1"),
        ("--arena", "-5"),
        ("--arena", "1"),
        ("--max-sim-time", "0"),
        ("--seed", "-1"),
    ],
)
def test_what_cannot_work_is_refused_at_once(tmp_path: Path, args: tuple[str, ...]) -> None:
    code, stderr = refused(tmp_path, *args, "--out", str(tmp_path / "run.mcap"))
    assert code != 0, stderr
    assert "Traceback" not in stderr and stderr.strip().splitlines()[-1].startswith("dream run: "), stderr


@pytest.mark.parametrize("flag", ["--out", "--summary"])
@pytest.mark.parametrize("where", ["/proc/x.mcap", "a-file/x.mcap"])
def test_an_unwritable_output_is_refused_at_once(tmp_path: Path, flag: str, where: str) -> None:
    (tmp_path / "a-file").write_text("")
    path = where if where.startswith("/") else str(tmp_path / where)
    args = {"--out": str(tmp_path / "run.mcap"), flag: path}
    code, stderr = refused(tmp_path, *(a for kv in args.items() for a in kv))
    assert code == 2, stderr
    assert "Traceback" not in stderr and stderr.strip().splitlines() == [stderr.strip()] and path in stderr, stderr
    assert not (tmp_path / "run.mcap").exists()  # checking did not leave a file


def starting(tmp_path: Path, robots: int, monkeypatch, then) -> tuple[FleetConfig, list[str], list[Fleet]]:
    """A fleet whose start-up calls `then(fleet, role)` after starting each process."""
    cfg = FleetConfig.of(robots=robots, out=tmp_path / "run.mcap", endpoint=f"tcp/127.0.0.1:{free_port()}")
    started: list[str] = []
    fleets: list[Fleet] = []
    start = Fleet.start

    def start_then(self: Fleet, role: str) -> None:
        start(self, role)
        started.append(role)
        fleets[:] = [self]
        then(self, role)

    monkeypatch.setattr(Fleet, "start", start_then)
    return cfg, started, fleets


def test_start_up_ends_at_once_when_a_child_exits(tmp_path: Path, monkeypatch) -> None:
    def kill_world(fleet: Fleet, role: str) -> None:
        if role == "agent/1":
            fleet.procs["world"].kill()
            fleet.procs["world"].wait()

    cfg, started, fleets = starting(tmp_path, 6, monkeypatch, kill_world)
    with pytest.raises(StartupError, match="world exited with code -9"):
        fly(cfg, progress=False)
    assert started == ["logger", "world", "agent/0", "agent/1"]
    assert all(p.returncode is not None for p in fleets[0].procs.values())


def test_start_up_ends_at_once_at_ctrl_c(tmp_path: Path, monkeypatch) -> None:
    def ctrl_c(fleet: Fleet, role: str) -> None:
        if role == "agent/0":
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.1)  # for the handler to run

    cfg, started, fleets = starting(tmp_path, 4, monkeypatch, ctrl_c)
    with pytest.raises(KeyboardInterrupt):
        fly(cfg, progress=False)
    assert started == ["logger", "world", "agent/0"]
    assert all(p.returncode is not None for p in fleets[0].procs.values())


def test_a_logger_that_dies_ends_the_start_up_at_once(tmp_path: Path) -> None:
    cfg = FleetConfig.of(
        robots=1, out=tmp_path / "run.mcap", endpoint=f"tcp/127.0.0.1:{free_port()}", role_prefix={"logger": ["false"]}
    )
    t0 = time.monotonic()
    with pytest.raises(StartupError, match="logger exited with code 1"):
        fly(cfg, progress=False)
    assert time.monotonic() - t0 < 20


def test_ctrl_c_in_the_imports_is_one_line(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        DREAM + ["run", "--quiet", "--out", str(tmp_path / "run.mcap")],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode in (130, -signal.SIGINT) and "Traceback" not in stderr, stderr


def test_a_closed_pipe_is_no_traceback() -> None:
    proc = subprocess.Popen(
        DREAM + ["run", "--print-commands"],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc.stdout.close()  # before it prints
    stderr = proc.stderr.read()
    assert proc.wait(timeout=60) == 1 and "Traceback" not in stderr, stderr


def test_a_missing_file_is_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(
        DREAM + ["log", "info", str(tmp_path / "missing.mcap")], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert proc.returncode != 0 and "Traceback" not in proc.stderr and "missing.mcap" in proc.stderr, proc.stderr


def test_ctrl_c_in_a_mission_ends_it_in_order_and_the_summary_says_interrupted(tmp_path: Path) -> None:
    summary, err = tmp_path / "summary.json", tmp_path / "stderr.txt"
    with err.open("w") as stderr:
        proc = subprocess.Popen(
            DREAM + ["run", "--quiet", "--robots", "2", "--out", str(tmp_path / "run.mcap"), "--summary", str(summary)],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
        )
    deadline = time.monotonic() + 120
    while "mission seed" not in err.read_text() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.1)
    proc.send_signal(signal.SIGINT)
    stdout, _ = proc.communicate(timeout=120)
    assert proc.returncode == 1, err.read_text()[-3000:]
    assert "Traceback" not in err.read_text()
    assert "interrupted" in stdout.splitlines()[1] and json.loads(summary.read_text())["interrupted"] is True


#: A child's log line, as its logging starts one: wherever it appears, it must begin a line of its own.
CHILD_LINE = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} dream ")


def test_the_progress_shows_the_start_up_then_the_goals_and_says_why_the_mission_ended(tmp_path: Path) -> None:
    """Not --quiet, with a sim-time limit that ends the mission early: the agents' start-up first, then
    goals of the total with sim time (not a bar against 600 s), children's lines never glued onto the
    bar, and the end said: `time limit` (in the summary too)."""
    summary, err = tmp_path / "summary.json", tmp_path / "stderr.txt"
    with err.open("w") as stderr:
        proc = subprocess.run(
            DREAM
            + ["run", "--robots", "2", "--world", "ideal", "--max-sim-time", "5"]
            + ["--out", str(tmp_path / "run.mcap"), "--summary", str(summary)],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=stderr,
            text=True,
            timeout=240,
        )
    shown = err.read_text()
    assert proc.returncode == 1, shown[-3000:]  # the goals were not reached
    assert json.loads(summary.read_text())["ended"] == "time limit"
    assert proc.stdout.splitlines()[1].startswith("mission goals ended at its sim-time limit: ")
    parts = [p for p in re.split(r"[\r\n]", shown) if p.strip()]  # what each redraw or line wrote
    assert "starting 2 agents… 0/2 live" in parts[0] and any("starting 2 agents… 2/2 live" in p for p in parts)
    assert any(
        re.match(r"2 robots \|.*\| \d/2 goals, sim [\d.]+ of 5 s, [\d.]+x real time, \d/2 home", p) for p in parts
    )
    assert any(re.match(r"ended \(time limit\) at 5\.\d s sim", p) for p in parts)
    assert any(CHILD_LINE.match(p) for p in parts), "the children's lines are shown"
    glued = [p for p in parts if (m := CHILD_LINE.search(p)) and m.start() > 0]
    glued += [
        p for p in parts if p.startswith("2 robots ") and not re.fullmatch(r"2 robots \|.*\| \d/2 goals(, .* home)?", p)
    ]
    assert not glued, glued


# ---------------------------------------------------------------- what a user sees (#21)


def dream_cli(*args: str) -> subprocess.CompletedProcess:
    """`python -m dream.cli ARGS` to its end, as a user types it."""
    return subprocess.run(DREAM + list(args), cwd=ROOT, capture_output=True, text=True, timeout=120)


def one_line(proc: subprocess.CompletedProcess) -> str:
    """Its stderr, which must be one line and no traceback."""
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    return proc.stderr.strip()


def test_faults_run_help_lists_every_built_in_scenario() -> None:
    proc = dream_cli("faults", "run", "--help")
    names = sorted(p.stem for p in (ROOT / "dream" / "faults" / "scenarios").glob("*.toml"))
    assert proc.returncode == 0 and names, proc.stderr
    missing = [n for n in names if not re.search(rf"(?<![\w-]){re.escape(n)}(?![\w-])", proc.stdout)]
    assert not missing, proc.stdout


def undocumented(parser: argparse.ArgumentParser) -> list[str]:
    """Every option, positional and sub-command of `parser` (and of its sub-parsers) without help."""
    out = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            out += [f"{parser.prog} {c.dest}" for c in action._choices_actions if not c.help]
            for sub in action.choices.values():
                out += undocumented(sub)
        elif not isinstance(action, argparse._HelpAction) and not action.help:
            out.append(f"{parser.prog} {'/'.join(action.option_strings) or action.dest}")
    return out


#: Commands whose modules are being edited elsewhere, as name -> module file: their options lack help
#: today (strict xfail). None at present.
HELP_PENDING: dict[str, str] = {}


@pytest.mark.parametrize(
    "name, module, text",
    [
        pytest.param(
            *e,
            id=e[0],
            marks=[pytest.mark.xfail(strict=True, reason=f"{HELP_PENDING[e[0]]}: options without help")]
            if e[0] in HELP_PENDING
            else [],
        )
        for e in cli.entries()
    ],
)
def test_every_option_of_every_command_has_help(name: str, module: str, text: str) -> None:
    parser, _ = cli.parser_for(name, module, text)
    assert not undocumented(parser)


@pytest.mark.parametrize("name", [n for n, _, _ in cli.entries() if n.startswith("bench ")])
def test_a_bench_writes_docs_only_when_asked(name: str) -> None:
    parser, _ = cli.parser_for(*next(e for e in cli.entries() if e[0] == name))
    quiet = parser.parse_args([])
    assert quiet.out is None and getattr(quiet, "plot", None) is None  # no section, no figure under docs/
    assert parser.parse_args(["--write-docs"]).out == report.DEFAULT
    assert parser.parse_args(["--write-docs", "x.md"]).out == parser.parse_args(["--out", "x.md"]).out == Path("x.md")


def small_mcap(path: Path, messages: int = 400) -> Path:
    """A complete MCAP file written by the logger's own writer, in small chunks."""
    log = McapLog(path, chunk_bytes=1024)
    for k in range(messages):
        log.write(Record("dream/test/clock", encode(ClockTick(sender="world", seq=k, tick=k)), k, k))
    log.close()
    return path


@pytest.mark.parametrize("case", ["missing", "folder", "truncated", "not-mcap", "empty"])
def test_log_info_on_a_bad_file_is_one_line(tmp_path: Path, case: str) -> None:
    path = tmp_path / "run.mcap"
    if case == "folder":
        path.mkdir()
    elif case == "truncated":  # a killed logger's file: no footer, a torn last chunk
        data = small_mcap(tmp_path / "whole.mcap").read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif case == "not-mcap":
        path.write_text("hello\n")
    elif case == "empty":
        path.write_bytes(b"")
    proc = dream_cli("log", "info", str(path))
    line = one_line(proc)
    assert proc.returncode != 0 and str(path) in line, line
    if case == "truncated":
        assert "incomplete" in line and f"dream log recover {path} " in line, line
        fixed = line.split(f"dream log recover {path} ")[1].split("`")[0]
        assert dream_cli("log", "recover", str(path), fixed).returncode == 0  # the command it suggests works
        assert dream_cli("log", "info", fixed).returncode == 0


def test_log_info_into_a_closed_pipe_is_no_traceback(tmp_path: Path) -> None:
    """`dream log info X.mcap | head -1`: the reader goes before the table is written. Buffered, as in
    a user's shell: the table then meets the closed pipe when stdout is flushed."""
    proc = subprocess.Popen(
        DREAM + ["log", "info", str(small_mcap(tmp_path / "run.mcap"))],
        cwd=ROOT,
        env={k: v for k, v in os.environ.items() if k != "PYTHONUNBUFFERED"},
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    proc.stdout.close()
    stderr = proc.stderr.read()
    assert proc.wait(timeout=60) in (0, 1) and not stderr.strip(), stderr


def test_log_recover_refuses_to_write_over_the_file_it_reads(tmp_path: Path) -> None:
    path = small_mcap(tmp_path / "run.mcap")
    data = path.read_bytes()
    proc = dream_cli("log", "recover", str(path), os.path.relpath(path, ROOT))  # the same file, spelt otherwise
    one_line(proc)
    assert proc.returncode != 0 and path.read_bytes() == data
