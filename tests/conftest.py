"""Shared helpers: fleet processes on loopback with fixed endpoints and scouting off."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from base.runtime import free_port
from protocol.session import ZenohOptions

ROOT = Path(__file__).resolve().parents[1]
DREAM = [sys.executable, "-m", "dream.cli"]


def dream_run(tmp_path: Path, *args: str, timeout: float = 240) -> dict:
    """Run `dream run` as a user would and return its summary."""
    summary = tmp_path / "summary.json"
    proc = subprocess.run(
        DREAM + ["run", "--quiet", "--out", str(tmp_path / "run.mcap"), "--summary", str(summary), *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    assert summary.exists(), proc.stderr[-3000:]
    return json.loads(summary.read_text())


def spawn(*args: str) -> subprocess.Popen:
    return subprocess.Popen(
        DREAM + list(args), cwd=ROOT, stdin=subprocess.DEVNULL, env={**os.environ, "DREAM_LOG": "WARNING"}
    )


@pytest.fixture
def endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def hub(endpoint: str) -> ZenohOptions:
    """Options for a test's own session, which listens where the processes connect."""
    return ZenohOptions(listen=[endpoint])
