"""Scripted experts: stand-ins for a human operator, acting in the env's own action space.

Both experts plan in joint space with the arm's planar inverse kinematics
(:func:`bc2rl.envs.kinematics.planar_ik`) and issue one joint increment per step, as a person on
the keyboard does: the joint furthest from its planned angle moves first.

- Reach: plan the joint angles that put the tool point on the goal, lining up short of the
  handle first so that the fingers come in clear of it; step toward them.
- Push (contact and push): aim the tool point a little past the handle's axis, ahead of the
  handle's current angle, so the closed gripper stays in contact and turns the valve.
- Turn (grip and turn): turn the pinch point round the axle by a fixed lead each step, as if the
  hand were fixed to the handle; the gripped handle follows, pivoting between the pads as the
  hand's angle changes.
- Reach-turn: bring the open gripper's pinch point to the grip point (lined up at its height
  first), close, and once the fingers press on the handle, turn as above; a grasp that closes on
  nothing reopens.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np

from bc2rl.envs.actions import GRIPPER_CLOSE_COMMAND, GRIPPER_OPEN_COMMAND, command_size
from bc2rl.envs.kinematics import arm_geometry, planar_ik, planar_points
from bc2rl.envs.robot import GRIPPER_CLOSED, finger_half_height, valve_shape
from bc2rl.envs.tasks import grip_point

#: Push strategy: distance along the handle at which the tool pushes (m), how far past the
#: handle's axis the aim point lies (m), and how far ahead of the handle's angle it aims (rad).
PUSH_RADIUS = 0.032
PUSH_DEPTH = 0.004
PUSH_LEAD = math.radians(8.0)
#: Reach strategy: line up this far short of the goal (m) until level with it within a tolerance (m).
REACH_STANDOFF = 0.025
REACH_ALIGN_TOLERANCE = 0.006
#: Stopped by the handle, aim at its surface when that lies within this share of the goal tolerance.
REACH_SURFACE_MAX = 0.85
#: Turn strategy: how far round the axle the pinch point aims each step (rad). Smaller leads lose
#: more grips (6 degrees: 88.5 % of turn-valve's random episodes; benchmarks/grasp_physics.py).
TURN_LEAD = math.radians(12.0)
#: Reach-turn: line up this far short of the grip point (m), level with it within a tolerance (m),
#: and close the gripper once the grip point lies between the pads: this near the pinch point along
#: the hand (m; further toward the fingertips, they catch on the axle as the valve turns) and this
#: far inside the pads' edges across it (m).
GRASP_STANDOFF = 0.03
GRASP_ALIGN_TOLERANCE = 0.006
GRASP_ALONG = (-0.003, 0.003)
GRASP_MARGIN = 0.006
#: Fingers closer than this to GRIPPER_CLOSED (m) have closed on nothing: the grasp missed.
MISSED_GRASP = 0.002


class ScriptedExpert:
    """Base class: turns a planned joint configuration into the next single-joint action."""

    #: The point of the hand the plan places (link5 frame; None: the tool point).
    hand: np.ndarray | None = None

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
            return self._random_action()
        gripper = self.gripper()
        if gripper:
            return self._gripper_action(gripper)
        current = env.world.targets
        plan = self.plan()
        if plan is None:  # unreachable target: move the joint that most reduces the tool's error
            plan = current.copy()
        diff = (plan - current)[env.active_idx]
        i = int(np.argmax(np.abs(diff)))
        if abs(diff[i]) < 0.5 * env.delta:  # on the grid point nearest the plan: take the best single step
            i, sign = self._best_step(current)
        else:
            sign = math.copysign(1.0, diff[i])
        cmd = np.zeros(command_size(n, env.gripper_actions))
        cmd[i] = sign * env.delta  # one joint per step, as on the keyboard, in either action space
        return env.action_for(cmd)

    def predict(self, obs: np.ndarray | None = None, deterministic: bool = True, **_) -> tuple[object, None]:
        """SB3's ``predict`` signature, so code that evaluates policies evaluates the expert too."""
        return self(obs), None

    def gripper(self) -> float:
        """The gripper command this step calls for (+1 open, -1 close), or 0 to move a joint."""
        return 0.0

    def _gripper_action(self, command: float):
        env = self.env
        cmd = np.zeros(command_size(len(env.active_idx), True))
        cmd[-1] = command
        return env.action_for(cmd)

    def _random_action(self):
        env = self.env
        return env.action_space.sample() if env.continuous else int(self.rng.integers(env.action_space.n))

    def _best_step(self, current: np.ndarray) -> tuple[int, float]:
        """The single increment whose predicted tool point lies nearest the target."""
        env, goal = self.env, self.target_xz()
        best = (math.inf, 0, 1.0)
        for i, k in enumerate(env.active_idx):
            for sign in (1.0, -1.0):
                q = current.copy()
                q[k] += sign * env.delta
                d = float(np.hypot(*(planar_points(q[1:4], hand=self.hand)[-1] - goal)))
                best = min(best, (d, i, sign))
        return best[1], best[2]

    def _ik_plan(self, target_xz: np.ndarray) -> np.ndarray | None:
        current = self.env.world.targets
        sol = planar_ik(target_xz, current[3], (current[1], current[2]), hand=self.hand)
        if sol is None:
            return None
        plan = current.copy()
        plan[0] = 0.0  # keep the arm in the valve's plane
        plan[1], plan[2] = sol
        return plan


