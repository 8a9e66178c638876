"""Scripted experts: stand-ins for a human operator, acting in the env's own action space.

Both experts plan in joint space with the arm's planar inverse kinematics
(:func:`bc2rl.envs.kinematics.planar_ik`) and issue one joint increment per step, as a person on
the keyboard does: the joint furthest from its planned angle moves first.

- Reach: plan the joint angles that put the tool point on the goal; step toward them.
- Push (contact and push): aim the tool point a little past the handle's axis, ahead of the
  handle's current angle, so the closed gripper stays in contact and turns the valve.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from bc2rl.envs.actions import from_increments
from bc2rl.envs.kinematics import planar_ik, planar_points
from bc2rl.envs.tasks import grip_point

#: Push strategy: distance along the handle at which the tool pushes (m), how far past the
#: handle's axis the aim point lies (m), and how far ahead of the handle's angle it aims (rad).
PUSH_RADIUS = 0.032
PUSH_DEPTH = 0.004
PUSH_LEAD = math.radians(8.0)
#: Reach strategy: line up this far short of the goal (m) until level with it within a tolerance (m).
REACH_STANDOFF = 0.025
REACH_ALIGN_TOLERANCE = 0.006


class ScriptedExpert:
    """Base class: turns a planned joint configuration into the next single-joint action."""

    def __init__(self, env: gym.Env, epsilon: float = 0.0, seed: int | None = None) -> None:
        self.env = env.unwrapped
        self.epsilon = epsilon
        self.rng = np.random.default_rng(seed)

    def plan(self) -> np.ndarray | None:
        """Target angles for joint1..joint4, or None when no plan exists (target out of reach)."""
        raise NotImplementedError

    def target_xz(self) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, obs: np.ndarray | None = None, info: dict | None = None):
        """The next action (the arguments are accepted for a policy-like signature and unused)."""
        env = self.env
        n = len(env.active_idx)
        if self.epsilon and self.rng.random() < self.epsilon:
            return env.action_space.sample() if env.continuous else int(self.rng.integers(2 * n))
        current = env.robot.targets
        plan = self.plan()
        if plan is None:  # unreachable target: move the joint that most reduces the tool's error
            plan = current.copy()
        diff = (plan - current)[env.active_idx]
        i = int(np.argmax(np.abs(diff)))
        if abs(diff[i]) < 0.5 * env.delta:  # on the grid point nearest the plan: take the best single step
            i, sign = self._best_step(current)
        else:
            sign = math.copysign(1.0, diff[i])
        inc = np.zeros(n)
        inc[i] = sign * env.delta  # one joint per step, as on the keyboard, in either action space
        return from_increments(inc, env.continuous, env.delta)

    def _best_step(self, current: np.ndarray) -> tuple[int, float]:
        """The single increment whose predicted tool point lies nearest the target."""
        env, goal = self.env, self.target_xz()
        best = (math.inf, 0, 1.0)
        for i, k in enumerate(env.active_idx):
            for sign in (1.0, -1.0):
                q = current.copy()
                q[k] += sign * env.delta
                d = float(np.hypot(*(planar_points(q[1:4])[-1] - goal)))
                best = min(best, (d, i, sign))
        return best[1], best[2]

    def _ik_plan(self, target_xz: np.ndarray) -> np.ndarray | None:
        current = self.env.robot.targets
        sol = planar_ik(target_xz, current[3], (current[1], current[2]))
        if sol is None:
            return None
        plan = current.copy()
        plan[0] = 0.0  # keep the arm in the valve's plane
        plan[1], plan[2] = sol
        return plan


class ReachExpert(ScriptedExpert):
    """Planar IK to the grip point: first line up at its height, short of it, then move in."""

    _lined_up_in: object = None  # the episode (its configuration) in which the tool has lined up

    def target_xz(self) -> np.ndarray:
        goal = self.env.task.goal[[0, 2]]
        tool = self.env.robot.tool_position()[[0, 2]]
        if self._lined_up_in is not self.env.configuration:
            level = abs(tool[1] - goal[1]) <= REACH_ALIGN_TOLERANCE or tool[0] >= goal[0] - 0.5 * REACH_STANDOFF
            if not level:
                return goal - np.array([REACH_STANDOFF, 0.0])
            self._lined_up_in = self.env.configuration  # once lined up, stay on the approach
        return goal

    def plan(self) -> np.ndarray | None:
        return self._ik_plan(self.target_xz())


class PushExpert(ScriptedExpert):
    """Contact and push: keep the tool against the handle's robot-side face and drive it onward."""

    def target_xz(self) -> np.ndarray:
        env = self.env
        theta = env.valve.angle() + PUSH_LEAD
        normal = np.array([-math.cos(theta), math.sin(theta)])  # from the handle toward the robot side
        return grip_point(env.valve_centre, theta, PUSH_RADIUS) - PUSH_DEPTH * normal

    def plan(self) -> np.ndarray | None:
        return self._ik_plan(self.target_xz())


def make_expert(env: gym.Env, epsilon: float = 0.0, seed: int | None = None) -> ScriptedExpert:
    """The scripted expert for ``env``'s task."""
    cls = ReachExpert if env.unwrapped.kind == "reach" else PushExpert
    return cls(env, epsilon=epsilon, seed=seed)
