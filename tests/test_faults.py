"""The emulator's fault injector (bc2rl.hardware.faults), and what the driver makes of each fault."""

from __future__ import annotations

import math
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bc2rl.hardware.faults import FAULT_KINDS, Fault, FaultError, FaultInjector, load_schedule, random_schedule

pytestmark = pytest.mark.xdist_group("emulated_arm")


def test_a_random_schedule_is_seeded_and_a_bad_one_refused_in_one_line(tmp_path):
    a, b = random_schedule(3, 600), random_schedule(3, 600)
    assert a == b and a != random_schedule(4, 600)
    assert {f.kind for f in a} >= {"corrupt", "silent", "brownout"} and [f.kind for f in a].count("vanish") == 1
    assert a[-1].kind == "vanish" or all(f.kind != "vanish" for f in a[a.index(next(f for f in a if f.kind == "vanish")):][1:])
    assert load_schedule("random:3:600") == a
    (tmp_path / "s.json").write_text('[{"kind": "late", "at": 1, "duration": 2, "delay": 0.05}]')
    assert load_schedule(str(tmp_path / "s.json")) == [Fault("late", 1, duration=2, delay=0.05)]
    for spec, said in (("random:x", "random:SEED:SECONDS"), (str(tmp_path / "none.json"), "cannot read it")):
        with pytest.raises(FaultError, match=said):
            load_schedule(spec)
    (tmp_path / "bad.json").write_text('[{"kind": "gremlin", "at": 1}]')
    with pytest.raises(FaultError, match="unknown fault 'gremlin'"):
        load_schedule(str(tmp_path / "bad.json"))
    assert set(FAULT_KINDS) >= {"corrupt", "truncate", "stray", "late", "silent", "overload", "brownout", "vanish"}


def _connected(root):
    """An emulated arm in ``root`` and the driver connected to it, until the generator is closed."""
    from test_hardware import _write_setup

    from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
    from bc2rl.hardware.emulated_arm import EmulatedSetup
    from bc2rl.hardware.openmanipulator_x import OpenManipulatorX
    from bc2rl.hardware.setup import load_setup

    setup = load_setup(_write_setup(root / "omx.yaml", str(root / "omx"), root / "cal"))
    emu = EmulatedSetup(setup, task="reach-valve", link=str(root / "omx"))
    emu.start()
    emu.calibrate(setup)
    robot = OpenManipulatorX(OpenManipulatorXConfig.from_setup(setup.arm))
    robot.connect(calibrate=False)
    yield emu, robot
    try:
        robot.disconnect()
    finally:
        emu.close()


@pytest.fixture
def arm(tmp_path):
    """An emulated arm and the driver connected to it."""
    yield from _connected(tmp_path)


def test_corrupted_cut_stray_and_late_answers_are_read_again_without_a_word(arm):
    from bc2rl.hardware.openmanipulator_x import RobotFault

    emu, robot = arm
    # one answer in 50 of each kind: a poor cable, which the driver's retries ride out
    faults = [Fault(kind, 0.0, duration=60.0, rate=0.02, delay=0.01) for kind in ("corrupt", "truncate", "stray", "late")]
    with FaultInjector(emu.bus, faults, seed=1) as injector:
        for _ in range(30):
            state = robot.read_state()
            assert set(state["position"]) == {"joint1", "joint2", "joint3", "joint4", "gripper"}
    assert all(injector.injected[k] > 0 for k in ("corrupt", "truncate", "stray", "late")), injector.injected
    with FaultInjector(emu.bus, [Fault("corrupt", 0.0, duration=60.0)]):  # every answer damaged: one line
        with pytest.raises(RobotFault, match="stopped answering") as e:
            robot.read_state()
    assert "\n" not in str(e.value)
    robot.read_state()