class ReachExpert(ScriptedExpert):
    """Planar IK to the grip point: first line up at its height, short of it and of every part of
    the valve at that height, then move in. A tool already past that point goes straight in only
    if the straight path keeps the fingers clear of the valve (else the handle blocks it)."""

    _lined_up_in: object = None  # the episode (its configuration) in which the tool has lined up
    _blocked_in: object = None  # the episode in which the handle has stopped the fingers

    def _valve_points(self) -> tuple[np.ndarray, np.ndarray]:
        """Points along the handle's axis and the axle centre, with the clearance each needs (m)."""
        env = self.env
        shape = env.valve_shape
        a = env.world.valve_angle()
        along = np.linspace(0.0, shape.stem_length, 9)[:, None] * np.array([math.sin(a), math.cos(a)])
        points = np.vstack([env.valve_centre + along, env.valve_centre])
        radii = np.r_[np.full(len(along), shape.stem_radius), shape.axle_radius]
        return points, radii

    def _approach_x(self, goal: np.ndarray) -> float:
        """Where to line up: short of the goal and of the valve's parts within the fingers' height."""
        points, radii = self._valve_points()
        near = np.abs(points[:, 1] - goal[1]) <= radii + finger_half_height()
        left = float(np.min(points[near, 0] - radii[near])) if near.any() else goal[0]
        return min(goal[0] - REACH_STANDOFF, left - 0.5 * REACH_STANDOFF)

    def _clear_path(self, tool: np.ndarray, goal: np.ndarray) -> bool:
        """Whether the fingers keep clear of the valve along the straight line to the goal (its
        last centimetre aside: there they touch the handle, as they may)."""
        points, radii = self._valve_points()
        length = float(np.hypot(*(goal - tool)))
        for t in np.linspace(0.0, max(0.0, 1.0 - 0.01 / length) if length > 0 else 0.0, 12):
            x = tool + t * (goal - tool)
            if np.any(np.hypot(*(points - x).T) < radii + finger_half_height()):
                return False
        return True

    def target_xz(self) -> np.ndarray:
        goal = self.env.task.goal[[0, 2]]
        tool = self.env.world.tool_position()[[0, 2]]
        if self._lined_up_in is not self.env.configuration:
            approach_x = self._approach_x(goal)
            past = tool[0] >= approach_x + 0.5 * REACH_STANDOFF and self._clear_path(tool, goal)
            if not (abs(tool[1] - goal[1]) <= REACH_ALIGN_TOLERANCE or past):
                return np.array([approach_x, goal[1]])
            self._lined_up_in = self.env.configuration  # once lined up, stay on the approach
        env = self.env
        lag = np.abs(env.world.targets - env.world.joint_positions())[env.active_idx]
        if self._blocked_in is env.configuration or np.max(lag) > 1.5 * env.delta:
            # The grip point lies on the handle's axis, inside it. Fingers stopped on the handle's
            # side aim at the surface point level with it instead, which they can reach, rather than
            # pressing on toward a point they cannot (when that point is within the goal tolerance:
            # against the handle's end the goal stays, as the end face lies nearer than the model).
            surface = self._surface_point(goal)
            if np.hypot(*(surface - goal)) <= REACH_SURFACE_MAX * env.task.goal_tolerance:
                self._blocked_in = env.configuration
                return surface
        return goal

    def _surface_point(self, goal: np.ndarray) -> np.ndarray:
        """The point level with ``goal`` just short of the valve's surface, approaching along +x."""
        points, radii = self._valve_points()
        dz = np.abs(points[:, 1] - goal[1])
        hit = dz < radii
        if not hit.any():
            return goal
        left = float(np.min(points[hit, 0] - np.sqrt(radii[hit] ** 2 - dz[hit] ** 2)))
        return np.array([min(goal[0], left - 0.001), goal[1]])

    def plan(self) -> np.ndarray | None:
        return self._ik_plan(self.target_xz())


