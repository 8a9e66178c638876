"""The valve tasks: their geometry, goals, observations and rewards.

A task knows nothing of PyBullet: the env hands it measured quantities and it returns the
environment state, the reward and whether the episode ended. Task names used across bc2rl are
``reach-valve``, ``push-valve`` (the thesis's two), ``turn-valve`` (the thesis's grasp-and-turn,
which it could not simulate) and ``reach-turn-valve`` (the whole reach, grasp and turn);
:data:`TASKS` is their one home.

Every task has two reward modes (:data:`REWARD_MODES`): ``shaped``, the task's own reward, and
``sparse``, 1 on the step that reaches the goal and 0 otherwise (failures included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

#: The thesis's three grip points on the handle (X, Z, m, in the arm's plane, relative to the base).
GRIP_POINTS: tuple[tuple[float, float], ...] = ((0.270, 0.135), (0.233, 0.169), (0.270, 0.204))


def _circumcentre(a, b, c) -> np.ndarray:
    (ax, az), (bx, bz), (cx, cz) = a, b, c
    d = 2 * (ax * (bz - cz) + bx * (cz - az) + cx * (az - bz))
    ux = ((ax**2 + az**2) * (bz - cz) + (bx**2 + bz**2) * (cz - az) + (cx**2 + cz**2) * (az - bz)) / d
    uz = ((ax**2 + az**2) * (cx - bx) + (bx**2 + bz**2) * (ax - cx) + (cx**2 + cz**2) * (bx - ax)) / d
    return np.array([ux, uz])


#: The valve's axle centre (X, Z): the one point from which all three grip points are equidistant,
#: so that a single point on the handle's axis passes through each of them as the handle turns.
VALVE_CENTRE: np.ndarray = _circumcentre(*GRIP_POINTS)
#: Distance of the grip point from the axle along the handle, m.
GRIP_RADIUS: float = float(np.hypot(*(np.array(GRIP_POINTS[0]) - VALVE_CENTRE)))
#: Handle angles (rad, 0 = upright, + away from the robot) that put the grip point on each goal.
HANDLE_ANGLES: tuple[float, ...] = tuple(
    math.atan2(x - VALVE_CENTRE[0], z - VALVE_CENTRE[1]) for x, z in GRIP_POINTS
)

#: The work area: the tool point must stay inside this box (world frame, m); the plate is z = 0.
WORK_AREA = {"x": (-0.05, 0.42), "y": (-0.30, 0.30), "z": (0.01, 0.42)}


def grip_point(centre_xz: np.ndarray, angle: float, radius: float = GRIP_RADIUS) -> np.ndarray:
    """(X, Z) of the point ``radius`` along the handle's axis for a handle at ``angle``."""
    return np.asarray(centre_xz, dtype=float) + radius * np.array([math.sin(angle), math.cos(angle)])


def in_work_area(tool_xyz: np.ndarray) -> bool:
    """Whether the tool point lies inside :data:`WORK_AREA`."""
    return all(lo <= v <= hi for v, (lo, hi) in zip(tool_xyz, WORK_AREA.values()))


@dataclass(frozen=True)
class TaskSpec:
    """What identifies a task across bc2rl: names, gymnasium id, episode limit and defaults."""

    name: str  # "reach-valve", "push-valve", ...: the CLI's and the datasets' name
    kind: str  # "reach" / "push" / "turn" / "reach-turn"
    env_id: str
    max_episode_steps: int
    description: str  # the LeRobot task string
    #: env kwargs of the randomised variant (valve position and handle angle within ranges,
    #: initial joint noise): the thesis configuration alone is too easy to separate methods on. The
    #: valve then varies, so the policy observes its pose (``observe_valve``), and the joint
    #: targets' lag (``observe_targets``), without which a greedy policy pressed against the handle
    #: cannot tell that it is held there: push policies stall, and reach policies stop short of the
    #: grip point (docs/results/observation.md, "What the policy must observe").
    random_kwargs: dict = field(default_factory=dict)
    #: Whether learning curves evaluate the greedy policy even when the policy does not observe the
    #: joint targets. Without them, greedy push policies (BC's and PPO's alike) lock into repeating
    #: one action at a standstill against the handle, and only the stochastic policy solves push.
    deterministic_eval: bool = True

    def evaluates_greedily(self, env_kwargs: dict) -> bool:
        """Whether this task's curves evaluate the greedy policy (the one a robot would run) with these
        env options: always on reach-valve; on push-valve once the policy observes the joint targets."""
        return self.deterministic_eval or bool(env_kwargs.get("observe_targets", False))

    def env_kwargs(self, variant: str = "thesis") -> dict:
        """gymnasium.make kwargs of a variant: ``thesis`` (the defaults) or ``random``."""
        if variant not in VARIANTS:
            raise ValueError(f"unknown variant {variant!r}: choose one of {', '.join(VARIANTS)}")
        return dict(self.random_kwargs) if variant == "random" else {}


