"""``robot``: the real arm's setup file, its check, calibration, release, and the emulated bus."""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer
from rich.table import Table

from bc2rl.cli.common import UserError, app, console, err_console

robot_app = typer.Typer(help="The real OpenManipulator-X: setup file, check, calibrate, release, emulate.",
                        no_args_is_help=True)
app.add_typer(robot_app, name="robot")

ROBOT_HELP = ("Run on the real arm: a setup file (`robot init` writes one) or a port with the defaults "
              "(docs/REAL.md).")


def load(spec: str):
    """The setup ``spec`` names, or a one-line UserError."""
    from bc2rl.hardware.setup import SetupError, load_setup

    try:
        return load_setup(spec)
    except SetupError as e:
        raise UserError(str(e)) from None


@contextlib.contextmanager
def stop_signals():
    """SIGHUP (the operator's terminal closed) and SIGTERM (`kill`, systemd) end a session as Ctrl-C does
    (KeyboardInterrupt: the episode under way discarded, the arm stopped its documented way, the saved
    episodes kept). After a hang-up the session's output goes to /dev/null: the terminal that would show
    it is gone, and a write to it would fail mid-clean-up. A second signal during the clean-up is ignored."""
    import os
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():  # only the main thread sets handlers
        yield
        return
    kinds = (signal.SIGHUP, signal.SIGTERM)

    def stop(signum, frame) -> None:
        for kind in kinds:
            signal.signal(kind, signal.SIG_IGN)
        if signum == signal.SIGHUP:
            null = os.open(os.devnull, os.O_RDWR)
            for fd in (0, 1, 2):
                os.dup2(null, fd)
            os.close(null)
        raise KeyboardInterrupt

    previous = {kind: signal.signal(kind, stop) for kind in kinds}
    try:
        yield
    finally:
        for kind, handler in previous.items():
            signal.signal(kind, handler)


@contextlib.contextmanager
def robot_faults():
    """Faults of the arm, its sensor or the operator's stop: one line and exit code 1 (data kept); a
    hang-up or SIGTERM ends the session as Ctrl-C does (:func:`stop_signals`)."""
    from bc2rl.hardware.openmanipulator_x import RobotFault
    from bc2rl.hardware.setup import SetupError
    from bc2rl.hardware.valve_sensor import SensorFault
    from bc2rl.hardware.world import EmergencyStop

    try:
        with stop_signals():
            yield
    except SetupError as e:
        raise UserError(str(e)) from None
    except (RobotFault, SensorFault, EmergencyStop) as e:
        err_console.print(f"[bold red]stopped:[/] {e}", soft_wrap=True, highlight=False)
        raise typer.Exit(1) from None


def panel_operator(keys):
    """The operator for a real-arm session, reading ``keys`` (wrapped so the emergency stop is always seen)."""
    from bc2rl.teleop.operator import PanelOperator, WatchedKeys

    watched = keys if isinstance(keys, WatchedKeys) else WatchedKeys(keys)
    return PanelOperator(watched, err_console), watched


def operator_keys(keys_file: Path | None, keyboard: str = "auto"):
    """The operator and the watched key source of a real-arm session (``keys_file``: scripted keys)."""
    from bc2rl.teleop.keys import FileKeySource, KeySourceError, open_key_source

    try:
        keys = FileKeySource(keys_file) if keys_file is not None else open_key_source(keyboard)
    except KeySourceError as e:
        raise UserError(str(e)) from None
    return panel_operator(keys)


def real_env_factory(setup, keys_file: Path | None = None, judged: bool = False):
    """``make(task, env_kwargs)`` building the task's env on the real arm of ``setup``; ``judged``: where
    the setup has no valve sensor, the operator confirms each episode's success."""
    from bc2rl.hardware import make_real_env
    from bc2rl.hardware.world import OperatorJudgesSuccess

    def make(task: str, env_kwargs: dict):
        operator, _ = operator_keys(keys_file)
        env = make_real_env(task, setup, operator, env_kwargs=env_kwargs)
        return OperatorJudgesSuccess(env, operator) if judged and setup.valve.sensor.type == "none" else env

    return make


@robot_app.command("init")
def init(setup: Path = typer.Argument(..., help="Setup file to write (.yaml)."),
         port: str = typer.Option("/dev/ttyUSB0", help="The arm's port.")) -> None:
    """Write a commented setup file with the defaults, to measure and edit."""
    from bc2rl.hardware.setup import setup_template

    if setup.exists():
        raise UserError(f"{setup} already exists: edit it, or give another name")
    if setup.suffix.lower() not in (".yaml", ".yml"):
        raise UserError(f"{setup}: name the file .yaml")
    setup.write_text(setup_template(port))
    console.print(f"wrote {setup}: measure the valve's axle from the robot base and edit it, then "
                  f"`python cli.py robot check {setup}`")