class PushExpert(ScriptedExpert):
    """Contact and push: keep the tool against the handle's robot-side face and drive it onward."""

    def target_xz(self) -> np.ndarray:
        env = self.env
        theta = env.world.valve_angle() + PUSH_LEAD
        normal = np.array([-math.cos(theta), math.sin(theta)])  # from the handle toward the robot side
        radius = PUSH_RADIUS * env.valve_shape.stem_length / valve_shape().stem_length  # as far along a resized handle
        return grip_point(env.valve_centre, theta, radius) - PUSH_DEPTH * normal

    def plan(self) -> np.ndarray | None:
        return self._ik_plan(self.target_xz())


class TurnExpert(ScriptedExpert):
    """Grip and turn: move the pinch point round the axle, a lead angle at a time."""

    hand = arm_geometry().pinch

    def target_xz(self) -> np.ndarray:
        """The pinch point turned about the axle by the lead: the hand moves as if fixed to the handle.

        (Aiming instead at the handle's grip point ahead, or drawing the pinch point back to the grip
        radius, loses more grips: the single-joint steps slide the stem between the pads, and
        chasing that slip makes the fingertips catch on the axle.)"""
        env = self.env
        v = env.world.pinch_position()[[0, 2]] - env.valve_centre
        phi = math.atan2(v[0], v[1]) + env.turn_task.direction * TURN_LEAD  # handle-angle convention: 0 up, + away
        return grip_point(env.valve_centre, phi, float(np.hypot(*v)))

    def plan(self) -> np.ndarray | None:
        return self._ik_plan(self.target_xz())


class ReachTurnExpert(TurnExpert):
    """Open, reach the grip point with the pinch point (lined up at its height first), close, turn."""

    _lined_up_in: object = None  # the episode (its configuration) in which the pinch point has lined up

    def _grip_xz(self) -> np.ndarray:
        env = self.env
        return grip_point(env.valve_centre, env.world.valve_angle(), env.grip_radius)

    def _between_pads(self) -> bool:
        """Whether the handle's grip point lies between the finger pads near the pinch point: within
        ``GRASP_ALONG`` of it along the hand, ``GRASP_MARGIN`` inside the pads' edges across it."""
        env = self.env
        q = env.world.joint_positions()
        pitch = float(q[1] + q[2] + q[3])
        v = self._grip_xz() - env.world.pinch_position()[[0, 2]]
        along = v[0] * math.cos(pitch) - v[1] * math.sin(pitch)  # along the hand (link5's x)
        across = v[0] * math.sin(pitch) + v[1] * math.cos(pitch)
        return GRASP_ALONG[0] <= along <= GRASP_ALONG[1] and abs(across) <= finger_half_height() - GRASP_MARGIN

    def _on_handle(self) -> bool:
        """Whether the closed fingers press on the handle (the grip the env then confirms as held)."""
        env = self.env
        return (env.world.gripper_target == GRIPPER_CLOSED
                and env.grip.in_contact(env.world.finger_forces()))

    def gripper(self) -> float:
        env = self.env
        if self._on_handle():
            return 0.0  # turn at once: a policy sees no difference between a grip forming and one held
        at_grip = self._between_pads()
        if env.world.gripper_target == GRIPPER_CLOSED:
            missed = env.world.gripper_opening() < GRIPPER_CLOSED + MISSED_GRASP  # closed on nothing
            return GRIPPER_OPEN_COMMAND if missed or not at_grip else GRIPPER_CLOSE_COMMAND  # still closing
        return GRIPPER_CLOSE_COMMAND if at_grip else 0.0

    def target_xz(self) -> np.ndarray:
        env = self.env
        if self._on_handle():
            return super().target_xz()
        goal = self._grip_xz()
        pinch = env.world.pinch_position()[[0, 2]]
        if self._lined_up_in is not env.configuration:
            if abs(pinch[1] - goal[1]) > GRASP_ALIGN_TOLERANCE or pinch[0] > goal[0]:
                return np.array([goal[0] - GRASP_STANDOFF, goal[1]])
            self._lined_up_in = env.configuration
        return goal


