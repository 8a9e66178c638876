"""The real-arm stack end to end on the emulated servo bus: dynamixel-sdk → pty → emulator → PyBullet."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bc2rl.hardware.emulated_arm import EmulatorHands as _Hands
from bc2rl.hardware.setup import SetupError, load_setup, parse_setup

pytestmark = pytest.mark.xdist_group("emulated_arm")  # one emulator per worker, shared by the module

runner = CliRunner()
TESTS_LATENCY = 50


def _write_setup(path: Path, port: str, cal: Path, **arm) -> Path:
    import yaml

    # The emulator answers from this process's threads, which share the interpreter with the SDK's busy
    # wait: the latency allowance (100 ms timeouts) keeps a loaded machine from missing answers.
    path.write_text(yaml.safe_dump({"arm": {"port": port, "calibration_dir": str(cal), "latency_timer_ms": TESTS_LATENCY,
                                            **arm}}))
    return path


@pytest.mark.parametrize("data, key", [
    ({"arm": {"baudrate": 12345}}, "arm.baudrate"),
    ({"arm": {"ids": {"joint1": 11, "joint2": 11, "joint3": 13, "joint4": 14, "gripper": 15}}}, "arm.ids"),
    ({"arm": {"speed": 1}}, "arm.speed"),
    ({"valve": {"axle": [2.0, 0.1]}}, "valve.axle"),
    ({"valve": {"sensor": {"type": "serial", "port": "/dev/ttyACM0"}}}, "valve.sensor.calibration"),
    ({"valve": {"sensor": {"type": "dynamixel", "id": 12}}}, "valve.sensor.id"),
    ({"valve": {"handle_length": "long"}}, "valve.handle_length"),
])
def test_setup_file_refuses_bad_values_in_one_line(data, key):
    with pytest.raises(SetupError) as e:
        parse_setup(data)
    assert str(e.value).startswith(f"setup {key}:") and "\n" not in str(e.value)


def test_setup_file_yaml_and_port(tmp_path):
    from bc2rl.hardware.setup import setup_template

    f = tmp_path / "omx.yaml"
    f.write_text(setup_template("/dev/ttyACM0"))
    s = load_setup(f)
    assert s.arm.port == "/dev/ttyACM0" and s.arm.ids["gripper"] == 15 and s.valve.sensor.type == "none"
    assert load_setup("/dev/ttyUSB3").arm.port == "/dev/ttyUSB3"
    with pytest.raises(SetupError, match="robot init"):
        load_setup(tmp_path / "missing.yaml")


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """The emulated arm (reach-valve physics) and a calibrated setup file pointing at it."""
    from bc2rl.hardware.emulated_arm import EmulatedSetup

    root = tmp_path_factory.mktemp("rig")
    setup_file = _write_setup(root / "omx.yaml", str(root / "omx"), root / "cal")
    setup = load_setup(setup_file)
    emu = EmulatedSetup(setup, task="reach-valve", link=str(root / "omx"))
    emu.start()
    emu.calibrate(setup)
    yield {"emu": emu, "setup": setup, "file": setup_file, "root": root}
    emu.close()


def test_robot_check_passes_on_the_emulated_arm(rig):
    from bc2rl.cli import app

    result = runner.invoke(app, ["robot", "check", str(rig["file"])])
    assert result.exit_code == 0, result.output
    assert "every servo answers" in result.output and "1020" in result.output


@pytest.mark.parametrize("fault, expected", [
    ("missing", "servo ID 13 (joint3) does not answer"),
    ("model", "servo ID 12 (joint2) is model 1060"),
    ("baud", "but IDs 11, 12, 13, 14, 15 answer at 1000000"),
])
def test_robot_check_names_the_faulty_servo(tmp_path, fault, expected):
    from bc2rl.cli import app
    from bc2rl.hardware.emulator import EmulatedServo, ServoBusEmulator

    servos = [EmulatedServo(i, model_number=1060 if (fault == "model" and i == 12) else 1020) for i in range(11, 16)]
    with ServoBusEmulator(servos, link=tmp_path / "bus") as bus:
        if fault == "missing":
            bus.remove(13)
        setup = _write_setup(tmp_path / "s.yaml", str(tmp_path / "bus"), tmp_path / "cal",
                             **({"baudrate": 57600} if fault == "baud" else {}))
        result = runner.invoke(app, ["robot", "check", str(setup)])
    assert result.exit_code == 1
    assert expected in " ".join(result.output.split())


def test_connect_refuses_an_unverified_calibration(rig, tmp_path):
    from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
    from bc2rl.hardware.openmanipulator_x import OpenManipulatorX, RobotFault

    robot = OpenManipulatorX(OpenManipulatorXConfig.from_setup(rig["setup"].arm, calibration_dir=tmp_path))
    robot.connect(calibrate=False)  # as lerobot-calibrate connects, before it calibrates
    try:
        goal = rig["emu"].servo("joint2").get("Goal_Position")
        with pytest.raises(RobotFault, match="is missing: run `lerobot-calibrate --robot.type=openmanipulator_x"):
            robot.send_action({"joint2.pos": 0.1})
        assert rig["emu"].servo("joint2").get("Goal_Position") == goal  # nothing was sent
    finally:
        robot.disconnect()
    with pytest.raises(RobotFault, match="is missing"):
        from bc2rl.hardware import make_real_env
        from bc2rl.hardware.setup import parse_setup

        make_real_env("reach-valve", parse_setup({"arm": {"port": rig["setup"].arm.port, "calibration_dir": str(tmp_path),
                                                          "latency_timer_ms": TESTS_LATENCY}}), _Hands(rig["emu"]))


def _calibrated_env(task: str, setup, emu):
    """The task's env on an emulated arm of its own, calibrated there (the operator confirms the angles)."""
    import builtins

    from bc2rl.hardware import make_real_env

    answer, builtins.input = builtins.input, lambda *a: "y"
    try:
        return make_real_env(task, setup, _Hands(emu), calibrate=True)
    finally:
        builtins.input = answer


