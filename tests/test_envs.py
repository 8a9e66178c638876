"""The valve environments: API conformance, determinism, rewards, limits, experts, rendering."""

import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env as gym_check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import bc2rl  # noqa: F401
from bc2rl.envs import TASKS, get_task
from bc2rl.envs.experts import make_expert
from bc2rl.envs.rollout import run_episode
from bc2rl.envs.tasks import GRIP_POINTS, GRIP_RADIUS, HANDLE_ANGLES, VALVE_CENTRE, WORK_AREA, PushTask, ReachTask, grip_point

VARIANTS = [
    {},
    {"continuous": True},
    {"active_joints": (2, 3, 4)},
    {"active_joints": (1, 2, 3, 4), "continuous": True},
    {"joint_noise": 0.05, "obs_noise": 0.01, "valve_friction_range": (0.001, 0.004), "valve_damping_range": (0.0, 0.002)},
    {"valve_x_range": (-0.02, 0.02), "valve_z_range": (-0.02, 0.02), "handle_angle_range": (-1.0, 0.1)},
    {"observe_valve": True, "observe_targets": True, "valve_x_range": (-0.02, 0.02), "handle_angle_range": (-3.1, 0.1)},
    {"observe_valve": True, "active_joints": (2, 3, 4), "continuous": True},
    {"reward_mode": "sparse"},
    {"reward_mode": "sparse", "continuous": True, "turn_direction": "away", "goal_angle_deg": 30.0},
    {"valve_scale": 1.3},
    {"handle_length": 0.05, "handle_radius": 0.009, "axle_radius": 0.01},
]


@pytest.mark.parametrize("task", list(TASKS))
@pytest.mark.parametrize("kwargs", VARIANTS, ids=lambda k: ",".join(k) or "thesis")
def test_check_env(task, kwargs, make):
    env = make(task, **kwargs)
    gym_check_env(env.unwrapped, skip_render_check=True)
    sb3_check_env(env.unwrapped, warn=True)


def test_registered_with_time_limits():
    for spec in TASKS.values():
        assert gym.spec(spec.env_id).max_episode_steps == spec.max_episode_steps


def test_grip_points_lie_on_the_handle():
    for (x, z), angle in zip(GRIP_POINTS, HANDLE_ANGLES):
        np.testing.assert_allclose(grip_point(VALVE_CENTRE, angle), (x, z), atol=1e-12)
    assert 0.012 < GRIP_RADIUS < 0.04  # beyond the axle's radius, within the 0.04 m handle
    assert VALVE_CENTRE[0] == pytest.approx(0.27, abs=0.035) and VALVE_CENTRE[1] == pytest.approx(0.18, abs=0.015)