def test_answers_later_than_the_timeout_and_a_stale_error_byte_are_ridden_out(arm):
    """Answers coming after dynamixel-sdk gave up on them (latency spikes) are read again; and a
    Hardware_Error_Status that one read shows and a read on a quiet line does not (another register's late
    bytes, seen on a loaded machine as 0x5e) is no fault: a servo's error stays set."""
    emu, robot = arm
    with FaultInjector(emu.bus, [Fault("late", 0.0, duration=60.0, rate=0.08, delay=0.05)], seed=3) as injector:
        for _ in range(40):
            state = robot.read_state()
            assert all(abs(v) < 3.2 for v in state["position"].values()), state
    assert injector.injected["late"] >= 5
    sync_read, reads = robot.bus.sync_read, []

    def stale_once(register, motors, **kwargs):
        got = sync_read(register, motors, **kwargs)
        reads.append(register)
        return {**got, "joint2": 0x5E} if register == "Hardware_Error_Status" and reads.count(register) == 1 else got

    robot.bus.sync_read = stale_once
    try:
        robot.check_errors()
    finally:
        robot.bus.sync_read = sync_read
    assert reads == ["Hardware_Error_Status", "Hardware_Error_Status"]


def test_a_servo_silent_past_the_retries_is_one_line_naming_the_fix_and_answers_again_after(arm):
    from bc2rl.hardware.openmanipulator_x import RobotFault

    emu, robot = arm
    with FaultInjector(emu.bus, [Fault("silent", 0.0, duration=1.5, servo=13)]):
        time.sleep(0.05)
        with pytest.raises(RobotFault, match="stopped answering .*check the cable and the 12 V supply") as e:
            robot.read_state()
        assert "\n" not in str(e.value)
        time.sleep(1.6)
        robot.read_state()  # plugged back in: it answers


def test_an_overload_and_a_brownout_drop_torque_as_the_servos_do(arm):
    from bc2rl.hardware.openmanipulator_x import RobotFault

    emu, robot = arm
    with FaultInjector(emu.bus, [Fault("overload", 0.0, servo=12)]) as injector:
        time.sleep(0.1)
    assert injector.injected["overload"] == 1 and emu.bus[12].get("Torque_Enable") == 0
    with pytest.raises(RobotFault, match=r"servo 12 \(joint2\) reports .*overload"):
        robot.read_state()
    emu.bus[12].set_hardware_error(0)
    before = emu.bus[11].get("Profile_Velocity")
    with FaultInjector(emu.bus, [Fault("brownout", 0.0)]):
        time.sleep(0.1)
    assert all(s.get("Torque_Enable") == 0 for s in emu.bus.servos.values())
    assert before != 0 and emu.bus[11].get("Profile_Velocity") == 0  # RAM back to its power-on values


def test_after_a_brownout_the_session_stops_and_never_switches_torque_back_on(arm):
    """A power dip reboots the servos with torque off: the next step's check ends the session in one line,
    every command is refused after it, and the clean-up leaves torque off; a new session connects again."""
    from bc2rl.hardware.openmanipulator_x import OpenManipulatorX, RobotFault

    emu, robot = arm
    robot.check_torque()  # a session's servos, torque on
    with FaultInjector(emu.bus, [Fault("brownout", 0.0)]):
        time.sleep(0.1)
    with pytest.raises(RobotFault, match=r"servo 11 \(joint1\), .* have torque off.*robot check SETUP") as e:
        robot.check_torque()
    assert "\n" not in str(e.value)
    with pytest.raises(RobotFault, match="torque off"):
        robot.send_action({"joint2.pos": -0.5})
    robot.disconnect()
    assert all(s.get("Torque_Enable") == 0 for s in emu.bus.servos.values())  # not switched back on behind the back
    again = OpenManipulatorX(robot.config)  # a new session, after the operator's check
    again.connect(calibrate=False)
    try:
        again.check_torque()
    finally:
        again.disconnect()
    robot.connect(calibrate=False)  # for the fixture's own clean-up