def test_bc_policy_scores_on_the_emulated_arm_what_it_scores_in_sim(rig, expert_dataset, tmp_path):
    from bc2rl.bc.trainer import BCConfig, load_bc, run_bc
    from bc2rl.hardware import make_real_env
    from bc2rl.policy.evaluation import evaluate

    run_bc(expert_dataset("reach-valve", 6), "reach-valve", tmp_path / "bc", BCConfig(epochs=30, seed=0, eval_episodes=2))
    policy, meta = load_bc(tmp_path / "bc")
    sim = evaluate(policy, "reach-valve", meta["env_kwargs"], 4, modes=("deterministic",), seed=0)["deterministic"]
    env = make_real_env("reach-valve", rig["setup"], _Hands(rig["emu"]), env_kwargs=meta["env_kwargs"])
    try:
        real = evaluate(policy, "reach-valve", meta["env_kwargs"], 4, modes=("deterministic",), env=env,
                        seed=0)["deterministic"]
        assert env.unwrapped.world.name == "real" and env.unwrapped.world.settle_times
    finally:
        env.close()
    assert real["success_rate"] == sim["success_rate"]
    assert abs(real["mean_length"] - sim["mean_length"]) <= 2

    from bc2rl.cli import app

    keys = tmp_path / "keys.txt"
    keys.write_text("enter n")  # the operator confirms the valve, and judges the episode a failure
    result = runner.invoke(app, ["eval", str(tmp_path / "bc"), "--robot", str(rig["file"]), "--episodes", "1",
                                 "--seed", "0", "--keys-file", str(keys)])
    assert result.exit_code == 0, result.output
    assert "on the real arm" in result.output and "stochastic" not in result.output
    assert "0.0%" in result.output  # the operator's verdict, not the env's (the policy succeeds from seed 0)

    keys.write_text("enter . u . n")  # correcting the policy on the arm: the valve, policy, takeover, policy, save
    result = runner.invoke(app, ["record", "--task", "reach-valve", "--dataset", str(tmp_path / "corr"), "--episodes",
                                 "1", "--policy", str(tmp_path / "bc"), "--keys-file", str(keys), "--no-display",
                                 "--robot", str(rig["file"])])
    assert result.exit_code == 0, result.output
    from bc2rl.datasets.lerobot_io import load_arrays, open_dataset

    assert load_arrays(open_dataset(tmp_path / "corr"))["is_intervention"].tolist() == [False, True, False]