def _trajectory(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return out


@pytest.mark.parametrize("task", list(TASKS))
def test_same_seed_same_trajectory(task, make):
    kwargs = get_task(task).env_kwargs("random")
    a, b = make(task, **kwargs), make(task, **kwargs)
    actions = np.random.default_rng(1).integers(0, 4, size=40)
    first = _trajectory(a, 7, actions)
    _trajectory(a, 3, actions[::-1])  # another episode in between must not leak into the next
    again = _trajectory(a, 7, actions)
    other = _trajectory(b, 7, actions)
    for x, y, z in zip(first, again, other):
        np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(x, z)
    assert not np.array_equal(_trajectory(a, 8, actions)[0], first[0]) or task == "push-valve"


def test_reach_reward_formula():
    t = ReachTask()
    assert t.reward(0.05, 0.06, False, False) == pytest.approx(1 - 0.5)
    assert t.reward(0.06, 0.05, False, False) == pytest.approx(-(1 + 0.6))
    assert t.reward(0.05, 0.05, False, False) == pytest.approx(-(1 + 0.5))  # no improvement
    assert t.reward(0.008, 0.02, True, False) == pytest.approx(1 - 0.08 + 10)
    assert t.reward(0.01, 0.02, False, True) == -50.0
    assert t.reward(0.0495, 0.05, False, False) == pytest.approx(-(1 + 0.495))  # 0.5 mm: not an improvement
    assert ReachTask(min_improvement=0.0).reward(0.0495, 0.05, False, False) == pytest.approx(1 - 0.495)  # thesis


def test_push_reward_formula():
    t = PushTask(min_improvement=0.0)  # the thesis's formula, literally
    assert t.reward(0.3, 0.1, False, False) == pytest.approx(1 + 10 * 0.2)
    assert t.reward(0.1, 0.3, False, False) == 0.0
    assert t.reward(1.02, 0.9, True, False) == pytest.approx(1 + 10 * 0.12 + 10)
    assert t.reward(0.5, 0.1, False, True) == t.out_of_area_penalty < 0
    t.reset(0.0)
    r, success, extra = t.step(math.radians(30), False)
    assert extra["progress"] == pytest.approx(0.5) and not success and r == pytest.approx(6.0)


def test_push_creep_earns_nothing_until_it_adds_up():
    t = PushTask()  # default: a new best counts from 5 % of the turn on
    t.reset(0.0)
    step = math.radians(60) * 0.01  # 1 % of the turn per step: creep
    rewards = [t.step(step * k, False)[0] for k in range(1, 11)]
    assert rewards[:4] == [0.0] * 4 and rewards[4] == pytest.approx(1 + 10 * 0.05)  # the 5th step adds up to 5 %
    assert sum(r > 0 for r in rewards) == 2  # at 5 % and 10 %
    assert sum(rewards) == pytest.approx(2 + 10 * 0.10)  # the improvement term still sums to the progress made
    r, success, _ = t.step(math.radians(60) * 1.0, False)
    assert success and r == pytest.approx(1 + 10 * 0.9 + 10)


def test_reach_goal_terminates_with_bonus(make):
    env = make("reach-valve")
    expert = make_expert(env)
    obs, info = env.reset(seed=0)
    done = False
    while not done:
        obs, r, term, trunc, info = env.step(expert(obs, info))
        done = term or trunc
    assert term and info["is_success"] and info["distance"] <= 0.01 and r > 9.0


@pytest.mark.parametrize("task,action", [("reach-valve", 0), ("reach-valve", 3), ("push-valve", 2), ("push-valve", 3)])
def test_leaving_work_area_terminates_with_penalty(task, action, make):
    env = make(task)
    env.reset(seed=0)
    for _ in range(200):
        obs, r, term, trunc, info = env.step(action)
        if term or trunc:
            break
    assert term and info["out_of_work_area"] and not info["is_success"]
    assert r == env.unwrapped.task.out_of_area_penalty
    tool = info["tool_position"]
    inside = all(lo <= v <= hi for v, (lo, hi) in zip(tool, WORK_AREA.values()))
    assert (not inside) or env.unwrapped.world.forbidden_contact()


def test_joint_limits_hold(make):
    env = make("reach-valve", active_joints=(1, 2, 3, 4), valve_x_range=(0.3, 0.3))  # valve out of the way
    u = env.unwrapped
    g = u.robot.geometry
    env.reset(seed=0)
    for action in (0, 6, 7):  # joint1 up, joint4 up, joint4 down: far past their limits
        for _ in range(150):
            env.step(action)
            q = u.robot.joint_positions()
            assert np.all(q >= g.lower - 1e-3) and np.all(q <= g.upper + 1e-3)
            assert np.all(u.robot.targets >= g.lower) and np.all(u.robot.targets <= g.upper)
    assert u.robot.targets[3] == pytest.approx(g.lower[3])


@pytest.mark.parametrize("variant", ["thesis", "random"])
@pytest.mark.parametrize("task", list(TASKS))
def test_expert_success_rate(task, variant, make):
    """The experts stand in for operators: they solve nearly every episode, also on the randomised
    variant (seeds 1000 on: not the ones the reach expert's handle clearance was tuned on)."""
    env = make(task, **TASKS[task].env_kwargs(variant))
    expert = make_expert(env)
    results = [run_episode(env, expert, seed) for seed in range(1000, 1200)]
    assert sum(r.success for r in results) / len(results) >= 0.98


def test_push_valve_turns_only_by_contact(make):
    env = make("push-valve")
    env.reset(seed=0)
    for _ in range(20):  # move the arm away from the handle: the valve must not follow
        _, _, term, _, info = env.step(3)  # joint3 down (folds the arm back)
        assert abs(info["valve_angle"]) < 1e-6
        if term:
            break


@pytest.mark.parametrize("task", list(TASKS))
def test_rgb_array_frame(task, make):
    env = make(task, render_mode="rgb_array", render_width=96, render_height=64)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (64, 96, 3) and frame.dtype == np.uint8
    assert frame.std() > 5.0 and len(np.unique(frame.reshape(-1, 3), axis=0)) > 20


def test_bad_options_are_refused():
    from bc2rl.envs.valve_env import ValveEnv

    with pytest.raises(ValueError, match="active_joints"):
        ValveEnv(active_joints=(3, 4))
    with pytest.raises(ValueError, match="render_mode"):
        ValveEnv(render_mode="video")
    with pytest.raises(ValueError, match="must be positive"):
        ValveEnv(valve_scale=0.0)
    with pytest.raises(ValueError, match="ends inside the axle"):
        ValveEnv(handle_length=0.01)


@pytest.mark.parametrize("kwargs", [{}, {"valve_scale": 1.5}, {"handle_length": 0.03, "handle_radius": 0.005,
                                                                 "axle_radius": 0.015}])
def test_the_valve_size_options_resize_the_handle_and_move_the_grip_point(kwargs, make):
    """Rays against the upright handle find its resized surfaces; the reach goal and the grasp
    tasks' grip point lie as far along the handle as the thesis's does along the default one."""
    from bc2rl.envs.robot import valve_shape

    env = make("reach-valve", handle_angle_range=(0.0, 0.0), **kwargs)
    u = env.unwrapped
    env.reset(seed=0)
    shape, default = u.valve_shape, valve_shape()
    scale = kwargs.get("valve_scale", 1.0)
    assert shape.stem_length == pytest.approx(scale * kwargs.get("handle_length", default.stem_length))
    assert shape.stem_radius == pytest.approx(scale * kwargs.get("handle_radius", default.stem_radius))
    assert shape.axle_radius == pytest.approx(scale * kwargs.get("axle_radius", default.axle_radius))
    (cx, cz), c = u.valve_centre, u.client

    def hit(start, end) -> np.ndarray:
        body, _, frac, pos, _ = c.rayTest(start, end)[0]
        assert body == u.valve.body
        return np.array(pos)

    def margin(measured: float, size: float) -> float:  # PyBullet's meshed cylinders carry a 1 mm margin
        return measured - size

    # from the far side (the arm is on the near one)
    side = hit([cx + 0.2, 0.0, cz + 0.75 * shape.stem_length], [cx, 0.0, cz + 0.75 * shape.stem_length])
    top = hit([cx, 0.0, cz + 0.2], [cx, 0.0, cz])
    axle = hit([cx + 0.2, 0.04, cz], [cx, 0.04, cz])  # beside the stem, along the axle
    for measured, size in ((side[0] - cx, shape.stem_radius), (top[2] - cz, shape.stem_length),
                           (axle[0] - cx, shape.axle_radius)):
        assert 0.0 <= margin(measured, size) <= 0.0011, (measured, size)
    ratio = shape.stem_length / default.stem_length
    assert u.grip_radius == pytest.approx(GRIP_RADIUS * ratio)
    assert np.linalg.norm(u.task.goal[[0, 2]] - u.valve_centre) == pytest.approx(GRIP_RADIUS * ratio, abs=1e-6)
    grasp = make("reach-turn-valve", **kwargs)
    grasp.reset(seed=0)
    assert grasp.unwrapped.grip_radius == pytest.approx(GRIP_RADIUS * ratio)


@pytest.mark.parametrize("task", list(TASKS))
def test_observed_valve_pose_and_target_lag(task, make):
    """The extras: the handle angle as (sin, cos) and the axle's offset, then each active joint's
    target lag, named in the same order as the datasets' feature, all scaled into [-1, 1]."""
    env = make(task, **{**get_task(task).env_kwargs("random"), "observe_targets": True})
    u = env.unwrapped
    names = u.obs_layout.env_state_names
    assert names[-6:] == ("handle_sin", "handle_cos", "valve_dx", "valve_dz", "joint2_target_lag", "joint3_target_lag")
    assert env.observation_space.shape == (len(u.obs_layout.state_names) + len(names),)
    obs, info = env.reset(seed=3)
    c = info["configuration"]
    es = info["environment_state"]
    k = names.index("handle_sin")
    np.testing.assert_allclose(es[k:k + 4], [math.sin(u.valve.angle()), math.cos(u.valve.angle()),
                                             c["valve_x"] - VALVE_CENTRE[0], c["valve_z"] - VALVE_CENTRE[1]], atol=1e-6)
    expert = make_expert(env)
    for _ in range(40):
        obs, _, term, trunc, info = env.step(expert(obs, info))
        assert env.observation_space.contains(obs) and np.all(np.abs(obs) <= 1.0)
        lag = u.robot.targets[u.active_idx] - u.robot.joint_positions()[u.active_idx]
        np.testing.assert_allclose(info["environment_state"][-2:], lag, atol=1e-6)
        np.testing.assert_allclose(obs, u.obs_layout.scale(info["robot_state"], info["environment_state"]), atol=1e-6)
        if term or trunc:
            break
    with pytest.raises(ValueError, match="does not fit"):
        u.obs_layout.scale(info["robot_state"], info["environment_state"][:-1])


@pytest.mark.parametrize("style,noise", [("precise", 0.3), ("human", 0.0), ("human", 0.2)])
def test_imperfect_experts_are_seeded_and_repeatable(style, noise, make):
    env = make("reach-valve", **get_task("reach-valve").env_kwargs("random"))

    def actions(expert):
        out = []
        for ep in range(3):
            obs, info = env.reset(seed=ep)
            for _ in range(30):
                a = expert(obs, info)
                out.append(int(a))
                obs, _, term, trunc, info = env.step(a)
                if term or trunc:
                    break
        return out

    def operator(seed):
        return actions(make_expert(env, epsilon=noise, seed=seed, style=style))

    precise = actions(make_expert(env))
    assert operator(0) == operator(0)
    assert operator(0) != operator(1) and operator(0) != precise