VARIANTS: tuple[str, ...] = ("thesis", "random")
#: Reward modes of every task: the task's shaped reward, or 1 at the goal and 0 otherwise.
REWARD_MODES: tuple[str, ...] = ("shaped", "sparse")

#: The random variants of the tasks whose valve turns freely: the handle near upright and the axle's
#: place (``_FREE_VALVE_POSE``), then its friction and damping and what the policy observes.
_FREE_VALVE_POSE = {"handle_angle_range": (-0.15, 0.15), "valve_x_range": (-0.015, 0.015),
                    "valve_z_range": (-0.015, 0.015)}
_FREE_VALVE_REST = {"valve_friction_range": (0.001, 0.004), "valve_damping_range": (0.0005, 0.002),
                    "observe_valve": True, "observe_targets": True}

TASKS: dict[str, TaskSpec] = {
    "reach-valve": TaskSpec(
        "reach-valve", "reach", "bc2rl/ReachValve-v0", 50,
        "Bring the gripper to the valve handle's grip point.",
        random_kwargs={"handle_angle_range": (-3.14, 0.1), "valve_x_range": (-0.02, 0.02),
                       "valve_z_range": (-0.02, 0.02), "joint_noise": 0.05, "observe_valve": True,
                       "observe_targets": True},
    ),
    "push-valve": TaskSpec(
        "push-valve", "push", "bc2rl/PushValve-v0", 100,
        "Push the T valve's handle to the goal angle with the closed gripper.",
        random_kwargs={**_FREE_VALVE_POSE, "joint_noise": 0.03, **_FREE_VALVE_REST},
        deterministic_eval=False,
    ),
    "turn-valve": TaskSpec(
        "turn-valve", "turn", "bc2rl/TurnValve-v0", 100,
        "Turn the valve a quarter turn, keeping the gripper closed on its handle.",
        random_kwargs={**_FREE_VALVE_POSE, "grip_offset_range": (-0.004, 0.004), **_FREE_VALVE_REST},
    ),
    "reach-turn-valve": TaskSpec(
        "reach-turn-valve", "reach-turn", "bc2rl/ReachTurnValve-v0", 200,
        "Reach the valve handle, close the gripper on it and turn the valve a quarter turn.",
        random_kwargs={**_FREE_VALVE_POSE, "joint_noise": 0.05, **_FREE_VALVE_REST},
    ),
}