def test_record_two_episodes_on_the_emulated_arm(rig, tmp_path):
    from bc2rl.cli import app
    from bc2rl.datasets.lerobot_io import DatasetError, DatasetWriter, open_dataset, read_sidecar
    from bc2rl.envs import make_env

    keys = tmp_path / "keys.txt"
    keys.write_text("enter u i i n enter k j n")  # per episode: confirm the valve, three moves, save
    out = tmp_path / "real"
    result = runner.invoke(app, ["record", "--task", "reach-valve", "--dataset", str(out), "--episodes", "2",
                                 "--keys-file", str(keys), "--no-display", "--robot", str(rig["file"])])
    assert result.exit_code == 0, result.output
    ds = open_dataset(out)
    assert ds.num_episodes == 2 and ds.meta.robot_type == "openmanipulator_x"
    assert read_sidecar(out)["world"] == "real"
    keys.write_text("enter")
    replayed = runner.invoke(app, ["datasets", "replay", str(out), "--episode", "1", "--robot", str(rig["file"]),
                                   "--keys-file", str(keys)])
    assert replayed.exit_code in (0, 1) and "max joint error" in replayed.output, replayed.output
    in_sim = runner.invoke(app, ["datasets", "replay", str(out), "--episode", "1"])  # the gap to the simulation
    assert in_sim.exit_code in (0, 1) and "frames" in in_sim.output, in_sim.output
    assert in_sim.exit_code == 0 or "deviation per step" in in_sim.output
    env = make_env("reach-valve")
    try:
        with pytest.raises(DatasetError, match="recorded on the real arm"):
            DatasetWriter(out, "reach-valve", env, read_sidecar(out)["env_kwargs"], resume=True)
    finally:
        env.close()


def test_the_arm_env_reads_a_servo_resting_off_its_goal_as_at_rest_unless_told_otherwise(rig):
    from bc2rl.hardware import ARM_ENV_DEFAULTS, make_real_env

    for given, deadband, rule in [(None, ARM_ENV_DEFAULTS["target_lag_deadband"], "still"),
                                  ({"target_lag_deadband": 0.0, "settle": "moving"}, 0.0, "moving"),
                                  ({"actuator": "omx"}, 0.0, "moving")]:  # trained with the servo model: as trained
        env = make_real_env("reach-valve", rig["setup"], _Hands(rig["emu"]), "random", env_kwargs=given)
        try:
            u = env.unwrapped
            assert (u.obs_layout.lag_deadband, u.world.settler.rule) == (deadband, rule)
            assert u.spec.kwargs.get("target_lag_deadband", 0.0) == deadband  # what a recording on the arm records
        finally:
            env.close()


def test_a_policy_trained_with_the_simulated_camera_runs_on_the_arm_with_the_setup_s_sensor(rig):
    from bc2rl.hardware import make_real_env

    env = make_real_env("reach-valve", rig["setup"], _Hands(rig["emu"]), "random", env_kwargs={"valve_camera": True})
    try:  # the simulated camera is dropped: the arm's valve is read by its setup's sensor
        assert env.unwrapped.world.name == "real" and "valve_camera" not in (env.unwrapped.spec.kwargs or {})
    finally:
        env.close()


def test_an_unplugged_adapter_is_one_fault_and_the_clean_up_never_raises(tmp_path):
    from bc2rl.hardware import make_real_env
    from bc2rl.hardware.emulated_arm import EmulatedSetup
    from bc2rl.hardware.openmanipulator_x import RobotFault

    setup = load_setup(_write_setup(tmp_path / "omx.yaml", str(tmp_path / "omx"), tmp_path / "cal"))
    emu = EmulatedSetup(setup, task="reach-valve", link=str(tmp_path / "omx"))
    emu.start()
    emu.calibrate(setup)
    env = make_real_env("reach-valve", setup, _Hands(emu))
    try:
        env.reset(seed=0)
        env.step(0)
        emu.close()  # the port vanishes with its adapter: dynamixel-sdk's termios calls fail with EIO
        with pytest.raises(RobotFault, match=f"the port {tmp_path / 'omx'} is gone .*Plug it back in"):
            env.step(0)
    finally:
        env.close()  # holds where it can, closes what is left: never a traceback
        emu.close()
    assert not env.unwrapped.world.robot.is_connected