@robot_app.command("check")
def check(setup: str = typer.Argument(..., help="Setup file, or a port.")) -> None:
    """Ping every servo; model, firmware, voltage, temperature, mode, limits in one table; exit 1 on anything wrong."""
    from bc2rl.hardware.check import COLUMNS, check_setup, format_row

    s = load(setup)
    report = check_setup(s)
    if report.rows:
        table = Table(title=f"servos on {s.arm.port} at {s.arm.baudrate} baud")
        for col in COLUMNS:
            table.add_column(col, justify="left" if col == "servo" else "right")
        for row in report.rows:
            table.add_row(*format_row(row))
        console.print(table)
    for note in report.notes:
        console.print(f"note: {note}", highlight=False)
    if not report.ok:
        for problem in report.problems:
            err_console.print(f"[bold red]problem:[/] {problem}", soft_wrap=True, highlight=False)
        raise typer.Exit(1)
    console.print("[green]every servo answers and reads as expected[/]")


def _robot(s, calibration_dir: Path | None = None):
    from bc2rl.hardware.config_openmanipulator_x import OpenManipulatorXConfig
    from bc2rl.hardware.openmanipulator_x import OpenManipulatorX

    return OpenManipulatorX(OpenManipulatorXConfig.from_setup(s.arm, calibration_dir))


@robot_app.command("calibrate")
def calibrate(setup: str = typer.Argument(..., help="Setup file, or a port."),
              calibration_dir: Path | None = typer.Option(None, help="Where to keep it (default: LeRobot's)."),
              ) -> None:
    """Check the arm's zero with the operator, write the URDF's limits to the servos, save the calibration."""
    s = load(setup)
    robot = _robot(s, calibration_dir)
    with robot_faults():
        robot.connect(calibrate=False)  # as lerobot-calibrate does
        try:
            robot.calibrate()
        finally:
            robot.disconnect()


@robot_app.command("release")
def release(setup: str = typer.Argument(..., help="Setup file, or a port."),
            yes: bool = typer.Option(False, "--yes", help="Do not ask (the arm is supported or rests).")) -> None:
    """Torque off on every servo: support the arm first, it falls under gravity."""
    s = load(setup)
    if not yes and input("Torque off: joint2 and joint3 fall. Is the arm supported or resting? [y/N] ").strip().lower() != "y":
        raise UserError("not released: support the arm, then run again (or pass --yes)")
    import dynamixel_sdk as dxl

    from lerobot.motors.dynamixel.tables import X_SERIES_CONTROL_TABLE

    from bc2rl.hardware.openmanipulator_x import port_handler

    port, packets = port_handler(s.arm.port, s.arm.latency_timer_ms), dxl.PacketHandler(2.0)
    port.baudrate = s.arm.baudrate
    if not port.openPort():
        raise UserError(f"cannot open {s.arm.port}: check the port")
    try:
        failed = [i for i in s.arm.ids.values()
                  if packets.write1ByteTxRx(port, i, X_SERIES_CONTROL_TABLE["Torque_Enable"][0], 0)[0] != dxl.COMM_SUCCESS]
    finally:
        port.closePort()
    if failed:
        raise UserError(f"servo IDs {failed} did not answer: their torque may still be on")
    console.print("torque off on every servo")


#: The env options a reality file may set (what ``robot emulate --reality FILE`` and sysid's files hold).
REALITY_KEYS = ("actuator", "valve_friction", "valve_damping")


def load_reality(spec: str, seed: int | None) -> dict | None:
    """``--reality``: ideal (None), a named reality (drawn by ``seed``), or an env-options file."""
    from bc2rl.cli.common import read_options_file
    from bc2rl.envs.actuator import REALITIES, reality_options
    from bc2rl.envs.options import check_env_options

    if spec == "ideal" and seed is not None:
        raise UserError("--reality-seed draws an omx or worn arm: the ideal arm has nothing to draw, drop the seed")
    if spec == "ideal" or spec in REALITIES:
        return reality_options(spec, seed)
    if not Path(spec).exists():
        raise UserError(f"--reality {spec!r}: give ideal, {', '.join(REALITIES)} or an env-options file")
    if seed is not None:
        raise UserError("--reality-seed draws a named reality's arm: a reality file is one arm already, drop the seed")
    data = read_options_file(spec, "--reality")
    extra = sorted(set(data) - set(REALITY_KEYS))
    if extra:
        raise UserError(f"--reality {spec}: {extra[0]!r} is not an arm's option: a reality file sets "
                        f"{', '.join(REALITY_KEYS)}")
    try:
        check_env_options("reach", data)
    except ValueError as e:
        raise UserError(f"--reality {spec}: {e}") from None
    return data


