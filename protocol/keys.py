"""The key-expression layout of one run: everything lives under `dream/<run>/`.

Data keys carry messages and are logged; liveliness keys (`alive/...`) are tokens that vanish when
their process dies, so that every peer sees a crash; `ctl/...` keys are queryables for tools.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

_RUN_ID = re.compile(r"^[A-Za-z0-9_\-]{1,64}$")
_INDEX = re.compile(r"0|[1-9][0-9]{0,4}")  # a robot or process index as keys spell it: no sign, no padding
ROLES = ("world", "agent", "logger", "rogue")


def parse_index(text: str) -> int | None:
    """The index a key part spells (`robot/<k>/...`), or None if it spells none."""
    return int(text) if _INDEX.fullmatch(text) else None


@dataclass(frozen=True)
class Keys:
    run: str = "default"

    def __post_init__(self) -> None:
        if not _RUN_ID.match(self.run):
            raise ValueError(f"run id {self.run!r}: use 1-64 letters, digits, '-' or '_'")

    @property
    def prefix(self) -> str:
        return f"dream/{self.run}"

    @property
    def all(self) -> str:
        """Every data key of the run: what the logger records."""
        return f"{self.prefix}/**"

    def robot(self, k: int, topic: str) -> str:
        return f"{self.prefix}/robot/{k}/{topic}"

    def scan(self, k: int) -> str:
        return self.robot(k, "scan")

    def odom(self, k: int) -> str:
        return self.robot(k, "odom")

    def pose(self, k: int) -> str:
        """Robot k's own estimate of its pose (`PoseEstimate`)."""
        return self.robot(k, "pose")

    def cmd_vel(self, k: int) -> str:
        return self.robot(k, "cmd_vel")

    def battery(self, k: int) -> str:
        return self.robot(k, "battery")

    def task(self, k: int) -> str:
        return self.robot(k, "task")

    def status(self, k: int) -> str:
        return self.robot(k, "status")

    def map(self, k: int) -> str:
        return self.robot(k, "map")

    def robots(self, topic: str) -> str:
        """One topic of every robot, for a subscriber."""
        return f"{self.prefix}/robot/*/{topic}"

    @property
    def clock(self) -> str:
        return f"{self.prefix}/world/clock"

    @property
    def mission(self) -> str:
        return f"{self.prefix}/world/mission"

    @property
    def truth(self) -> str:
        """The world's account of each tick (`WorldTruth`): what a run is judged by."""
        return f"{self.prefix}/world/truth"

    @property
    def beacon(self) -> str:
        """The goals' beacons (`GoalBeacon`): which robot came within reach of which goal."""
        return f"{self.prefix}/world/beacon"

    @property
    def radio(self) -> str:
        """Which robots' radios reach each other (`RadioLinks`), from the world."""
        return f"{self.prefix}/world/radio"

    def report(self, role: str, k: int = 0) -> str:
        return f"{self.prefix}/report/{role}/{k}"

    @property
    def reports(self) -> str:
        return f"{self.prefix}/report/**"

    def alloc(self, topic: str) -> str:
        return f"{self.prefix}/alloc/{topic}"

    def alive(self, role: str, k: int = 0) -> str:
        return f"{self.prefix}/alive/{role}/{k}"

    def alive_all(self, role: str = "*") -> str:
        return f"{self.prefix}/alive/{role}/*"

    def ctl(self, name: str) -> str:
        return f"{self.prefix}/ctl/{name}"

    @staticmethod
    def parse_alive(key: str) -> tuple[str, int]:
        """(role, index) from a liveliness key; `ValueError` for a token of any other shape."""
        *_, role, k = key.split("/")
        index = parse_index(k)
        if index is None:
            raise ValueError(f"liveliness token {key[:120]!r}: its last part is not a process index")
        return role, index