def test_faults_on_the_emulated_arm(rig, tmp_path):
    """A command out of the work area is refused with nothing sent; a hardware error and a servo that
    stops answering end the episode with a one-line fault; the other servos keep their torque."""
    from bc2rl.hardware import make_real_env
    from bc2rl.hardware.openmanipulator_x import RobotFault

    emu = rig["emu"]
    env = make_real_env("reach-valve", rig["setup"], _Hands(emu))
    u = env.unwrapped
    try:
        env.reset(seed=0)
        joint2 = emu.servo("joint2")
        goal = joint2.get("Goal_Position")
        down = u.world.targets.copy()
        down[1], down[2] = 1.4, 1.3  # the tool point under the plate
        u.world.command(down)
        assert u.world.settle()["refused"] == "the tool point would leave the work area"
        assert joint2.get("Goal_Position") == goal  # nothing was sent

        emu.servo("joint3").set_hardware_error(0x20)
        with pytest.raises(RobotFault, match=r"servo 13 \(joint3\) reports overload"):
            env.step(0)
        emu.servo("joint3").set("Hardware_Error_Status", 0)
        emu.servo("joint3").set("Torque_Enable", 1)

        emu.servo("joint4").silent = True
        with pytest.raises(RobotFault, match="stopped answering"):
            env.step(0)
        assert joint2.get("Torque_Enable") == 1  # the arm holds: nothing dropped
    finally:
        emu.servo("joint4").silent = False
        env.close()
    assert emu.servo("joint2").get("Torque_Enable") == 1  # disconnect holds too


def test_a_servo_lost_mid_recording_keeps_the_dataset(rig, tmp_path):
    """joint3 drops off the bus during the second episode: one line, exit 1, the first episode on
    disk and readable, the other servos holding."""
    from bc2rl.cli import app
    from bc2rl.datasets.lerobot_io import open_dataset

    emu, plant = rig["emu"], rig["emu"].bus.plant
    writes = []

    class LoseJoint3:  # the plant, until joint3 has taken its 30th write after the first episode
        def on_write(self, servo, address, data):
            plant.on_write(servo, address, data)
            writes.append(servo.id)
            if (out / "meta" / "info.json").exists() and writes.count(13) > 30:
                emu.servo("joint3").silent = True

        def before_read(self, servos):
            plant.before_read(servos)

    keys = tmp_path / "keys.txt"
    keys.write_text("enter u n enter " + "i k " * 20 + "n")
    out = tmp_path / "ds"
    emu.bus.plant = LoseJoint3()
    try:
        result = runner.invoke(app, ["record", "--task", "reach-valve", "--dataset", str(out), "--episodes", "2",
                                     "--keys-file", str(keys), "--no-display", "--robot", str(rig["file"])])
    finally:
        emu.bus.plant = plant
        emu.servo("joint3").silent = False
    assert result.exit_code == 1
    assert "stopped: the servos on" in result.output and "stopped answering" in result.output
    assert open_dataset(out).num_episodes == 1
    assert all(emu.servo(m).get("Torque_Enable") == 1 for m in ("joint1", "joint2", "joint4"))


def test_commands_beyond_the_limits(rig):
    """The driver clamps to the URDF's limits and the step cap, and refuses a non-finite value with nothing sent."""
    from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
    from bc2rl.hardware.openmanipulator_x import OpenManipulatorX, ticks_to_rad

    robot = OpenManipulatorX(OpenManipulatorXConfig.from_setup(rig["setup"].arm))
    robot.connect(calibrate=False)
    try:
        present = robot.present_positions()
        sent = robot.send_action({"joint2.pos": 9.0, "joint3.pos": -9.0})
        assert sent["joint2.pos"] == pytest.approx(present["joint2"] + 0.1)  # the step cap
        assert sent["joint3.pos"] == pytest.approx(present["joint3"] - 0.1)
        robot.config.max_relative_target = None
        sent = robot.send_action({"joint2.pos": 9.0})
        assert sent["joint2.pos"] == 1.5  # the URDF's limit
        robot.present_positions()  # a read's answer comes after the emulator has taken the (unanswered) sync write
        assert ticks_to_rad(rig["emu"].servo("joint2").get("Goal_Position")) == pytest.approx(1.5, abs=0.002)
        goal = rig["emu"].servo("joint4").get("Goal_Position")
        with pytest.raises(ValueError, match="not a finite position, nothing sent"):
            robot.send_action({"joint4.pos": float("nan")})
        robot.present_positions()
        assert rig["emu"].servo("joint4").get("Goal_Position") == goal
    finally:
        robot.config.max_relative_target = 0.1
        robot.hold()
        robot.disconnect()