def test_the_port_vanishing_is_one_line_and_robot_emulate_injects_a_schedule(arm, tmp_path):
    import json

    from typer.testing import CliRunner

    from bc2rl.cli import app
    from bc2rl.hardware.openmanipulator_x import RobotFault

    emu, robot = arm
    gone = []
    with FaultInjector(emu.bus, [Fault("vanish", 0.0)], on_vanish=lambda: gone.append(True)):
        time.sleep(0.1)
    assert gone == [True]
    with pytest.raises(RobotFault) as e:
        robot.read_state()
    assert "\n" not in str(e.value) and ("is gone" in str(e.value) or "stopped answering" in str(e.value))
    (tmp_path / "vanish.json").write_text(json.dumps([{"kind": "vanish", "at": 0.2}]))
    result = CliRunner().invoke(app, ["robot", "emulate", "--link", str(tmp_path / "omx2"), "--faults",
                                      str(tmp_path / "vanish.json")])
    assert result.exit_code == 0, result.output
    assert "injecting 1 faults (vanish)" in result.output and "faults injected: vanish 1" in result.output


def test_a_short_soak_ends_every_session_in_one_line_and_loses_no_saved_episode(tmp_path):
    """`benchmarks/fault_soak.py`'s loop, seeded and short: sessions of the real arm's recording under faults of
    every kind, each ended by its documented stop or by finishing, never by a traceback; every episode a session
    saved is in the dataset, read frame for frame."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
    import fault_soak

    r = fault_soak.soak(minutes=0.2, seed=0, every=1.5, root=tmp_path, episodes=1)
    ends = [s["end"] for s in r["sessions"]]
    assert "traceback" not in ends, [s["line"] for s in r["sessions"] if s["end"] == "traceback"]
    assert all(s["lines"] == 1 for s in r["sessions"] if s["end"] == "fault")
    assert sum(r["injected"].values()) >= 5 and r["saved"] > 0
    assert r["readable"] == r["saved"] and not r["problem"]


def _wait_for(check, seconds: float = 3.0):
    deadline = time.monotonic() + seconds
    while not check():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_the_serial_valve_sensor_rides_out_garbage_jumps_and_short_stops_and_a_long_stop_is_one_line(tmp_path):
    import math

    from bc2rl.hardware.emulated_sensor import SerialSensorEmulator
    from bc2rl.hardware.emulator import ServoBusEmulator
    from bc2rl.hardware.setup import SensorSetup
    from bc2rl.hardware.valve_sensor import SensorFault, SerialLineSensor

    valve = [30.0]  # degrees, as the operator's hand sets it
    line = SensorSetup(type="serial", port=str(tmp_path / "valve"), baudrate=115_200,
                       calibration=((100.0, 0.0), (700.0, 60.0)), timeout=0.3)
    with SerialSensorEmulator(lambda: math.radians(valve[0]), line, link=str(tmp_path / "valve")) as emu, \
            ServoBusEmulator([]) as bus:
        assert emu.raw(30.0) == 400.0
        sensor = SerialLineSensor(line)
        try:
            assert math.degrees(sensor.angle()) == pytest.approx(30.0)
            schedule = [Fault("sensor_garbage", 0.0, duration=0.2), Fault("sensor_jump", 0.25, duration=0.2, delay=0.5),
                        Fault("sensor_stop", 0.5, duration=0.2)]
            with FaultInjector(bus, schedule, seed=1, sensor=emu) as injector:
                readings = []
                while injector._now() < 0.8:  # every fault shorter than the timeout: ridden out on the last good reading
                    readings.append(math.degrees(sensor.angle()))
                    time.sleep(0.01)
            assert injector.injected["sensor_garbage"] == injector.injected["sensor_jump"] == 1
            assert max(abs(r - 30.0) for r in readings) < 0.01 and sensor._bad > 0 and sensor.refused > 0
            valve[0] = 32.0  # a real turn, slower than max_turn_rate, is followed
            _wait_for(lambda: abs(math.degrees(sensor.angle()) - 32.0) < 0.01)
            emu.stop_for(2.0)  # past the timeout: one line naming the port and the fix
            time.sleep(0.4)
            with pytest.raises(SensorFault, match=r"sent no good reading for 0.3 s .*check its cable") as e:
                sensor.angle()
            assert "\n" not in str(e.value)
        finally:
            sensor.close()
        with pytest.raises(FaultError, match="sensor_stop needs a serial valve sensor"):
            FaultInjector(bus, [Fault("sensor_stop", 1.0)])


@pytest.fixture(scope="module")
def connected(tmp_path_factory):
    """One emulated arm and the driver connected to it, for the generated answers below."""
    yield from _connected(tmp_path_factory.mktemp("answers"))


_answer = st.one_of(
    st.tuples(st.just("bytes"), st.binary(max_size=40)),  # anything on the line in its place
    st.tuples(st.just("flip"), st.integers(0, 63), st.integers(1, 255)),  # the servo's own answer, one byte damaged
    st.tuples(st.just("cut"), st.integers(0, 63)),  # the servo's own answer, cut short
    st.tuples(st.just("packet"), st.integers(0, 0xFD), st.integers(0, 0xFF), st.binary(max_size=12)),  # a good CRC
)


@settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(st.lists(_answer, min_size=1, max_size=4), st.sampled_from(["positions", "errors"]))
def test_any_answer_on_the_bus_is_read_or_refused_in_one_line(connected, answers, read):
    """The driver's status handling through dynamixel-sdk over the pty: the first answers to a read replaced by
    generated ones (noise, the servo's own damaged or cut short, well-formed packets of any ID, error and
    length); the read gives finite values or the documented one-line RobotFault, never anything else."""
    from bc2rl.hardware.openmanipulator_x import RobotFault
    from bc2rl.hardware.protocol import status_packet

    emu, robot = connected
    queue = list(answers)

    def tamper(delay, packet):
        if not queue:
            return delay, packet
        kind, *args = queue.pop(0)
        if kind == "bytes":
            return delay, args[0]
        if kind == "flip":
            i = args[0] % len(packet)
            return delay, packet[:i] + bytes([packet[i] ^ args[1]]) + packet[i + 1:]
        if kind == "cut":
            return delay, packet[: args[0] % len(packet)]
        return delay, status_packet(*args)

    emu.bus.tamper = tamper
    try:
        got = robot.present_positions() if read == "positions" else robot.check_errors()
    except RobotFault as e:
        assert "\n" not in str(e) and str(e)
    else:
        assert got is None or all(math.isfinite(v) for v in got.values())
    finally:
        emu.bus.tamper = None
        robot._drain()  # what a generated answer left on the line is not the next example's


def test_the_emulated_setup_serves_its_serial_valve_sensor_and_its_hands_turn_the_valve_as_a_hand_does(tmp_path):
    import math

    import yaml
    from test_hardware import _write_setup

    from bc2rl.hardware.emulated_arm import HAND_TURN_RATE, EmulatedSetup, EmulatorHands
    from bc2rl.hardware.setup import load_setup
    from bc2rl.hardware.valve_sensor import SerialLineSensor

    path = _write_setup(tmp_path / "omx.yaml", str(tmp_path / "omx"), tmp_path / "cal")
    data = yaml.safe_load(path.read_text())
    data["valve"] = {"sensor": {"type": "serial", "port": str(tmp_path / "valve"), "baudrate": 115200,
                                "calibration": [[100, 0], [700, 60]], "timeout": 0.3}}
    path.write_text(yaml.safe_dump(data))
    setup = load_setup(path)
    with EmulatedSetup(setup, task="reach-valve", link=str(tmp_path / "omx"), valve_link=str(tmp_path / "valve")) as emu:
        sensor = SerialLineSensor(setup.valve.sensor)
        try:
            t0 = time.perf_counter()
            EmulatorHands(emu).set_valve(45.0, None)  # turned at a hand's pace, every reading followed
            assert time.perf_counter() - t0 >= 0.9 * 45.0 / HAND_TURN_RATE
            _wait_for(lambda: abs(math.degrees(sensor.angle()) - 45.0) < 0.05)
            assert sensor.refused == 0 and sensor._bad == 0
        finally:
            sensor.close()
