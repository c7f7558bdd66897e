"""What `dream world` is started with, apart from the process (no PyBullet here): `dream run` reads
and writes these options without loading the simulator."""

from __future__ import annotations

from dataclasses import dataclass

from base.options import ProcessOptions, bounded, option
from protocol.messages import CLOCKS, MISSIONS
from world.scenario import DOCKS, FLEET
from world.sensors import WORLD_MODELS


@dataclass
class WorldConfig(ProcessOptions):
    """What `dream world` is started with (`dream run` writes it for its world: `dream.config`)."""

    robots: int = option(3, "number of robots (one agent process each)", type=bounded(int, 1))
    seed: int = option(0, "layout seed: obstacles, starts, goals", type=bounded(int, 0))
    obstacles: int = option(FLEET.obstacles, "number of random obstacles", type=bounded(int, 0))
    arena: float = option(10.0, "side of the square arena (m)", type=bounded(float, 0, strict=True))
    docks: str = option("start", "home docks at the robots' starts, or placed apart by seed", choices=DOCKS)
    mission: str = option(
        "goals",
        "goals: reach the layout's goals; explore: map the arena, goals from the shared map's frontiers, until none "
        "is left or the batteries call the robots home",
        choices=MISSIONS,
    )
    world_model: str = option(
        "realistic",
        "realistic: a noisy lidar (SICK LMS200 figures), wheel odometry that drifts, the P3-DX's acceleration "
        "limits; ideal: an exact lidar, the true pose as odometry, a commanded velocity reached in one tick",
        choices=WORLD_MODELS,
        flag="--world",
    )
    clock: str = option(
        "lockstep",
        "lockstep: as fast as the agents answer, reproducible; realtime: 10 Hz wall clock",
        choices=CLOCKS,
    )
    radio_range: float = option(
        0.0,
        "how far the robots' radios reach (m): a robot hears only robots within it (one hop, or --radio-mesh); 0: every robot "
        "hears every robot",
        type=bounded(float, 0),
    )
    radio_mesh: bool = option(
        False,
        "with --radio-range: the radios forward packets hop by hop (a mesh network), so a robot hears every robot "
        "its links reach through others",
    )
    lockstep_timeout: float = option(
        0.5, "seconds of wall time to wait for an agent's answer before ticking without it"
    )
    startup_timeout: float = option(60.0, "seconds to wait for every agent before the first tick")
    expect_logger: bool = option(False, "hold the first tick until the logger is up")
    disable: list[str] = option(
        [],
        "for a fault scenario's negative control only: believe a command's robot field, not the key it came on "
        "(identity); apply a late answer to a lockstep tick instead of a stop (freshness)",
        choices=("identity", "freshness"),
    )
