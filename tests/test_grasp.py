"""The grasp tasks: turn-valve and reach-turn-valve — grip state, rewards, gripper actions and
keys, and the way from a keyboard recording to a fine-tuned policy."""

import math

import numpy as np
import pytest

from bc2rl.datasets.lerobot_io import DatasetWriter, load_arrays, open_dataset
from bc2rl.envs.actions import action_space, from_increments, increments_to_index, index_to_increments, to_increments
from bc2rl.envs.experts import make_expert
from bc2rl.envs.robot import GRIPPER_OPEN
from bc2rl.envs.tasks import GripMonitor, ReachTurnTask, TurnTask
from bc2rl.teleop.keys import FileKeySource, KeyMap
from bc2rl.teleop.recorder import KeyboardCommands, record


def test_gripper_actions_encode_open_and_close():
    assert action_space(2, False, gripper=True).n == 6 and action_space(2, True, gripper=True).shape == (3,)
    np.testing.assert_array_equal(index_to_increments(4, 2, gripper=True), [0, 0, 1])  # 2n opens (g)
    np.testing.assert_array_equal(index_to_increments(5, 2, gripper=True), [0, 0, -1])  # 2n + 1 closes (f)
    for k in range(6):
        assert increments_to_index(index_to_increments(k, 2, gripper=True), gripper=True) == k
    # continuous: beyond ±0.5 opens / closes, in between leaves the gripper alone
    np.testing.assert_allclose(to_increments([1.0, 0.0, 0.7], 2, True, gripper=True), [0.03, 0, 1])
    np.testing.assert_allclose(to_increments([0.0, -0.5, -0.6], 2, True, gripper=True), [0, -0.015, -1])
    assert to_increments([0.0, 0.0, 0.3], 2, True, gripper=True)[2] == 0
    np.testing.assert_allclose(from_increments(np.array([0.03, 0, -1]), True, gripper=True), [1, 0, -1])
    with pytest.raises(ValueError, match="outside 0..5"):
        index_to_increments(6, 2, gripper=True)
    with pytest.raises(ValueError, match="leaves the gripper"):
        increments_to_index(np.zeros(3), gripper=True)


def test_grip_monitor_debounces_contact():
    g = GripMonitor(threshold=0.5, steps=3)
    on, off = (1.0, 1.0), (1.0, 0.1)
    assert [g.update(on)["grip_held"] for _ in range(3)] == [False, False, True]
    assert not g.update(off)["grip_lost"] and not g.update(off)["grip_lost"]  # two-step flicker
    g.update(on)
    assert not g.update(off)["grip_lost"] and not g.update(off)["grip_lost"]
    state = g.update(off)
    assert state["grip_lost"] and not state["grip_held"] and not state["fingers_in_contact"]
    assert g.update(on)["grip_lost"]  # lost stays lost for the episode
    with pytest.raises(ValueError, match="grip_steps"):
        GripMonitor(0.5, steps=0)


def test_turn_reward_formula():
    t = TurnTask(goal_angle=math.radians(90), direction=-1)
    t.reset(0.0)
    assert t.progress(-math.radians(45)) == pytest.approx(0.5) and t.goal_handle_angle() == pytest.approx(-math.pi / 2)
    r, success, failed, _ = t.turn_step(-math.radians(9), grip_lost=False, out_of_area=False)  # 10 %: a new best
    assert r == pytest.approx(1 + 10 * 0.1) and not success and not failed
    r, *_ = t.turn_step(-math.radians(11), grip_lost=False, out_of_area=False)  # +2.2 % < 5 %: not counted
    assert r == 0.0
    r, success, failed, _ = t.turn_step(-math.radians(90), grip_lost=False, out_of_area=False)
    assert success and not failed and r == pytest.approx(1 + 10 * 0.9 + 10)
    t.reset(0.0)
    r, success, failed, _ = t.turn_step(-math.radians(30), grip_lost=True, out_of_area=False)
    assert (r, success, failed) == (t.grip_loss_penalty, False, True)
    assert TurnTask(direction=1).progress(0.3) > 0 > TurnTask(direction=-1).progress(0.3)
    with pytest.raises(ValueError, match="direction"):
        TurnTask(direction=0)


