"""Planar kinematics of the OpenManipulator-X, read from the project's URDF.

The URDF is the one home of the arm's dimensions: this module parses the joint origins from it,
so the scripted experts' inverse kinematics and PyBullet always agree. Angles follow PyBullet's
right-hand rule about +y: a positive joint2/3/4 angle tips the arm forward and down.
Coordinates are (X, Z) in the arm's plane relative to the robot base (the URDF's ``link1``).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

URDF_PATH = Path(__file__).parent / "assets" / "open_manipulator_x.urdf"

#: The arm's four revolute joints, in kinematic order.
ARM_JOINTS: tuple[str, ...] = ("joint1", "joint2", "joint3", "joint4")
#: The grasp tasks' pinch point between the finger pads, in link5's frame (m): 15 mm short of the
#: fingertips (the tool point, 0.126 m beyond joint4). Not part of the URDF: the grasp tasks add
#: it as a frame of their own (:func:`bc2rl.envs.robot.grasp_urdf`).
PINCH_POINT: tuple[float, float, float] = (0.111, 0.0, 0.0)


@dataclass(frozen=True)
class ArmGeometry:
    """Joint origins (parent frame, metres) and limits of the arm, as the URDF states them."""

    origins: dict[str, tuple[float, float, float]]
    lower: np.ndarray  # (4,) joint lower limits, rad
    upper: np.ndarray  # (4,) joint upper limits, rad
    max_velocity: np.ndarray  # (4,) rad/s
    max_effort: np.ndarray  # (4,) N·m

    @property
    def shoulder(self) -> np.ndarray:
        """(X, Z) of the joint2 axis relative to the base, with joint1 at 0."""
        o1, o2 = self.origins["joint1"], self.origins["joint2"]
        return np.array([o1[0] + o2[0], o1[2] + o2[2]])

    @property
    def upper_arm(self) -> np.ndarray:
        """(X, Z) from joint2 to joint3 in link3's frame."""
        o = self.origins["joint3"]
        return np.array([o[0], o[2]])

    @property
    def forearm(self) -> np.ndarray:
        """(X, Z) from joint3 to joint4 in link4's frame."""
        o = self.origins["joint4"]
        return np.array([o[0], o[2]])

    @property
    def hand(self) -> np.ndarray:
        """(X, Z) from joint4 to the tool point in link5's frame."""
        o = self.origins["end_effector_joint"]
        return np.array([o[0], o[2]])

    @property
    def pinch(self) -> np.ndarray:
        """(X, Z) from joint4 to the pinch point between the finger pads (:data:`PINCH_POINT`), in link5's frame."""
        return np.array([PINCH_POINT[0], PINCH_POINT[2]])


@lru_cache(maxsize=1)
def arm_geometry(urdf_path: Path = URDF_PATH) -> ArmGeometry:
    """Parse joint origins and limits from the URDF (cached)."""
    root = ET.parse(urdf_path).getroot()
    origins: dict[str, tuple[float, float, float]] = {}
    limits: dict[str, tuple[float, float, float, float]] = {}
    for joint in root.iter("joint"):
        name = joint.get("name")
        xyz = joint.find("origin").get("xyz", "0 0 0").split()
        origins[name] = tuple(float(v) for v in xyz)
        limit = joint.find("limit")
        if limit is not None:
            limits[name] = tuple(
                float(limit.get(k)) for k in ("lower", "upper", "velocity", "effort")
            )
    lower, upper, vel, effort = (np.array([limits[j][k] for j in ARM_JOINTS]) for k in range(4))
    return ArmGeometry(origins, lower, upper, vel, effort)


def _rot(theta: float, v: np.ndarray) -> np.ndarray:
    """Rotate a planar (X, Z) vector by ``theta`` about +y (PyBullet's convention)."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([c * v[0] + s * v[1], -s * v[0] + c * v[1]])


def planar_points(q234: np.ndarray, geometry: ArmGeometry | None = None, hand: np.ndarray | None = None) -> np.ndarray:
    """(X, Z) of joint2, joint3, joint4 and the tool point for joint angles (q2, q3, q4).

    ``hand``: the point of link5 to place last, (X, Z) from joint4 (default the tool point;
    :attr:`ArmGeometry.pinch` for the pinch point).
    """
    g = geometry or arm_geometry()
    q2, q3, q4 = (float(v) for v in q234)
    p2 = g.shoulder
    p3 = p2 + _rot(q2, g.upper_arm)
    p4 = p3 + _rot(q2 + q3, g.forearm)
    tool = p4 + _rot(q2 + q3 + q4, g.hand if hand is None else hand)
    return np.stack([p2, p3, p4, tool])


def tool_position(q: np.ndarray, geometry: ArmGeometry | None = None, hand: np.ndarray | None = None) -> np.ndarray:
    """World (x, y, z) of the tool point (or link5's point ``hand``, as in :func:`planar_points`)
    for the four arm joint angles (q1..q4)."""
    g = geometry or arm_geometry()
    radial, z = planar_points(np.asarray(q)[1:4], g, hand)[-1]
    o1 = g.origins["joint1"]
    r = radial - o1[0]  # distance from the joint1 axis
    return np.array([o1[0] + r * math.cos(q[0]), r * math.sin(q[0]), z])


def planar_ik(
    target_xz: np.ndarray, q4: float, q_near: tuple[float, float], geometry: ArmGeometry | None = None,
    hand: np.ndarray | None = None,
) -> tuple[float, float] | None:
    """(q2, q3) that put the tool point (or link5's point ``hand``) at ``target_xz`` with joint4 held at ``q4``.

    Of the two elbow solutions, returns the one closest to ``q_near``; None if out of reach.
    """
    g = geometry or arm_geometry()
    hand = g.hand if hand is None else np.asarray(hand, dtype=float)
    a = g.upper_arm  # joint2 -> joint3 in link3
    b = g.forearm + _rot(q4, hand)  # joint3 -> tool in link4 (rigid while q4 is held)
    la, lb = float(np.hypot(*a)), float(np.hypot(*b))
    d = np.asarray(target_xz, dtype=float) - g.shoulder
    dist = float(np.hypot(*d))
    cos_elbow = (dist**2 - la**2 - lb**2) / (2 * la * lb)
    if abs(cos_elbow) > 1.0:
        return None
    ang = lambda v: math.atan2(v[0], v[1])  # noqa: E731 - angle from +Z toward +X; _rot adds to it
    best = None
    for sign in (1.0, -1.0):
        # |a + R(q3) b| = |d|: the angle between a and R(q3) b is +-acos(cos_elbow)
        q3 = sign * math.acos(cos_elbow) - ang(b) + ang(a)
        q2 = ang(d) - ang(a + _rot(q3, b))
        sol = (math.remainder(q2, 2 * math.pi), math.remainder(q3, 2 * math.pi))
        err = float(np.hypot(*(planar_points(np.array([sol[0], sol[1], q4]), g, hand)[-1] - target_xz)))
        if err > 1e-6:
            continue
        cost = abs(sol[0] - q_near[0]) + abs(sol[1] - q_near[1])
        if best is None or cost < best[0]:
            best = (cost, sol)
    return None if best is None else best[1]