def test_valve_encoder_on_its_own_bus(tmp_path):
    from bc2rl.hardware.emulator import EmulatedServo, ServoBusEmulator
    from bc2rl.hardware.valve_sensor import DynamixelEncoder, SensorFault

    encoder = EmulatedServo(21, position=2048 - 512)
    with ServoBusEmulator([encoder], link=tmp_path / "valve") as bus:
        setup = parse_setup({"valve": {"sensor": {"type": "dynamixel", "id": 21, "port": str(tmp_path / "valve"),
                                                  "direction": -1}}})
        sensor = DynamixelEncoder(setup.valve.sensor)
        try:
            assert sensor.angle() == pytest.approx(math.pi / 4)  # a quarter of a half turn, direction reversed
            assert encoder.get("Torque_Enable") == 0
            encoder.silent = True
            with pytest.raises(SensorFault, match="stopped answering"):
                sensor.angle()
        finally:
            sensor.close()
        assert bus.port


def test_ctrl_c_mid_episode_keeps_the_dataset(rig, tmp_path):
    from bc2rl.datasets.lerobot_io import DatasetWriter, open_dataset
    from bc2rl.hardware import make_real_env
    from bc2rl.teleop.recorder import CommandSource, record

    class Interrupting(CommandSource):
        def __init__(self):
            self.n = 0

        def next(self, obs, info):
            self.n += 1
            if self.n == 3:
                return "end"
            if self.n == 5:
                raise KeyboardInterrupt
            return np.array([0.03, 0.0], dtype=np.float32)

    env = make_real_env("reach-valve", rig["setup"], _Hands(rig["emu"]))
    try:
        writer = DatasetWriter(tmp_path / "ds", "reach-valve", env, {})
        with pytest.raises(KeyboardInterrupt):
            record(env, Interrupting(), writer, 3)
    finally:
        env.close()
    ds = open_dataset(tmp_path / "ds")
    assert ds.num_episodes == 1 and len(ds) == 2
    assert rig["emu"].servo("joint2").get("Torque_Enable") == 1  # interrupted, the arm holds


def test_lerobot_scripts_drive_the_emulated_arm(rig, tmp_path, monkeypatch, lerobot_scripts):
    """LeRobot's own calibrate, teleoperate, record and replay find bc2rl's robot and keyboard (the
    plugin make installs) and drive the arm; the keys' increments start from the present pose."""
    import builtins

    from lerobot.scripts import lerobot_calibrate, lerobot_record, lerobot_replay, lerobot_teleoperate

    from bc2rl.datasets.lerobot_io import open_dataset

    keys = tmp_path / "keys.txt"
    keys.write_text("u u i")
    s = rig["setup"].arm
    robot = ["--robot.type=openmanipulator_x", f"--robot.port={s.port}", f"--robot.id={s.id}",
             f"--robot.calibration_dir={s.calibration_dir}", f"--robot.latency_timer_ms={TESTS_LATENCY}"]
    teleop = ["--teleop.type=joint_keyboard", "--teleop.source=file", f"--teleop.keys_file={keys}"]
    monkeypatch.setattr(builtins, "input", lambda *a: "y")
    for script, args in ((lerobot_calibrate, robot),
                         (lerobot_teleoperate, robot + teleop + ["--teleop_time_s=0.3", "--fps=20"]),
                         (lerobot_record, robot + teleop + [
                             "--dataset.repo_id=local/lr", f"--dataset.root={tmp_path / 'lr'}",
                             "--dataset.num_episodes=1", "--dataset.episode_time_s=1", "--dataset.reset_time_s=0",
                             "--dataset.fps=10", "--dataset.single_task=reach the valve", "--dataset.push_to_hub=false",
                             "--display_data=false", "--play_sounds=false"]),
                         (lerobot_replay, robot + ["--dataset.repo_id=local/lr", f"--dataset.root={tmp_path / 'lr'}",
                                                   "--dataset.episode=0", "--play_sounds=false"])):
        monkeypatch.setattr(sys, "argv", [script.__name__] + args)
        script.main()
    info = json.loads((tmp_path / "lr" / "meta" / "info.json").read_text())
    assert info["robot_type"] == "openmanipulator_x" and info["total_frames"] >= 5
    actions = np.asarray(open_dataset(tmp_path / "lr").hf_dataset["action"])
    present = np.asarray(open_dataset(tmp_path / "lr").hf_dataset["observation.state"])[0]
    assert actions[-1][1] - present[1] == pytest.approx(0.06, abs=0.01)  # u u: joint2 twice 0.03 from where it was
    assert actions[-1][2] - present[2] == pytest.approx(0.03, abs=0.01)  # i: joint3 once


