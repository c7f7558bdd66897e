"""A picture of a mission's arena as a camera above it would see it: PyBullet's CPU renderer.

A scene of its own, with colours (the simulation's bodies have collision shapes only): the floor, the
walls and obstacles, the goals (green once reached, else amber) and the docks as flat markers, and
each robot's box at its pose in the colour `dream log plot-map` gives it. Pure PyBullet; no Zenoh.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pybullet as pb

from base.platform import ROBOT_HEIGHT, ROBOT_LENGTH, ROBOT_WIDTH, WALL_THICKNESS
from protocol.messages import MissionSpec
from world.core import OBSTACLE_HEIGHT

#: matplotlib's tab10, as `dream log plot-map` colours the robots
ROBOT_RGB = (
    (31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
    (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207),
)  # fmt: skip
FLOOR, WALL, OBSTACLE = (0.93, 0.93, 0.9, 1), (0.45, 0.45, 0.5, 1), (0.62, 0.5, 0.38, 1)
REACHED, OPEN, DOCK = (0.2, 0.75, 0.3, 1), (0.95, 0.7, 0.1, 1), (0.55, 0.6, 0.7, 1)
MARKER = 0.01  # m: goals and docks lie this thick on the floor


def render(
    spec: MissionSpec,
    poses: Sequence[tuple[float, float, float]],
    reached: Sequence[int] = (),
    size: tuple[int, int] = (960, 720),
) -> np.ndarray:
    """An RGB image (height, width, 3) of `spec`'s arena with robot k at `poses[k]` (x, y, yaw), the
    goals in `reached` shown reached, seen from above its south edge."""
    client = pb.connect(pb.DIRECT)
    try:

        def body(shape: int, visual: int, x: float, y: float, z: float, yaw: float = 0.0) -> None:
            pb.createMultiBody(
                baseMass=0.0,
                baseCollisionShapeIndex=shape,
                baseVisualShapeIndex=visual,
                basePosition=[x, y, z],
                baseOrientation=pb.getQuaternionFromEuler([0, 0, yaw]),
                physicsClientId=client,
            )

        def box(half: Sequence[float], rgba: Sequence[float], x: float, y: float, z: float, yaw: float = 0.0) -> None:
            visual = pb.createVisualShape(pb.GEOM_BOX, halfExtents=half, rgbaColor=rgba, physicsClientId=client)
            body(-1, visual, x, y, z, yaw)

        def disc(radius: float, rgba: Sequence[float], x: float, y: float) -> None:
            visual = pb.createVisualShape(
                pb.GEOM_CYLINDER, radius=radius, length=MARKER, rgbaColor=rgba, physicsClientId=client
            )
            body(-1, visual, x, y, MARKER / 2)

        h, t = spec.arena / 2, WALL_THICKNESS
        box((h + t, h + t, MARKER / 2), FLOOR, 0.0, 0.0, -MARKER / 2)
        for x, y, yaw in (
            (0, h + t / 2, 0),
            (0, -h - t / 2, 0),
            (h + t / 2, 0, math.pi / 2),
            (-h - t / 2, 0, math.pi / 2),
        ):
            box((h + t, t / 2, OBSTACLE_HEIGHT / 2), WALL, x, y, OBSTACLE_HEIGHT / 2, yaw)
        for ob in spec.obstacles:
            if ob.shape == "cylinder":
                visual = pb.createVisualShape(
                    pb.GEOM_CYLINDER,
                    radius=ob.size_x / 2,
                    length=OBSTACLE_HEIGHT,
                    rgbaColor=OBSTACLE,
                    physicsClientId=client,
                )
                body(-1, visual, ob.x, ob.y, OBSTACLE_HEIGHT / 2)
            else:
                box(
                    (ob.size_x / 2, ob.size_y / 2, OBSTACLE_HEIGHT / 2),
                    OBSTACLE,
                    ob.x,
                    ob.y,
                    OBSTACLE_HEIGHT / 2,
                    ob.yaw,
                )
        for g, goal in enumerate(spec.goals):
            disc(spec.goal_radius, REACHED if g in reached else OPEN, goal.x, goal.y)
        for home in spec.homes:
            box((0.25, 0.25, MARKER / 2), DOCK, home.x, home.y, MARKER / 2, home.yaw)
        for k, (x, y, yaw) in enumerate(poses):
            rgba = (*(c / 255 for c in ROBOT_RGB[k % len(ROBOT_RGB)]), 1.0)
            box((ROBOT_LENGTH / 2, ROBOT_WIDTH / 2, ROBOT_HEIGHT / 2), rgba, x, y, ROBOT_HEIGHT / 2 + MARKER, yaw)
        width, height = size
        view = pb.computeViewMatrix(
            cameraEyePosition=[0.0, -0.8 * spec.arena, 0.95 * spec.arena],
            cameraTargetPosition=[0.0, -0.05 * spec.arena, 0.0],
            cameraUpVector=[0.0, 0.0, 1.0],
            physicsClientId=client,
        )
        projection = pb.computeProjectionMatrixFOV(
            fov=50, aspect=width / height, nearVal=0.1, farVal=10 * spec.arena, physicsClientId=client
        )
        _, _, rgba, _, _ = pb.getCameraImage(
            width, height, view, projection, renderer=pb.ER_TINY_RENDERER, physicsClientId=client
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]
    finally:
        pb.disconnect(physicsClientId=client)