def test_reach_turn_reward_is_staged():
    t = ReachTurnTask()
    t.reset(0.0, distance=0.06)
    free, held = {"grip_held": False, "grip_lost": False}, {"grip_held": True, "grip_lost": False}
    r, *_ = t.step(0.05, 0.0, free, False)  # reach stage: potential-based, 100 per metre
    assert r == pytest.approx(1.0)
    r, *_ = t.step(0.052, 0.0, free, False)  # moving away costs what approaching earned
    assert r == pytest.approx(-0.2)
    r, success, failed, _ = t.step(0.002, 0.0, held, False)  # the grip holds: the grasp bonus
    assert r == pytest.approx(5.0 + t.grasp_bonus) and t.grasped and not (success or failed)
    r, *_ = t.step(0.002, -math.radians(45), held, False)  # then the turn pays as turn-valve
    assert r == pytest.approx(1 + 10 * 0.5)
    r, success, failed, _ = t.step(0.002, -math.radians(50), {"grip_held": False, "grip_lost": True}, False)
    assert (r, success, failed) == (t.turn.grip_loss_penalty, False, True)


def test_turn_valve_starts_gripping_and_opening_the_gripper_ends_it(make):
    env = make("turn-valve")
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    assert info["grip_held"] and info["fingers_in_contact"] and min(info["finger_forces"]) > 0.5
    assert obs[-1] == pytest.approx(-1 / 3, abs=1e-3)  # valve progress 0 on its (-1, 2) scale
    expert = make_expert(env)
    for _ in range(5):
        obs, reward, term, _, info = env.step(expert(obs, info))
        assert info["grip_held"] and not term
    assert info["progress"] > 0.1
    u.robot.set_gripper(GRIPPER_OPEN)  # mid-turn, the fingers let go
    for k in range(1, 6):
        obs, reward, term, _, info = env.step(expert(obs, info))
        if term:
            break
    assert term and info["grip_lost"] and not info["is_success"] and reward == u.task.grip_loss_penalty
    assert k == u.grip.steps  # debounced: the grip is lost after k steps without contact


def test_a_still_grip_holds(make):
    """Gazebo's fingers lost the handle even standing still (the thesis); these keep it."""
    env = make("turn-valve")
    u = env.unwrapped
    _, info = env.reset(seed=0)
    angle = u.valve.angle()
    for _ in range(100 * u.substeps):  # 100 env steps' worth of physics with nothing commanded
        u.client.stepSimulation()
    assert min(u.robot.finger_forces(u.valve.body, u.valve.joint)) > 0.5 and abs(u.valve.angle() - angle) < 1e-3


def test_the_valve_turns_only_through_the_grip(make):
    """No constraint ties the handle to the fingers: with the gripper open the same moves leave it."""
    env = make("turn-valve")
    u = env.unwrapped
    obs, info = env.reset(seed=0)
    u.robot.set_gripper(GRIPPER_OPEN)
    for _ in range(4):
        u.client.stepSimulation()
    angle = u.valve.angle()
    for _ in range(2):
        obs, *_ = env.step(3)  # lower joint3: the hand backs away from the handle
    assert abs(u.valve.angle() - angle) < 0.05
    assert u.client.getNumConstraints() == 0 and u.valve.body != u.robot.body  # two bodies, nothing joins them


@pytest.mark.parametrize("task", ["turn-valve", "reach-turn-valve"])
def test_sparse_reward_pays_only_the_goal(task, make):
    env = make(task, reward_mode="sparse")
    expert = make_expert(env)
    obs, info = env.reset(seed=2)
    rewards = []
    while True:
        obs, reward, term, trunc, info = env.step(expert(obs, info))
        rewards.append(reward)
        if term or trunc:
            break
    assert info["is_success"] and rewards[-1] == 1.0 and sum(rewards) == 1.0
    with pytest.raises(ValueError, match="reward_mode"):
        make(task, reward_mode="dense")


