"""The servo model (bc2rl.envs.actuator) against the XM430's documented behaviour, in the simulated
world and behind the emulated bus, and its env options."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bc2rl.envs.actuator import (PROFILE_ONGOING, PROFILE_TRAPEZOIDAL, PROFILE_TRIANGULAR, TICKS_PER_RAD,
                                 ActuatorParams, ServoChain, ServoSettings, profile_timing, reality_options)

DT = 1 / 240


def _run(chain: ServoChain, seconds: float, load: float = 0.0) -> list[tuple[float, np.ndarray, np.ndarray, np.ndarray]]:
    """Step ``chain`` against an ideal, unloaded link (it goes where the chain puts it): (time, joint, motor, moving)."""
    out = []
    x, v = chain.x.copy(), np.zeros(chain.n)
    for _ in range(int(round(seconds / DT))):
        x, v = chain.step(DT, x, v, np.full(chain.n, load))
        out.append((chain.time, x.copy(), chain.theta.copy(), chain.moving()))
    return out


def test_profile_timing_follows_the_registers():
    time_based = ServoSettings(profile_velocity=100, profile_acceleration=20)
    assert profile_timing(0.1, time_based) == (0.1, 0.02, PROFILE_TRAPEZOIDAL)
    # Profile Acceleration is capped at half of Profile Velocity: ROBOTIS's 20 / 10 is a triangle
    assert profile_timing(0.03, ServoSettings()) == (0.02, 0.01, PROFILE_TRIANGULAR)
    assert profile_timing(0.03, ServoSettings(profile_velocity=20, profile_acceleration=50))[:2] == (0.02, 0.01)
    assert profile_timing(0.5, ServoSettings(profile_velocity=0))[0] == 0.0  # 0: a step
    velocity_based = ServoSettings(drive_mode=0, profile_velocity=50, profile_acceleration=0)
    total, ramp, _ = profile_timing(0.5, velocity_based)
    assert ramp == 0.0 and total == pytest.approx(0.5 / (50 * 0.229 * 2 * math.pi / 60))


def test_moving_while_the_profile_runs_and_the_step_jumps():
    params = ActuatorParams(coulomb=0.0, viscous=0.0, backlash=0.0)
    slow = ServoChain(params, ServoSettings(profile_velocity=300, profile_acceleration=100), n=1)
    slow.reset(np.zeros(1))
    slow.command(0, 0.05)
    trace = _run(slow, 0.6)
    during = [m[0] for t, _, _, m in trace if t < 0.3 - 1e-9]
    assert all(during)  # Moving = 1 while a profile runs, however slowly the joint goes
    assert not trace[-1][3][0]
    # the profile's own pace: half-way up it has covered about half the distance, and the joint follows it
    mid = next(x for t, x, _, _ in trace if t >= 0.15)
    assert 0.01 < mid[0] < 0.04
    assert abs(trace[-1][1][0] - 0.05) * TICKS_PER_RAD <= 3

    step = ServoChain(params, ServoSettings(profile_velocity=0), n=1)
    step.reset(np.zeros(1))
    step.command(0, 0.05)
    early_step = next(x for t, x, _, _ in _run(step, 0.05) if t >= 0.04)[0]
    early_slow = next(x for t, x, _, _ in trace if t >= 0.04)[0]
    assert early_step > 3 * early_slow  # no profile: the whole error at once


def test_backlash_shows_on_a_reversal():
    b = math.radians(0.25)
    chain = ServoChain(ActuatorParams(coulomb=0.0, viscous=0.0, backlash=b), n=1)
    chain.reset(np.zeros(1))
    chain.command(0, 0.05)
    forward = _run(chain, 1.0)
    # on the way out the motor leads by half the play, pushing the joint on one flank
    assert all(x[0] - theta[0] == pytest.approx(-b / 2) for t, x, theta, _ in forward if 0.05 <= t <= 0.1)
    chain.command(0, 0.0)
    back = _run(chain, 1.0)
    start = back[0][1][0]
    moved = next(k for k, (_, x, _, _) in enumerate(back) if x[0] < start - 1e-12)
    # lost motion: the joint waits, still, until the motor has crossed to the other flank of the play
    assert moved > 0 and back[moved][1][0] - back[moved][2][0] == pytest.approx(b / 2)
    assert all(x[0] - theta[0] == pytest.approx(b / 2) for t, x, theta, _ in back[moved:] if t - back[0][0] <= 0.1)


def _world(i_gain: int, q, **params):
    from bc2rl.envs.robot import GRIPPER_CLOSED, valve_shape
    from bc2rl.envs.world import PyBulletWorld

    world = PyBulletWorld(valve_shape(), grasps=False, locked=True, time_step=DT, substeps=8,
                          actuator=ActuatorParams(**params))
    for i in range(4):
        world.servos.set_setting(i, i_gain=i_gain)
    # the valve out of the arm's reach: the reset drives to q from the real arm's waypoint, as on the arm
    world.reset({"valve_x": 0.9, "valve_z": 0.5, "handle_angle": 0.0, "valve_friction": 0.002, "valve_damping": 0.001},
                np.asarray(q, dtype=float), GRIPPER_CLOSED)
    return world


def test_a_loaded_joint_sags_without_the_integral_and_not_with_it():
    q = [0.0, 1.2, -1.2, 0.0]  # the forearm reaching out: gravity loads joint2
    p_only, with_i = _world(0, q), _world(100, q)
    try:
        p_only.step_physics(int(10 / DT))
        with_i.step_physics(int(10 / DT))
        sag = lambda w: (w.targets[1] - w.joint_positions()[1]) * TICKS_PER_RAD  # noqa: E731
        # gravity over K_P = 800/128 PWM per tick: tens of ticks (about 2.5°), held for good
        assert sag(p_only) < -15
        assert abs(sag(with_i)) <= 4
    finally:
        p_only.close()
        with_i.close()


def test_the_encoders_read_through_the_zero_offset():
    offset = math.radians(0.8)
    world = _world(100, [0.0, 0.0, 0.0, 0.0], zero_offset=[0.0, 0.0, 0.0, offset])
    try:
        world.step_physics(int(5 / DT))
        # the servo brings its reading to the goal, so the joint itself sits off by the offset
        read, true = world.joint_positions()[3], world.true_joint_positions()[3]
        assert abs(read - world.targets[3]) * TICKS_PER_RAD <= 2
        assert read - true == pytest.approx(offset, abs=1 / TICKS_PER_RAD)
        assert true == pytest.approx(-offset, abs=3 / TICKS_PER_RAD)
    finally:
        world.close()


def test_env_options_refuse_bad_actuators_in_one_line():
    from bc2rl.envs.options import check_env_options

    for kwargs, words in [({"actuator": "real"}, "actuator must be one of \"omx\", \"worn\""),
                          ({"actuator": {"stiffness": 1}}, "unknown actuator parameter 'stiffness'"),
                          ({"actuator": {"armature": -1}}, "armature must be positive"),
                          ({"actuator_ranges": {"backlash": [0, 0.01]}}, "set actuator too"),
                          ({"actuator": "omx", "actuator_ranges": {"backlash": [0.01, 0]}}, "lo ≤ hi")]:
        with pytest.raises(ValueError) as e:
            check_env_options("reach", kwargs)
        assert words in str(e.value) and "\n" not in str(e.value)


def test_realities_draw_documented_ranges_reproducibly():
    assert reality_options("ideal") is None
    nominal = reality_options("omx")
    assert nominal["actuator"] == ActuatorParams().as_dict()
    a, b, c = reality_options("omx", 3), reality_options("omx", 3), reality_options("omx", 4)
    assert a == b and a != c
    offsets = [reality_options("omx", s)["actuator"]["zero_offset"] for s in range(20)]
    assert max(abs(o) for arm in offsets for o in arm) <= math.radians(1.0)
    assert len({tuple(o) for o in offsets}) == 20
    with pytest.raises(ValueError, match="unknown reality"):
        reality_options("new")


def test_an_episode_with_drawn_actuators_replays_from_its_configuration():
    from bc2rl.envs import make_env

    kwargs = {"actuator": "omx", "actuator_ranges": {"zero_offset": [-0.017, 0.017], "backlash": [0.002, 0.006]}}
    runs = []
    for options in (None, "replay"):
        env = make_env("reach-valve", **kwargs)
        obs, info = env.reset(seed=5, options=None if options is None else {"configuration": runs[0][0]})
        trace = [obs]
        for a in [0, 0, 2, 2, 1, 3]:
            trace.append(env.step(a)[0])
        runs.append((info["configuration"], np.array(trace)))
        env.close()
    assert set(runs[0][0]["actuator"]["zero_offset"]) != {0.0}
    assert np.array_equal(runs[0][1], runs[1][1])


def test_the_servos_carry_their_state_from_one_episode_to_the_next():
    from bc2rl.envs import make_env

    def starts(seeds):
        env = make_env("reach-valve", actuator="omx")
        out = []
        for seed in seeds:
            out.append((env.reset(seed=seed)[0], env.unwrapped.world.servos.integral.copy()))
            for a in [0, 0, 2, 2, 1, 3]:
                env.step(a)
        env.close()
        return out

    fresh, after = starts([7]), starts([3, 7])
    # the first episode starts from the waypoint, the servos fresh (as after power-on); the next one after the
    # retreat from where the last one ended, each servo's integral as that left it (as a real arm's)
    assert np.array_equal(starts([3, 7])[1][0], after[1][0])  # the same sequence, the same episodes
    assert not np.array_equal(fresh[0][1], after[1][1])
    assert not np.allclose(fresh[0][0], after[1][0])


@pytest.mark.xdist_group("emulated_arm")
def test_the_registers_written_over_the_bus_shape_the_emulated_motion(tmp_path):
    """The emulated omx arm through dynamixel-sdk: its gains and profile come from the writes, and Moving
    reads 1 while a profile runs."""
    import time

    import dynamixel_sdk as dxl

    from bc2rl.hardware.emulated_arm import EmulatedSetup
    from bc2rl.hardware.emulator import REGISTERS
    from bc2rl.hardware.setup import parse_setup

    setup = parse_setup({"arm": {"port": str(tmp_path / "omx")}})
    with EmulatedSetup(setup, link=str(tmp_path / "omx"), reality=reality_options("omx")) as emu:
        chain = emu.arm.world.servos
        assert chain.settings[1].i_gain == 0 and chain.settings[1].profile_velocity == 0  # the servos' power-on values
        port, ph = dxl.PortHandler(emu.port), dxl.PacketHandler(2.0)
        assert port.openPort()
        try:
            address = lambda name: REGISTERS[name][0]  # noqa: E731
            assert ph.write2ByteTxRx(port, 12, address("Position_I_Gain"), 100)[0] == dxl.COMM_SUCCESS
            assert ph.write4ByteTxRx(port, 12, address("Profile_Velocity"), 400)[0] == dxl.COMM_SUCCESS
            assert ph.write4ByteTxRx(port, 12, address("Profile_Acceleration"), 100)[0] == dxl.COMM_SUCCESS
            assert ph.write1ByteTxRx(port, 12, address("Torque_Enable"), 0)[0] == dxl.COMM_SUCCESS
            assert ph.write1ByteTxRx(port, 12, address("Drive_Mode"), 4)[0] == dxl.COMM_SUCCESS
            assert ph.write1ByteTxRx(port, 12, address("Torque_Enable"), 1)[0] == dxl.COMM_SUCCESS
            assert (chain.settings[1].i_gain, chain.settings[1].profile_velocity, chain.settings[1].drive_mode) == (100, 400, 4)
            present, _, _ = ph.read4ByteTxRx(port, 12, address("Present_Position"))
            ph.write4ByteTxRx(port, 12, address("Goal_Position"), present - 60)
            time.sleep(0.15)
            moving = ph.read1ByteTxRx(port, 12, address("Moving"))[0]
            status = ph.read1ByteTxRx(port, 12, address("Moving_Status"))[0]
            assert moving == 1 and status & PROFILE_ONGOING  # a 400 ms profile is still running
            time.sleep(0.9)
            assert ph.read1ByteTxRx(port, 12, address("Moving"))[0] == 0
            assert ph.read1ByteTxRx(port, 12, address("Moving_Status"))[0] & PROFILE_ONGOING == 0
        finally:
            port.closePort()


def test_sysid_fits_excitation_episodes_and_writes_an_env_options_file(tmp_path, run_cli):
    """Excitation episodes recorded on an arm unlike the nominal one (the simulator with its actuator,
    which the emulated arm shares), then sysid: the fitted file replays them closer than the ideal
    simulator does, loads as --env-kwargs @FILE, and nothing is overwritten silently."""
    import json

    from bc2rl.envs.options import check_env_options

    arm = {"actuator": {"armature": 0.03, "backlash": 0.006, "gain_scale": 0.8}, "continuous": True, "delta": 0.06}
    (tmp_path / "arm.json").write_text(json.dumps(arm))
    result = run_cli("record", "--task", "reach-valve", "--env-kwargs", f"@{tmp_path / 'arm.json'}", "--source",
                     "excitation", "--episodes", "2", "--dataset", tmp_path / "exc", "--no-display")
    assert result.returncode == 0, result.stderr
    out = tmp_path / "fit.json"
    result = run_cli("sysid", tmp_path / "exc", "--out", out, "--budget", "40", "--workers", "1", "--param",
                     "gain_scale", "--param", "backlash", "--truth", tmp_path / "arm.json")
    assert result.returncode == 0, result.stderr
    assert "fitted parameters" in result.stdout and "truth" in result.stdout
    fitted = json.loads(out.read_text())
    check_env_options("reach", fitted)
    report = json.loads((tmp_path / "fit.json.report.json").read_text())
    assert report["after"]["joint_deviation"] < report["before"]["ideal"]["joint_deviation"]
    assert [row["parameter"] for row in report["parameters"]] == ["gain_scale", "backlash"]
    assert report["parameters"][0]["truth"] == 0.8
    again = run_cli("sysid", tmp_path / "exc", "--out", out, "--budget", "40")
    assert again.returncode == 2 and "already exists: pass --overwrite" in again.stderr
    bad = run_cli("record", "--task", "reach-valve", "--source", "excitation", "--episodes", "1", "--dataset",
                  tmp_path / "no", "--no-display")
    assert bad.returncode == 2 and "Box actions" in bad.stderr and not (tmp_path / "no").exists()
    none = run_cli("sysid", tmp_path, "--out", tmp_path / "x.json")
    assert none.returncode == 2 and len(none.stderr.strip().splitlines()) == 1, none.stderr


def test_env_kwargs_from_a_file_and_a_reality_file_refused_in_one_line(tmp_path):
    import json

    from bc2rl.cli.common import UserError, overlay_env_kwargs
    from bc2rl.cli.robot import load_reality

    f = tmp_path / "arm.yaml"
    f.write_text("actuator: omx\nvalve_friction: 0.004\n")
    assert overlay_env_kwargs(f"@{f}", "reach-valve", {}) == {"actuator": "omx", "valve_friction": 0.004}
    assert load_reality(str(f), None) == {"actuator": "omx", "valve_friction": 0.004}
    assert load_reality("omx", 2) == reality_options("omx", 2) and load_reality("ideal", None) is None
    for text, words in [(f"@{tmp_path / 'none.json'}", "no file"), ("@" + str(tmp_path), "no file")]:
        with pytest.raises(UserError, match=words):
            overlay_env_kwargs(text, "reach-valve", {})
    (tmp_path / "list.json").write_text(json.dumps([1, 2]))
    with pytest.raises(UserError, match="must hold an object"):
        overlay_env_kwargs(f"@{tmp_path / 'list.json'}", "reach-valve", {})
    (tmp_path / "bad.json").write_text(json.dumps({"actuator": "omx", "delta": 0.05}))
    with pytest.raises(UserError, match="'delta' is not an arm's option"):
        load_reality(str(tmp_path / "bad.json"), None)
    with pytest.raises(UserError, match="drop the seed"):
        load_reality(str(f), 3)
    with pytest.raises(UserError, match="give ideal, omx, worn or an env-options file"):
        load_reality("old", None)


def test_a_step_waits_for_the_arm_to_be_still_when_asked():
    """A slow servo clears Moving at the end of ROBOTIS's 20 ms profile, still on its way: settle "moving"
    ends the step there; "still" waits until no reading has changed by more than a tick for 20 ms."""
    from bc2rl.envs import make_env
    from bc2rl.envs.actuator import STILL_TICKS, Settler

    s = Settler("still")
    s.start()
    assert not s.done(0.005, False, [0.0]) and not s.done(0.015, False, [0.0])  # not yet a whole window
    assert s.done(0.025, False, [0.5 / TICKS_PER_RAD])  # half a tick in 20 ms: still
    s.start()
    assert not s.done(0.005, False, [0.0]) and not s.done(0.025, False, [(STILL_TICKS + 1) / TICKS_PER_RAD])
    assert not s.done(0.05, True, [(STILL_TICKS + 1) / TICKS_PER_RAD])  # Moving still counts
    assert Settler("moving").done(0.005, False, [0.0])
    with pytest.raises(ValueError, match="settle must be one of moving, still"):
        Settler("soon")

    moved = {}
    for rule in ("moving", "still"):
        env = make_env("reach-valve", actuator="omx", settle=rule)
        env.reset(seed=0)
        _, _, _, _, info = env.step(2)  # joint3 +0.03
        world = env.unwrapped.world
        before = world.joint_positions()
        world.step_physics(5)  # 21 ms later
        moved[rule] = (float(np.max(np.abs(world.joint_positions() - before))) * TICKS_PER_RAD, info["settle_time"])
        env.close()
    assert moved["moving"][0] > 3 and moved["still"][0] <= STILL_TICKS + 1  # on its way, against stopped
    assert moved["still"][1] > moved["moving"][1]


def test_a_target_lag_deadband_reads_a_servo_resting_off_its_goal_as_at_rest():
    from bc2rl.envs import get_task, make_env

    kwargs = {**get_task("reach-valve").env_kwargs("random"), "actuator": {"hold_offset": [0.0, 0.0175, 0.0175, 0.0]}}
    lags = {}
    for deadband in (0.0, 0.04):
        env = make_env("reach-valve", **kwargs, target_lag_deadband=deadband)
        _, info = env.reset(seed=3)
        names = env.unwrapped.obs_layout.env_state_names
        lags[deadband] = info["environment_state"][[names.index("joint2_target_lag"), names.index("joint3_target_lag")]]
        env.close()
    assert np.max(np.abs(lags[0.0])) > 0.015  # the servos rest a degree or so off their goals
    assert np.all(lags[0.04] == 0.0)


def test_with_the_servo_model_turn_valve_starts_as_the_real_arm_does_open_then_closed_on_the_handle():
    from bc2rl.envs import make_env
    from bc2rl.envs.robot import GRIPPER_CLOSED, GRIPPER_OPEN

    env = make_env("turn-valve", actuator="omx")
    world = env.unwrapped.world
    asked, set_gripper = [], world.set_gripper
    world.set_gripper = lambda target: (asked.append(target), set_gripper(target))[1]
    for episode, seed in enumerate((3, 7)):
        asked.clear()
        env.reset(seed=seed)
        # driven to the start with the fingers open (the first from the waypoint, where it starts open; the next
        # opening them where the last one ended), then closed on the stem
        assert asked[-1] == GRIPPER_CLOSED and (episode == 0 or asked[0] == GRIPPER_OPEN)
        assert min(world.finger_forces()) > 0.5 and env.unwrapped.grip.held
        assert abs(world.valve_angle() - env.unwrapped.handle_angle) < 0.01
        for a in [0, 0, 2, 2, 1, 3]:
            env.step(a)
    env.close()


def test_the_emulated_gripper_held_open_by_the_handle_draws_its_goal_current_while_it_jiggles():
    """Current-based position mode: fingers far from their goal (held open by the handle) draw the Goal
    Current cap whatever their speed, so the real world's stalled-close check reads a grip the fingers hold;
    at the goal the current falls away."""
    from bc2rl.envs.actuator import VELOCITY_UNIT
    from bc2rl.envs.robot import GRIPPER_CLOSED
    from bc2rl.hardware.emulated_arm import SimulatedArm
    from bc2rl.hardware.openmanipulator_x import to_ticks
    from bc2rl.hardware.setup import parse_setup

    arm = SimulatedArm(parse_setup({"arm": {"port": "/dev/null"}}), task="turn-valve")
    try:
        gripper = next(s for s in arm.servos() if s.id == arm.ids["gripper"])
        gripper.set("Goal_Current", 200)
        gripper.set("Goal_Position", to_ticks("gripper", GRIPPER_CLOSED) + gripper.get("Homing_Offset"))
        q, _ = arm.world.joint_and_gripper_positions()
        jiggle = 3 * gripper.get("Moving_Threshold") * VELOCITY_UNIT * arm._travel  # finger m/s, past the threshold
        for opening, speed, expected in ((GRIPPER_CLOSED + 0.008, jiggle, -200), (GRIPPER_CLOSED + 0.008, 0.0, -200),
                                         (GRIPPER_CLOSED, jiggle, 0)):
            arm.world.joint_and_gripper_positions = lambda: (q, opening)
            arm.world.gripper_velocity = lambda: speed
            arm.before_read([gripper])
            assert gripper.get("Present_Current") == expected
    finally:
        arm.close()