def test_turn_valve_grip_and_valve_encoder_on_the_emulated_arm(tmp_path):
    """The grip is read from the gripper's stalled close, the valve from a Dynamixel encoder on the
    arm's bus: the scripted expert turns the emulated valve as it turns the simulated one."""
    from bc2rl.envs.experts import make_expert
    from bc2rl.hardware.emulated_arm import EmulatedSetup

    setup = parse_setup({"arm": {"port": str(tmp_path / "omx"), "calibration_dir": str(tmp_path / "cal"),
                                 "latency_timer_ms": TESTS_LATENCY}, "valve": {"sensor": {"type": "dynamixel", "id": 21}}})
    with EmulatedSetup(setup, task="turn-valve", link=str(tmp_path / "omx")) as emu:
        env = _calibrated_env("turn-valve", setup, emu)
        try:
            u = env.unwrapped  # a grasp task: the simulator's settings, not the real arm's reach defaults
            assert (u.obs_layout.lag_deadband, u.world.settler.rule) == (0.0, "moving")
            expert = make_expert(env)
            obs, info = env.reset(seed=0)
            assert info["grip_held"]
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(expert(obs, info))
                done = terminated or truncated
            assert info["is_success"] and info["grip_held"] and not info["grip_lost"]
            assert info["valve_angle"] == pytest.approx(emu.arm.world.valve_angle(), abs=0.05)  # it turns on meanwhile
            assert info["valve_angle"] < -math.radians(85)  # turned toward the arm
        finally:
            env.close()


def test_turn_valve_read_by_a_camera_on_the_emulated_arm_and_its_frames_recorded(tmp_path):
    """The emulator renders the setup's markers and serves the frames as LeRobot's ZMQ camera reads them;
    the camera sensor reads the valve from them, the scripted expert turns it as with an encoder, and
    `record --robot --camera` stores the camera's frames beside the state."""
    import socket

    import yaml

    from bc2rl.cli import app
    from bc2rl.datasets.lerobot_io import open_dataset
    from bc2rl.envs.experts import make_expert
    from bc2rl.envs.markers import CameraModel
    from bc2rl.hardware.emulated_arm import EmulatedSetup

    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    k = CameraModel.from_fov(640, 480)
    setup_file = _write_setup(tmp_path / "omx.yaml", str(tmp_path / "omx"), tmp_path / "cal")
    data = yaml.safe_load(setup_file.read_text())
    data["valve"] = {"sensor": {"type": "camera", "camera": f"zmq://127.0.0.1:{port}",
                                "intrinsics": [k.fx, k.fy, k.cx, k.cy], "timeout": 2.0}}
    setup_file.write_text(yaml.safe_dump(data))
    setup = load_setup(setup_file)
    with EmulatedSetup(setup, task="turn-valve", link=str(tmp_path / "omx")) as emu:
        emu.calibrate(setup)
        keys = tmp_path / "keys.txt"
        keys.write_text("enter i i n")  # the valve upright as the emulator starts: confirm it, two moves, save
        out = tmp_path / "with_camera"
        result = runner.invoke(app, ["record", "--task", "turn-valve", "--dataset", str(out), "--episodes", "1",
                                     "--keys-file", str(keys), "--no-display", "--robot", str(setup_file),
                                     "--camera", "--camera-size", "64"])
        assert result.exit_code == 0, result.output
        env = _calibrated_env("turn-valve", setup, emu)
        try:
            expert = make_expert(env)
            obs, info = env.reset(seed=0)  # the valve still at the start: the reading is the valve's
            assert abs(math.degrees(info["valve_angle"] - emu.arm.world.valve_angle())) < 1.0
            done = False
            while not done:
                obs, _, terminated, truncated, info = env.step(expert(obs, info))
                done = terminated or truncated
            assert info["is_success"] and emu.camera.frames > 10
            # the turning valve's frames lag it (a frame period, the transport, the reading): once it is still,
            # the reading is the valve's, its turn followed past ±180° where it goes there
            sensor, before = env.unwrapped.world.sensor, math.inf
            for _ in range(40):
                time.sleep(0.1)
                with emu.arm.lock:
                    now = emu.arm.world.valve_angle()
                if abs(now - before) < 1e-3:
                    break
                before = now
            time.sleep(0.4)
            assert abs(math.degrees(sensor.angle() - now)) < 1.0
        finally:
            env.close()
    ds = open_dataset(out)
    assert tuple(ds.meta.features["observation.images.front"]["shape"]) == (64, 64, 3) and ds.meta.total_frames >= 2


