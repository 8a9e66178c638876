"""The arm, the valve and the goal seen from the side (the X–Z plane), drawn in the terminal.

Braille characters give each terminal cell 2 × 4 dots, so the drawing is four times finer than
the text grid, and it works over SSH and in tmux. The geometry comes from the env's own models:
the links from :func:`bc2rl.envs.kinematics.planar_points` at the measured joint angles, the
valve from its centre, handle angle and the env's ``valve_shape``, the goal from the
task. Markers overwrite the dots of their cell: ``o`` the tool point (the pinch point on the grasp
tasks), ``x`` the goal point (reach-valve's grip point, the handle's grip point on the grasp
tasks), ``+`` the end of the handle at the goal angle (the tasks that turn the valve).
"""

from __future__ import annotations

import math

import numpy as np
from rich.text import Text

from bc2rl.envs.kinematics import arm_geometry, planar_points
from bc2rl.envs.tasks import grip_point

#: Dot bits of a braille character, by (column 0..1, row 0..3) inside the cell.
_BRAILLE = {(0, 0): 0x01, (0, 1): 0x02, (0, 2): 0x04, (1, 0): 0x08, (1, 1): 0x10, (1, 2): 0x20,
            (0, 3): 0x40, (1, 3): 0x80}
#: Colour of each layer, in drawing order (a later layer's colour wins in a shared cell).
STYLES = {"plate": "grey50", "valve": "yellow", "goal": "red", "arm": "white", "tool": "bold cyan"}
#: What the markers mean, for the panel.
LEGEND = "o tool · x grip point · + handle at the goal"


class SideView:
    """A ``width`` × ``height`` character canvas over the arm's plane (x and z in metres, world frame)."""

    def __init__(self, width: int = 48, height: int = 16, x_range: tuple[float, float] = (-0.05, 0.35),
                 z_range: tuple[float, float] = (-0.005, 0.26)) -> None:
        self.width, self.height = width, height
        self.x0, self.z1 = x_range[0], z_range[1]
        # one scale for both axes (a braille dot is about square in a terminal cell)
        self.scale = max((x_range[1] - x_range[0]) / (2 * width), (z_range[1] - z_range[0]) / (4 * height))
        self._clear()

    def _clear(self) -> None:
        self.dots = np.zeros((self.height, self.width), dtype=np.int32)
        self.colour: list[list[str | None]] = [[None] * self.width for _ in range(self.height)]
        self.marks: dict[tuple[int, int], tuple[str, str]] = {}

    def dot(self, x: float, z: float) -> tuple[int, int]:
        """The dot (column, row) of a point; rows count down from the top."""
        return int(math.floor((x - self.x0) / self.scale)), int(math.floor((self.z1 - z) / self.scale))

    def cell(self, x: float, z: float) -> tuple[int, int]:
        """The character cell (row, column) holding a point."""
        c, r = self.dot(x, z)
        return r // 4, c // 2

    def _plot(self, c: int, r: int, layer: str) -> None:
        row, col = r // 4, c // 2
        if 0 <= row < self.height and 0 <= col < self.width:
            self.dots[row, col] |= _BRAILLE[(c % 2, r % 4)]
            self.colour[row][col] = STYLES[layer]

    def line(self, a, b, layer: str) -> None:
        """A straight segment between two (x, z) points."""
        (c0, r0), (c1, r1) = self.dot(*a), self.dot(*b)
        n = max(abs(c1 - c0), abs(r1 - r0), 1)
        for t in np.linspace(0.0, 1.0, n + 1):
            self._plot(int(round(c0 + t * (c1 - c0))), int(round(r0 + t * (r1 - r0))), layer)

    def circle(self, centre, radius: float, layer: str) -> None:
        n = max(8, int(2 * math.pi * radius / self.scale) + 1)
        for a in np.linspace(0.0, 2 * math.pi, n, endpoint=False):
            c, r = self.dot(centre[0] + radius * math.cos(a), centre[1] + radius * math.sin(a))
            self._plot(c, r, layer)

    def mark(self, point, char: str, layer: str) -> None:
        row, col = self.cell(*point)
        if 0 <= row < self.height and 0 <= col < self.width:
            self.marks[(row, col)] = (char, STYLES[layer])

    def draw(self, env) -> "SideView":
        """Draw ``env``'s arm, valve and goal as they are now."""
        u = env.unwrapped
        self._clear()
        self.line((self.x0, 0.0), (self.x0 + 2 * self.width * self.scale, 0.0), "plate")
        shape, angle = u.valve_shape, u.world.valve_angle()
        self.circle(u.valve_centre, shape.axle_radius, "valve")
        tip = grip_point(u.valve_centre, angle, shape.stem_length)
        self.line(u.valve_centre, tip, "valve")
        q = u.world.joint_positions()
        points = planar_points(q[1:4])
        base = np.array([arm_geometry().origins["joint1"][0], 0.0])
        for a, b in zip([base, *points[:-1]], points):
            self.line(a, b, "arm")
        if u.turn_task is not None:
            self.mark(grip_point(u.valve_centre, u.turn_task.goal_handle_angle(), shape.stem_length), "+", "goal")
        if u.kind == "reach":
            self.mark(u.task.goal[[0, 2]], "x", "goal")
        elif u.grasps:
            self.mark(grip_point(u.valve_centre, angle, u.grip_radius), "x", "goal")
        tool = u.world.pinch_position() if u.grasps else u.world.tool_position()
        self.mark(tool[[0, 2]], "o", "tool")
        return self

    def lines(self) -> list[str]:
        """The canvas as plain text, one string per row."""
        out = []
        for row in range(self.height):
            chars = [self.marks.get((row, col), (chr(0x2800 + int(self.dots[row, col])) if self.dots[row, col] else " ",))[0]
                     for col in range(self.width)]
            out.append("".join(chars))
        return out

    def text(self) -> Text:
        """The canvas as a rich Text, each layer in its colour."""
        text = Text()
        for row, line in enumerate(self.lines()):
            for col, ch in enumerate(line):
                mark = self.marks.get((row, col))
                text.append(ch, style=mark[1] if mark else (self.colour[row][col] or ""))
            if row < self.height - 1:
                text.append("\n")
        return text