class HumanLikeOperator:
    """A keyboard operator modelled on a person driving the scripted expert's plan.

    Each step the expert chooses a key; the operator presses it, but now and then (each with its
    own probability, from one seeded generator):

    - **overshoot** (``overshoot``): holds the key a beat too long, so it repeats once or twice
      past what the expert wanted; the expert's next choices correct it;
    - **slip** (``slip``): hits a wrong key first (a random other joint's or direction's), then
      the intended one;
    - **hesitation** (``hesitate``): presses the key, changes its mind and presses the opposite
      one, then carries on — two frames with no progress, as a person unsure of the next move.

    Every key still moves one joint by one increment, as on the keyboard; the recorded episode is
    longer and less direct than the expert's, like a human session.
    """

    def __init__(self, expert: ScriptedExpert, overshoot: float = 0.15, slip: float = 0.05, hesitate: float = 0.05,
                 seed: int | None = None) -> None:
        self.expert = expert
        self.env = expert.env
        self.p = {"overshoot": overshoot, "slip": slip, "hesitate": hesitate}
        self.rng = np.random.default_rng(seed)
        self._queue: list[np.ndarray] = []
        self._episode: object = None  # the configuration of the episode the queue belongs to

    def _action(self, inc: np.ndarray):
        return self.env.action_for(inc)

    def __call__(self, obs: np.ndarray | None = None, info: dict | None = None):
        if self._episode is not self.env.configuration:  # a new episode: nothing carries over
            self._episode, self._queue = self.env.configuration, []
        if self._queue:
            return self._action(self._queue.pop(0))
        env = self.env
        n = len(env.active_idx)
        inc = env.command_of(self.expert(obs, info))
        if env.gripper_actions and inc[n]:  # gripper keys are pressed as the expert says
            return self._action(inc)
        u = self.rng.random()
        if u < self.p["overshoot"]:
            self._queue = [inc] * int(self.rng.integers(1, 3))
        elif u < self.p["overshoot"] + self.p["slip"]:
            wrong = np.zeros(command_size(n, env.gripper_actions), dtype=np.float32)
            wrong[int(self.rng.integers(n))] = env.delta * (1.0 if self.rng.random() < 0.5 else -1.0)
            if not np.allclose(wrong, inc):
                self._queue = [inc]
                return self._action(wrong)
        elif u < sum(self.p.values()):
            self._queue = [-inc]
        return self._action(inc)


#: Operator styles of the expert source: the expert itself, or :class:`HumanLikeOperator` over it.
EXPERT_STYLES = ("precise", "human")


def make_expert(env: gym.Env, epsilon: float = 0.0, seed: int | None = None, style: str = "precise"):
    """The scripted expert for ``env``'s task (``epsilon``: probability of a uniformly random
    action), driven as it is (``style="precise"``) or by a :class:`HumanLikeOperator`."""
    if style not in EXPERT_STYLES:
        raise ValueError(f"unknown expert style {style!r}: choose {' or '.join(EXPERT_STYLES)}")
    cls = {"reach": ReachExpert, "push": PushExpert, "turn": TurnExpert, "reach-turn": ReachTurnExpert}[env.unwrapped.kind]
    expert = cls(env, epsilon=epsilon, seed=seed)
    if style == "human":
        return HumanLikeOperator(expert, seed=None if seed is None else seed + 1)
    return expert