@robot_app.command("emulate")
def emulate(setup: str = typer.Option(None, help="Setup file to emulate (default: the defaults)."),
            link: str = typer.Option("/tmp/omx", help="The emulated port: a symlink to its pseudo-terminal."),
            task: str = typer.Option("reach-valve", help="The task whose physics the simulated arm runs."),
            valve_link: str | None = typer.Option(None, help="A valve encoder on its own bus, or a serial valve "
                                                  "sensor: its port's symlink (the setup's valve.sensor.port)."),
            reality: str = typer.Option("ideal", help="The arm: ideal (PyBullet's ideal motors), omx (the documented "
                                        "servo model), worn (a stress profile) or an env-options file "
                                        "(docs/REAL.md, \"The actuator model\")."),
            reality_seed: int | None = typer.Option(None, help="Draw omx's or worn's parameters from their documented "
                                                    "ranges with this seed (default: the nominal arm)."),
            speed: float = typer.Option(1.0, min=0.1, max=50.0, help="Run this many times faster than real time "
                                        "(the physics and servo model step as in real time)."),
            latency_ms: float = typer.Option(0.0, min=0.0, max=30.0, help="Answer every instruction this much later, "
                                             "as a USB adapter's latency timer does (an FTDI's default: 16 ms)."),
            faults: str | None = typer.Option(None, help="Inject faults: a JSON list of them, or random:SEED:SECONDS"
                                              "[:EVERY] (corrupt, truncate, stray and late answers, a silent servo, "
                                              "an overload, a brown-out, the port vanishing; a serial valve sensor "
                                              "stopping, sending garbage or jumping: docs/guide/emulator.md, "
                                              "\"Faults\")."),
            fault_seed: int = typer.Option(0, help="Which answers a fault's rate hits."),
            ) -> None:
    """Serve an emulated OpenManipulator-X (Protocol 2.0 on a pseudo-terminal, backed by the simulated arm in
    real time) until Ctrl-C: point a setup's port at LINK to rehearse a session. Type an angle (degrees) and
    Enter to set the valve, as an operator's hand would."""
    import math
    import signal
    import threading

    from bc2rl.cli.common import check_task
    from bc2rl.hardware.emulated_arm import EmulatedSetup
    from bc2rl.hardware.setup import parse_setup

    check_task(task)
    arm = load_reality(reality, reality_seed)
    s = load(setup) if setup else parse_setup({})
    try:
        emu = EmulatedSetup(s, task=task, link=link, valve_link=valve_link, reality=arm, speed=speed,
                            response_delay=latency_ms / 1000)
    except ValueError as e:
        raise UserError(str(e)) from None
    from bc2rl.hardware.faults import FAULT_KINDS, SENSOR_FAULTS, FaultError, FaultInjector, load_schedule

    kinds = (*FAULT_KINDS, *SENSOR_FAULTS) if emu.sensor is not None else FAULT_KINDS
    try:
        schedule = load_schedule(faults, kinds) if faults else []
        injector = FaultInjector(emu.bus, schedule, seed=fault_seed, sensor=emu.sensor) if schedule else None
    except FaultError as e:
        emu.close()
        raise UserError(str(e)) from None
    stop = threading.Event()

    def vanished() -> None:
        console.print("the port vanished (an injected fault, as an unplugged adapter): the emulator stops")
        stop.set()

    with emu:
        if injector is not None:
            injector.on_vanish = vanished
            injector.start()
            kinds = sorted({f.kind for f in schedule})
            console.print(f"injecting {len(schedule)} faults ({', '.join(kinds)}) from now, seeded {fault_seed}")
        arm_name = reality if reality_seed is None else f"{reality}, seed {reality_seed}"
        console.print(f"emulated OpenManipulator-X ({arm_name} arm{'' if speed == 1 else f', {speed:g}× real time'}) on "
                      f"[bold]{emu.port}[/] (IDs {sorted(s.arm.ids.values())}, {s.arm.baudrate} baud); in your setup "
                      f"file: arm.port: {emu.port}. Ctrl-C stops.")
        for part, what in ((emu.valve_bus, "valve encoder's bus"), (emu.sensor, "serial valve sensor")):
            if part is not None:
                console.print(f"the {what} on [bold]{part.port}[/] (the setup's valve.sensor.port)")
        if emu.camera is not None:
            console.print(f"the valve camera's rendered frames at [bold]{emu.camera.address}[/] (LeRobot's ZMQ camera; "
                          "the setup's valve.sensor.camera)")
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())  # `kill`, systemd: stop cleanly too
        try:
            while not stop.is_set():
                try:
                    line = input("valve angle (degrees)> ").strip()
                except EOFError:  # in the background (&, nohup, systemd): no valve angles from stdin
                    console.print("stdin is closed: serving until Ctrl-C or SIGTERM; set the valve from code "
                                  "(EmulatedSetup.arm.set_valve_angle) or run it in a terminal")
                    while not stop.wait(0.5):
                        pass
                    break
                try:
                    emu.arm.set_valve_angle(math.radians(float(line)))
                except ValueError:
                    console.print("type a number of degrees (0 upright, + away from the arm)")
        except KeyboardInterrupt:
            pass
        finally:
            signal.signal(signal.SIGTERM, previous)
            if injector is not None:
                injector.stop()
                done = ", ".join(f"{k} {n}" for k, n in injector.injected.items() if n)
                console.print(f"faults injected: {done or 'none yet'}")
        console.print("emulator stopped")