def test_reach_turn_expert_opens_reaches_closes_and_turns(make):
    env = make("reach-turn-valve")
    u = env.unwrapped
    expert = make_expert(env)
    obs, info = env.reset(seed=0)
    assert info["robot_state"][-1] == pytest.approx(GRIPPER_OPEN, abs=1e-4) and not info["grip_held"]
    commands = []
    while True:
        action = expert(obs, info)
        commands.append(u.command_of(action))
        obs, reward, term, trunc, info = env.step(action)
        if term or trunc:
            break
    commands = np.array(commands)
    closes = np.flatnonzero(commands[:, -1] < 0)
    assert info["is_success"] and len(closes) >= 1
    assert np.all(commands[: closes[0], -1] == 0) and np.abs(commands[: closes[0], :2]).sum() > 0  # reach first
    assert np.abs(commands[closes[-1] + 1:, :2]).sum() > 0  # then turn


def test_keyboard_recording_with_gripper_keys_opens_in_lerobot(tmp_path, make):
    env = make("reach-turn-valve")
    keys = tmp_path / "keys.txt"
    keys.write_text("u i f g j n")
    km = KeyMap.parse(env.unwrapped.active_joints, None, gripper=True)
    assert "gripper open g / close f" in km.help()
    stats = record(env, KeyboardCommands(FileKeySource(keys), km, 0.03),
                   DatasetWriter(tmp_path / "ds", "reach-turn-valve", env, {}), episodes=1)
    assert stats.saved == [0] and stats.frames == 5
    ds = open_dataset(tmp_path / "ds")
    assert ds.features["observation.state"]["names"] == ["joint2", "joint3", "gripper"]
    assert ds.features["action"]["names"] == ["joint2.delta", "joint3.delta", "gripper.command"]
    arrays = load_arrays(ds)
    np.testing.assert_allclose(arrays["action"], [[0.03, 0, 0], [0, 0.03, 0], [0, 0, -1], [0, 0, 1], [-0.03, 0, 0]],
                               atol=1e-7)
    opening = arrays["observation.state"][:, 2]
    assert opening[0] == pytest.approx(GRIPPER_OPEN, abs=1e-4) and opening[3] < opening[2]  # closed after f
    assert opening[4] > opening[3]  # opened again after g
    with pytest.raises(ValueError, match="twice"):
        KeyMap.parse((2, 3), "2=g/j", gripper=True)
    # the reach tasks have no gripper keys: f and g do nothing there
    assert KeyMap.parse((2, 3), None).lookup("f") is None


def test_bc_then_finetune_on_reach_turn_valve(expert_dataset, tmp_path, run_cli):
    root = expert_dataset("reach-turn-valve", 3, variant="random")
    bc = run_cli("bc", "--dataset", str(root), "--task", "reach-turn-valve", "--out", str(tmp_path / "bc"), "--epochs", "3",
                 "--eval-episodes", "2")
    assert bc.returncode == 0, bc.stderr
    ft = run_cli("finetune", "--task", "reach-turn-valve", "--init", str(tmp_path / "bc"), "--timesteps", "256",
                 "--env-kwargs", '{"reward_mode": "sparse"}', "--n-steps", "128", "--eval-freq", "128",
                 "--eval-episodes", "2", "--n-envs", "1", "--out", str(tmp_path / "ft"))
    assert ft.returncode == 0, ft.stderr
    assert (tmp_path / "ft" / "ppo.zip").exists()
    ev = run_cli("eval", str(tmp_path / "ft"), "--task", "reach-turn-valve", "--episodes", "2")
    assert ev.returncode == 0 and "deterministic" in ev.stdout, ev.stderr


def test_only_the_grasp_tasks_carry_the_pinch_frame(make):
    """The pinch frame sits where the kinematics put it, and the reach and push arms do not carry it
    (a frame is a link with mass to PyBullet: it would change their dynamics)."""
    from bc2rl.envs.kinematics import arm_geometry, planar_points

    env = make("turn-valve")
    u = env.unwrapped
    env.reset(seed=1)
    q = u.robot.joint_positions()
    np.testing.assert_allclose(u.robot.pinch_position()[[0, 2]], planar_points(q[1:4], hand=arm_geometry().pinch)[-1],
                               atol=1e-6)
    reach = make("reach-valve").unwrapped
    assert reach.robot.pinch_link is None
    assert u.client.getNumJoints(u.robot.body) == reach.client.getNumJoints(reach.robot.body) + 1