def get_task(name: str) -> TaskSpec:
    """The :class:`TaskSpec` called ``name``, or a ValueError naming the valid choices."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}: choose one of {', '.join(TASKS)}") from None


#: Reach-valve: the least decrease of the distance (m) that counts as "the distance improved".
REACH_MIN_IMPROVEMENT = 0.002


class ReachTask:
    """Reach-valve (thesis appendix A.1): bring the tool point to the grip point on the handle.

    The thesis pays +1 − 10·d when the distance improved. Taken literally
    (``min_improvement=0``), a step that shaves a fraction of a millimetre off the distance earns
    nearly +1, so circling in slowly for all 50 steps out-earns reaching the goal (PPO fine-tuning
    finds this: its return rises while its success falls). So the distance must shrink by
    ``min_improvement`` (default 2 mm, about a third of one joint increment's tool motion) to count.
    """

    kind = "reach"

    def __init__(self, goal_tolerance: float = 0.01, success_bonus: float = 10.0,
                 out_of_area_penalty: float = -50.0, planar: bool = True,
                 min_improvement: float = REACH_MIN_IMPROVEMENT) -> None:
        self.min_improvement = float(min_improvement)
        self.goal_tolerance = goal_tolerance
        self.success_bonus = success_bonus
        self.out_of_area_penalty = out_of_area_penalty
        self.planar = planar  # goal vector (X, Z), or (X, Y, Z) when joint1 moves the arm out of plane
        self.goal = np.zeros(3)
        self.prev_distance = 0.0

    def reset(self, goal_xz: np.ndarray, tool_xyz: np.ndarray) -> None:
        self.goal = np.array([goal_xz[0], 0.0, goal_xz[1]])
        self.prev_distance = float(np.linalg.norm(self.goal - tool_xyz))

    def env_state(self, tool_xyz: np.ndarray) -> np.ndarray:
        """The vector from the tool point to the goal: (X, Z), or (X, Y, Z) off the plane."""
        v = self.goal - np.asarray(tool_xyz)
        return v[[0, 2]] if self.planar else v

    def reward(self, distance: float, prev_distance: float, success: bool, out_of_area: bool) -> float:
        """+1 - 10 d if the distance decreased (by ``min_improvement``), else -(1 + 10 d); +10 at the
        goal; -50 outside."""
        if out_of_area:
            return self.out_of_area_penalty
        improved = distance < prev_distance and (prev_distance - distance >= self.min_improvement - 1e-12 or success)
        r = 1.0 - 10.0 * distance if improved else -(1.0 + 10.0 * distance)
        return r + (self.success_bonus if success else 0.0)

    def step(self, tool_xyz: np.ndarray, out_of_area: bool) -> tuple[float, bool, dict]:
        d = float(np.linalg.norm(self.goal - tool_xyz))
        success = d <= self.goal_tolerance and not out_of_area
        r = self.reward(d, self.prev_distance, success, out_of_area)
        self.prev_distance = d
        return r, success, {"distance": d}


#: Push-valve: the least progress (share of the goal turn) that counts as a new best position.
PUSH_MIN_IMPROVEMENT = 0.05


class PushTask:
    """Push-valve (thesis appendix A.2, "turn valve simplified"): push the handle to the goal angle.

    The thesis pays +1 + 10·improvement on every new best position. Taken literally
    (``min_improvement=0``) that pays +1 for any creep of the freely turning valve, so a policy
    earns more by nudging the valve a hair per step for 100 steps than by pushing it to the goal
    (PPO finds this and its success collapses, as the thesis's BC→PPO did). So a new best counts
    only once the valve has gained ``min_improvement`` (default 5 % of the turn, 3°) beyond the
    last counted one: then at most 1 / min_improvement bonuses exist and collecting them all
    reaches the goal.
    """

    kind = "push"
    direction = 1  # the valve turns away from the robot (+1) or toward it (-1)

    def __init__(self, goal_angle: float = math.radians(60.0), success_bonus: float = 10.0,
                 out_of_area_penalty: float = -10.0, min_improvement: float = PUSH_MIN_IMPROVEMENT) -> None:
        self.goal_angle = goal_angle
        self.min_improvement = float(min_improvement)
        self.success_bonus = success_bonus
        self.out_of_area_penalty = out_of_area_penalty
        self.start_angle = 0.0
        self.best = 0.0

    def reset(self, start_angle: float) -> None:
        self.start_angle = start_angle
        self.best = 0.0

    def progress(self, angle: float) -> float:
        """Valve position normalised so that the start is 0 and the goal is 1."""
        return self.direction * (angle - self.start_angle) / self.goal_angle

    def goal_handle_angle(self) -> float:
        """The handle angle (rad) at which the valve reaches the goal."""
        return self.start_angle + self.direction * self.goal_angle

    def env_state(self, angle: float) -> np.ndarray:
        return np.array([self.progress(angle)])

    def is_new_best(self, progress: float, best: float, success: bool) -> bool:
        return progress > best and (progress - best >= self.min_improvement - 1e-12 or success)

    def reward(self, progress: float, best: float, success: bool, out_of_area: bool) -> float:
        """+1 + 10 (improvement) on a new best position, else 0; +10 at the goal; a penalty outside."""
        if out_of_area:
            return self.out_of_area_penalty
        r = 1.0 + 10.0 * (progress - best) if self.is_new_best(progress, best, success) else 0.0
        return r + (self.success_bonus if success else 0.0)

    def step(self, angle: float, out_of_area: bool) -> tuple[float, bool, dict]:
        v = self.progress(angle)
        success = v >= 1.0 and not out_of_area
        r = self.reward(v, self.best, success, out_of_area)
        if self.is_new_best(v, self.best, success):
            self.best = v
        return r, success, {"progress": v}


#: Grasp tasks: consecutive env steps of contact that make a grip, and of no contact that lose it.
GRIP_STEPS = 3


class GripMonitor:
    """Debounced grip state from the two fingers' normal forces on the handle.

    A finger is in contact when its summed normal force is at least ``threshold`` (N). The grip is
    *held* once both fingers have been in contact for ``steps`` consecutive env steps, and *lost*
    once, after that, they have not both been in contact for ``steps`` consecutive steps, so that a
    one-step contact flicker is neither a grasp nor a lost grip (as ManiSkill's ``check_grasp``
    with a debounce).
    """

    def __init__(self, threshold: float, steps: int = GRIP_STEPS, held: bool = False) -> None:
        if steps < 1:
            raise ValueError(f"grip_steps must be at least 1, not {steps}")
        self.threshold, self.steps = float(threshold), int(steps)
        self.reset(held)

    def reset(self, held: bool = False) -> None:
        self.held, self.lost = bool(held), False
        self._run = 0  # consecutive steps whose contact state differs from what ``held`` says

    def in_contact(self, forces: tuple[float, float]) -> bool:
        """Whether both fingers press on the handle this step (each at least ``threshold``)."""
        return all(f >= self.threshold for f in forces)

    def update(self, forces: tuple[float, float]) -> dict:
        """Take one step's finger forces; returns the grip state for ``info``."""
        contact = self.in_contact(forces)
        if self.lost:
            pass
        elif contact != self.held:
            self._run += 1
            if self._run >= self.steps:
                self._run = 0
                if self.held:
                    self.held, self.lost = False, True
                else:
                    self.held = True
        else:
            self._run = 0
        return {"finger_forces": tuple(float(f) for f in forces), "fingers_in_contact": contact,
                "grip_held": self.held, "grip_lost": self.lost}


class TurnTask(PushTask):
    """Turn-valve (thesis section 3.4.3): turn the valve to the goal, gripping its handle throughout.

    The reward is push-valve's (thesis appendix A.2 with the same minimum-improvement guard): +1 +
    10·improvement on each new best position, +10 at the goal. Losing the grip (see
    :class:`GripMonitor`) earns ``grip_loss_penalty`` and ends the episode. ``direction`` is +1 to
    turn away from the robot and -1 toward it.
    """

    kind = "turn"

    def __init__(self, goal_angle: float = math.radians(90.0), direction: int = -1, success_bonus: float = 10.0,
                 grip_loss_penalty: float = -10.0, out_of_area_penalty: float = -10.0,
                 min_improvement: float = PUSH_MIN_IMPROVEMENT) -> None:
        super().__init__(goal_angle, success_bonus, out_of_area_penalty, min_improvement)
        if direction not in (-1, 1):
            raise ValueError(f"direction must be +1 (away from the robot) or -1 (toward it), not {direction}")
        self.direction = direction
        self.grip_loss_penalty = grip_loss_penalty

    def turn_step(self, angle: float, grip_lost: bool, out_of_area: bool) -> tuple[float, bool, bool, dict]:
        """(reward, success, failed, info) for a step that ends at ``angle``."""
        reward, success, extra = self.step(angle, out_of_area)
        if grip_lost and not success:
            return self.grip_loss_penalty, False, True, extra
        return reward, success, out_of_area, extra


class ReachTurnTask:
    """Reach-turn-valve: reach the grip point with the open gripper, close it on the handle, turn.

    The shaped reward is staged. Until the grip is held: ``reach_scale`` times the decrease of the
    pinch point's distance to the grip point (potential-based shaping, Ng et al. 1999: it sums to
    the net approach, so no behaviour but reaching the handle earns it and waiting costs nothing,
    unlike reach-valve's per-step distance penalty, which over 200 steps would make leaving the work
    area the best return), and ``grasp_bonus`` once the grip is held. Then :class:`TurnTask`'s
    reward, grip loss penalised and ending the episode.
    """

    kind = "reach-turn"

    def __init__(self, goal_angle: float = math.radians(90.0), direction: int = -1, reach_scale: float = 100.0,
                 grasp_bonus: float = 10.0, **turn_kwargs) -> None:
        self.turn = TurnTask(goal_angle, direction, **turn_kwargs)
        self.reach_scale, self.grasp_bonus = float(reach_scale), float(grasp_bonus)
        self.grasped = False
        self.prev_distance = 0.0

    def reset(self, start_angle: float, distance: float) -> None:
        self.turn.reset(start_angle)
        self.grasped = False
        self.prev_distance = float(distance)

    def env_state(self, pinch_to_grip: np.ndarray, angle: float) -> np.ndarray:
        """The pinch point's vector to the grip point (X, Z, m), then the valve's progress."""
        return np.array([*np.asarray(pinch_to_grip).reshape(2), self.turn.progress(angle)])

    def step(self, distance: float, angle: float, grip: dict, out_of_area: bool) -> tuple[float, bool, bool, dict]:
        """(reward, success, failed, info) for one step."""
        if not self.grasped:
            reward = self.reach_scale * (self.prev_distance - distance)
            self.prev_distance = distance
            extra = {"distance": distance, "progress": self.turn.progress(angle)}
            if out_of_area:
                return self.turn.out_of_area_penalty, False, True, extra
            if grip["grip_held"]:
                self.grasped = True
                reward += self.grasp_bonus
                self.turn.best = 0.0  # the turn is paid from the start (a policy turns while the grip forms)
            return reward, False, False, extra
        reward, success, failed, extra = self.turn.turn_step(angle, grip["grip_lost"], out_of_area)
        return reward, success, failed, {**extra, "distance": distance}