def test_a_bus_answering_at_30_ms(tmp_path):
    """Servos answering 30 ms late (near dynamixel-sdk's 34 ms timeout): with the setup's latency
    allowance the session runs, each step's settle time taking the bus's delay."""
    from bc2rl.hardware.emulated_arm import EmulatedSetup

    setup = parse_setup({"arm": {"port": str(tmp_path / "omx"), "calibration_dir": str(tmp_path / "cal"),
                                 "latency_timer_ms": TESTS_LATENCY}})

    with EmulatedSetup(setup, link=str(tmp_path / "omx"), response_delay=0.03) as emu:
        env = _calibrated_env("reach-valve", setup, emu)
        try:
            world = env.unwrapped.world
            for _ in range(2):
                world.command(world.joint_positions() + np.array([0.0, -0.03, 0.0, 0.0]))
                settled = world.settle()
                assert settled["settle_time"] >= 0.03, settled  # at least one read of the Moving flags
            assert world.joint_positions()[1] == pytest.approx(emu.arm.world.joint_positions()[1], abs=0.005)
        finally:
            env.close()


def test_emergency_stop_key_holds_the_arm_and_keeps_the_dataset(rig, tmp_path):
    from bc2rl.cli import app
    from bc2rl.datasets.lerobot_io import open_dataset

    keys = tmp_path / "keys.txt"
    keys.write_text("enter u n enter u space u")
    out = tmp_path / "ds"
    result = runner.invoke(app, ["record", "--task", "reach-valve", "--dataset", str(out), "--episodes", "3",
                                 "--keys-file", str(keys), "--no-display", "--robot", str(rig["file"])])
    assert result.exit_code == 1
    assert "emergency stop: the arm holds where it is" in " ".join(result.output.split())
    assert open_dataset(out).num_episodes == 1
    assert rig["emu"].servo("joint2").get("Torque_Enable") == 1


def test_serial_line_valve_sensor(tmp_path):
    """A microcontroller's lines ("A <raw>"), two reference points, and a silent sensor's fault."""
    import os
    import pty
    import time
    import tty

    from bc2rl.hardware.valve_sensor import SensorFault, SerialLineSensor, parse_line

    assert parse_line("A 512") == 512 and parse_line("853\r") == 853 and parse_line("hello") is None
    master, slave = pty.openpty()
    tty.setraw(slave)
    setup = parse_setup({"valve": {"sensor": {"type": "serial", "port": os.ttyname(slave), "baudrate": 115200,
                                              "calibration": [[512, 0.0], [853, 60.0]], "timeout": 0.2}}})
    sensor = SerialLineSensor(setup.valve.sensor)
    try:
        os.write(master, b"garbage\nA 682.5\n")
        time.sleep(0.1)
        assert math.degrees(sensor.angle()) == pytest.approx(30.0)
        time.sleep(0.3)
        with pytest.raises(SensorFault, match="sent no good reading for 0.2 s"):
            sensor.angle()
    finally:
        sensor.close()
        os.close(master)
        os.close(slave)


def test_robot_identify_records_excitation_episodes_on_the_emulated_arm(rig, tmp_path):
    from bc2rl.cli import app
    from bc2rl.datasets.lerobot_io import load_arrays, open_dataset, read_sidecar
    from bc2rl.teleop.excitation import IDENTIFY_DELTA, excitation

    keys = tmp_path / "keys.txt"
    keys.write_text("enter")  # the operator confirms the valve
    result = runner.invoke(app, ["robot", "identify", str(rig["file"]), "--out", str(tmp_path / "exc"), "--episodes", "1",
                                 "--keys-file", str(keys), "--no-display"])
    assert result.exit_code == 0, result.output
    sidecar = read_sidecar(tmp_path / "exc")
    assert sidecar["world"] == "real" and sidecar["source"]["source"] == "excitation"
    assert sidecar["env_kwargs"]["continuous"] and sidecar["env_kwargs"]["delta"] == IDENTIFY_DELTA
    actions = load_arrays(open_dataset(tmp_path / "exc"))["action"]
    joint, _, units = excitation(0, 2)
    assert np.allclose(actions[:, joint], np.array(units) * IDENTIFY_DELTA, atol=1e-6)


def test_identify_sysid_train_and_eval_on_the_omx_emulator(tmp_path):
    """The sim-to-real workflow of docs/REAL.md end to end on an emulated arm with the servo model, at
    toy budgets: identify on the arm, fit, train in the fitted simulator, evaluate on the arm."""
    import json

    from bc2rl.cli import app
    from bc2rl.envs.actuator import reality_options
    from bc2rl.hardware.emulated_arm import EmulatedSetup

    setup_file = _write_setup(tmp_path / "omx.yaml", str(tmp_path / "omx"), tmp_path / "cal")
    setup = load_setup(setup_file)
    keys = tmp_path / "keys.txt"
    with EmulatedSetup(setup, task="reach-valve", link=str(tmp_path / "omx"), reality=reality_options("omx", 1)) as emu:
        _calibrated_env("reach-valve", setup, emu).close()
        keys.write_text("enter")
        result = runner.invoke(app, ["robot", "identify", str(setup_file), "--out", str(tmp_path / "exc"),
                                     "--episodes", "1", "--keys-file", str(keys), "--no-display"])
        assert result.exit_code == 0, result.output
        result = runner.invoke(app, ["sysid", str(tmp_path / "exc"), "--out", str(tmp_path / "arm.json"), "--budget",
                                     "20", "--param", "gain_scale", "--workers", "1"])
        assert result.exit_code == 0, result.output
        result = runner.invoke(app, ["train", "--task", "reach-valve", "--timesteps", "256", "--env-kwargs",
                                     f"@{tmp_path / 'arm.json'}", "--out", str(tmp_path / "ppo"), "--eval-freq", "256",
                                     "--eval-episodes", "1"])
        assert result.exit_code == 0, result.output
        recorded = json.loads((tmp_path / "ppo" / "config.json").read_text())
        assert recorded["env_kwargs"]["actuator"] == json.loads((tmp_path / "arm.json").read_text())["actuator"]
        keys.write_text("enter n")  # the operator sets the valve, then judges the episode
        result = runner.invoke(app, ["eval", str(tmp_path / "ppo"), "--robot", str(setup_file), "--episodes", "1",
                                     "--keys-file", str(keys)])
        assert result.exit_code == 0, result.output
        assert "on the real arm" in result.output


def test_the_reset_reaches_its_start_on_an_arm_that_settles_short(tmp_path):
    """Each move of the reset is capped at max_step from where the arm reads, and a loaded servo settles short
    of its goal: the reset moves on until the start itself is the servos' goal, as the simulated reset does."""
    from bc2rl.envs.actuator import reality_options
    from bc2rl.hardware.emulated_arm import EmulatedSetup

    setup = load_setup(_write_setup(tmp_path / "omx.yaml", str(tmp_path / "omx"), tmp_path / "cal"))
    with EmulatedSetup(setup, task="reach-valve", link=str(tmp_path / "omx"), reality=reality_options("omx")) as emu:
        env = _calibrated_env("reach-valve", setup, emu)
        world, starts = env.unwrapped.world, []
        reset = world.reset
        world.reset = lambda config, q0, *a, **k: (starts.append(np.asarray(q0)), reset(config, q0, *a, **k))[1]
        try:
            for seed in (3, 7):
                env.reset(seed=seed)
                assert np.array_equal(world.targets, starts[-1])
                assert np.max(np.abs(world.joint_positions() - starts[-1])) < 0.05  # sagging, near it
                env.step(0)
        finally:
            env.close()


def test_a_stale_answer_of_another_length_is_retried_not_a_traceback(rig, monkeypatch):
    """A late answer left on the line can be another register's, shorter than the read expects:
    dynamixel-sdk's getData then raises IndexError. The driver drops the line's bytes and reads again."""
    from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
    from bc2rl.hardware.openmanipulator_x import OpenManipulatorX, RobotFault

    robot = OpenManipulatorX(OpenManipulatorXConfig.from_setup(rig["setup"].arm))
    robot.connect(calibrate=False)
    try:
        real, calls = robot.bus.sync_read, []

        def stale_once(*args, **kwargs):
            calls.append(args)
            if len(calls) == 1:
                raise IndexError("list index out of range")
            return real(*args, **kwargs)

        monkeypatch.setattr(robot.bus, "sync_read", stale_once)
        assert set(robot.present_positions()) >= {"joint1", "gripper"} and len(calls) == 2
        monkeypatch.setattr(robot.bus, "sync_read", lambda *a, **k: (_ for _ in ()).throw(IndexError("out of range")))
        with pytest.raises(RobotFault, match="an answer of the wrong length"):
            robot.present_positions()
    finally:
        monkeypatch.undo()
        robot.disconnect()
