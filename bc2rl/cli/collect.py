"""Commands that produce demonstrations: ``experts`` (the scripted experts' table) and ``record``."""

from __future__ import annotations

import contextlib
from pathlib import Path

import typer
from rich.table import Table

from bc2rl.cli.common import (ENV_KWARGS_HELP, TASK_HELP, UserError, VARIANT_HELP, check_style, check_task, app, console,
                              help_panels, run_settings, parse_env_kwargs)
from bc2rl.cli.robot import ROBOT_HELP, load, panel_operator, robot_app, robot_faults
from bc2rl.envs import TASKS


@app.command()
def experts(
    episodes: int = typer.Option(200, help="Seeded episodes per task."),
    task: list[str] = typer.Option(list(TASKS), help=TASK_HELP),
    variant: str = typer.Option("thesis", help=VARIANT_HELP),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    seed: int = typer.Option(0, help="First episode seed."),
    noise: float = typer.Option(0.0, min=0.0, max=1.0, help="Probability of a random action instead of the expert's."),
    style: str = typer.Option("precise", help="precise (the expert itself) | human (the keyboard operator model)."),
) -> None:
    """Roll out the scripted experts (or an imperfect operator driving them) and print their success table."""
    from rich.progress import Progress

    from bc2rl.envs import make_env
    from bc2rl.envs.experts import make_expert
    from bc2rl.envs.rollout import run_episode, summarise

    check_style(style, "--style")
    options = {name: {**check_task(name, variant), **parse_env_kwargs(env_kwargs, name, variant)} for name in task}
    who = "Scripted experts" if style == "precise" and not noise else f"Expert, {style}, noise {noise:g}"
    table = Table(title=f"{who} ({variant} variant{', ' + env_kwargs if env_kwargs else ''}, {episodes} seeded "
                        "episodes each)")
    for col in ("task", "success", "95 % CI", "mean return", "mean length"):
        table.add_column(col, justify="left" if col == "task" else "right")
    with Progress(console=console, transient=True) as progress:
        for name in task:
            env = make_env(name, **options[name])
            expert = make_expert(env, epsilon=noise, seed=seed, style=style)
            bar = progress.add_task(name, total=episodes)
            results = []
            for s in range(seed, seed + episodes):
                results.append(run_episode(env, expert, s))
                progress.advance(bar)
            env.close()
            m = summarise(results)
            lo, hi = m["success_ci95"]
            table.add_row(name, f"{m['success_rate']:.1%}", f"{lo:.1%}–{hi:.1%}",
                          f"{m['mean_return']:.2f}", f"{m['mean_length']:.1f}")
    console.print(table)


@app.command()
@help_panels({
    "Keys and the operator's panel": ("keys_file", "keyboard", "keymap", "display", "gui"),
    "The expert stand-ins": ("noise", "expert_style"),
    "Corrections of a running policy": ("policy", "pace"),
    "Camera": ("camera", "camera_size"),
})
@run_settings(None)
def record(
    task: str = typer.Option(..., help=TASK_HELP),
    dataset: Path = typer.Option(..., help="Dataset folder (LeRobot v3.0)."),
    episodes: int = typer.Option(20, min=1, help="Episodes to record in this session."),
    source: str = typer.Option("keys", help="keys (a person, or --keys-file) | expert (the scripted expert) | "
                               "excitation (steps, holds, reversals and chirps for sysid; Box actions: what "
                               "`robot identify` records)."),
    keys_file: Path | None = typer.Option(None, help="Scripted key sequence (whitespace-separated key names); with "
                                           "--robot, the operator's keys at the arm (the valve prompts, the stop)."),
    keyboard: str = typer.Option("auto", help="Key source: auto | pynput | terminal | gui."),
    keymap: str | None = typer.Option(None, help="Remap joints, e.g. '2=w/s,3=e/d' (raise/lower keys)."),
    noise: float = typer.Option(0.0, min=0.0, max=1.0, help="Expert source: probability of a random action."),
    expert_style: str = typer.Option("precise", help="Expert source: precise (the expert itself) | human (a "
                                     "keyboard operator model: overshoot, slips, hesitations; docs/guide/recording.md)."),
    camera: bool = typer.Option(False, help="Record observation.images.front (video): the valve camera's frames with "
                                "a camera sensor (--robot) or valve_camera (--env-kwargs), else a side view."),
    camera_size: int = typer.Option(128, min=16, help="Camera image height and width, pixels."),
    gui: bool | None = typer.Option(None, help="Show the PyBullet GUI window (default: when a display exists)."),
    display: bool = typer.Option(True, help="Show the live operator panel."),
    variant: str = typer.Option("thesis", help=VARIANT_HELP),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP + " The dataset records them, and its "
                                          "next.reward is in their reward_mode."),
    seed: int = typer.Option(0, help="Episode k of the dataset starts from seed + k."),
    resume: bool = typer.Option(False, help="Append to an existing dataset (same task and features)."),
    overwrite: bool = typer.Option(False, help="Replace an existing dataset."),
    robot: str | None = typer.Option(None, help=ROBOT_HELP),
    policy: Path | None = typer.Option(None, help="Correct this policy (BC, PPO, residual or LeRobot model): it drives, "
                                       "and any movement key replaces its command for that step (t holds control "
                                       "until pressed again); --source expert: the scripted expert corrects it."),
    pace: float = typer.Option(0.5, min=0.0, help="--policy with keys: seconds the policy waits for a key each step."),
) -> None:
    """Record demonstrations (keyboard, scripted keys or the scripted expert) into a LeRobot dataset, in
    simulation or on the real arm (--robot); with --policy, an operator's corrections of a running policy."""
    from bc2rl.datasets.lerobot_io import DatasetError, DatasetWriter
    from bc2rl.envs import make_env
    from bc2rl.hardware import make_real_env
    from bc2rl.teleop.display import OperatorDisplay
    from bc2rl.teleop.keys import FileKeySource, KeyMap, KeySourceError, has_display, open_key_source
    from bc2rl.teleop.recorder import ExpertCommands, KeyboardCommands, RecordingStats, expert_source
    from bc2rl.policy.evaluation import ModelError
    from bc2rl.teleop.corrections import ExpertCorrections, KeyboardCorrections
    from bc2rl.teleop.excitation import ExcitationCommands
    from bc2rl.teleop.recorder import record as record_loop

    extra = parse_env_kwargs(env_kwargs, task, variant)  # refused before any env or dataset folder
    env_kwargs = {**check_task(task, variant), **extra}
    if "render_mode" in extra:
        raise UserError("record renders as --gui and --camera say: drop render_mode from --env-kwargs")
    if source not in ("keys", "expert", "excitation"):
        raise UserError(f"unknown --source {source!r}: choose keys, expert or excitation")
    if source == "excitation" and not env_kwargs.get("continuous"):
        raise UserError("--source excitation commands Box actions: add '{\"continuous\": true}' to --env-kwargs "
                        "(robot identify does)")
    if source == "excitation" and policy is not None:
        raise UserError("--source excitation drives the arm itself: drop --policy")
    if keys_file is not None and source != "keys" and robot is None:  # on the arm it answers the operator's prompts
        raise UserError("--keys-file goes with --source keys, or with --robot (the operator's keys at the arm)")
    if expert_style != "precise" and source != "expert":
        raise UserError("--expert-style goes with --source expert")
    if policy is not None and (noise or expert_style != "precise"):
        raise UserError("--policy with --source expert corrects with the expert itself: drop --noise and --expert-style")
    show_gui = (has_display() and robot is None) if gui is None else gui
    if show_gui and not has_display():
        raise UserError("--gui needs a display (none found): drop --gui")
    if robot is not None and show_gui:
        raise UserError("--robot records the real arm: drop --gui")
    setup = load(robot) if robot is not None else None
    if setup is not None and camera and setup.valve.sensor.type != "camera":
        raise UserError(f"--camera on the arm records the valve camera's frames: {robot}'s valve.sensor is "
                        f"{setup.valve.sensor.type}, not a camera (docs/REAL.md, \"A camera for the valve\"); drop --camera")
    keys = None
    if setup is not None:  # the keys are the operator's on the real arm from the first reset on
        try:
            keys = FileKeySource(keys_file) if keys_file is not None else open_key_source(keyboard)
        except KeySourceError as e:
            raise UserError(str(e)) from None
        operator, keys = panel_operator(keys)
        with robot_faults():
            env = make_real_env(task, setup, operator, variant, env_kwargs=extra)
        env_kwargs = dict(env.unwrapped.spec.kwargs) if env.unwrapped.spec else env_kwargs
        env_kwargs = {k: v for k, v in env_kwargs.items() if k != "world"}
    else:
        env = make_env(task, **env_kwargs)
    cam = (camera_size, camera_size) if camera else None
    try:
        try:
            who = expert_source(noise, expert_style, seed) if source == "expert" else {"source": source}
            proposer = None
            if policy is not None:
                proposer = _proposer(policy, task, env)
                who = {**who, "corrects": str(policy), "kind": proposer.loaded.kind}
            writer = DatasetWriter(dataset, task, env, env_kwargs, camera=cam, resume=resume, overwrite=overwrite,
                                   source=who, corrections=policy is not None)
            if show_gui:  # the window opens once keys answer: keys pressed into a window still busy are lost
                writer.prepare()
                env.close()
                env = make_env(task, render_mode="human", **env_kwargs)
            keymap_obj = KeyMap.parse(env.unwrapped.active_joints, keymap, gripper=env.unwrapped.gripper_actions)
            if source == "excitation":
                commands = ExcitationCommands(env, first_episode=writer.num_episodes)
            elif source == "expert":
                commands = (ExpertCommands(env, noise=noise, seed=seed, style=expert_style) if proposer is None
                            else ExpertCorrections(proposer, env))
            else:
                if keys is None:
                    keys = FileKeySource(keys_file) if keys_file is not None else open_key_source(keyboard, env)
                commands = (KeyboardCommands(keys, keymap_obj, env.unwrapped.delta) if proposer is None
                            else KeyboardCorrections(proposer, keys, keymap_obj, env.unwrapped.delta, pace))
        except (DatasetError, KeySourceError, ModelError, ValueError) as e:
            raise UserError(str(e)) from None
        helps = keymap_obj.help() + ("   t: hold control" if proposer is not None else "")
        who_drives = {"keys": helps, "excitation": "excitation for system identification (steps, holds, reversals, chirps)"}
        panel = OperatorDisplay(task, who_drives.get(source, f"scripted expert ({expert_style}, noise {noise})"),
                                console, env=env, corrections=commands if proposer is not None else None) if display else None
        stats = RecordingStats()
        try:
            with robot_faults(), (panel or contextlib.nullcontext()):
                record_loop(env, commands, writer, episodes, seed=seed, camera=cam, display=panel, stats=stats)
        except typer.Exit:
            _session_summary(stats, writer.num_episodes, dataset)
            raise
        except KeyboardInterrupt:
            console.print("[yellow]interrupted:[/] the current episode was discarded")
            _session_summary(stats, writer.num_episodes, dataset)
            raise typer.Exit(130) from None
    finally:
        if keys is not None:
            keys.close()
        env.close()
    _session_summary(stats, writer.num_episodes, dataset)


@robot_app.command("identify")
def identify(
    setup: str = typer.Argument(..., help="The arm's setup file (or its port)."),
    out: Path = typer.Option(..., "--out", help="Dataset folder for the excitation episodes (LeRobot v3.0)."),
    task: str = typer.Option("reach-valve", help="The task whose start pose, valve and guard the episodes use "
                             "(push-valve or turn-valve also turn the valve, for its friction)."),
    episodes: int = typer.Option(8, min=1, help="Excitation episodes: each joint through steps, reversals, a "
                                 "hold and a chirp in turn."),
    keys_file: Path | None = typer.Option(None, help="The operator's keys at the arm (the valve prompts, the stop)."),
    keyboard: str = typer.Option("auto", help="Key source: auto | pynput | terminal | gui."),
    display: bool = typer.Option(True, help="Show the live operator panel."),
    resume: bool = typer.Option(False, help="Append to an existing dataset."),
    overwrite: bool = typer.Option(False, help="Replace an existing dataset."),
) -> None:
    """Record short excitation episodes on the arm for `sysid` (docs/REAL.md, "Identifying your arm"):
    each moves one joint through steps, holds, reversals or a chirp from the task's start, inside the
    work-area guard, so that the fit sees what demonstrations alone may not excite."""
    import json

    from bc2rl.teleop.excitation import IDENTIFY_DELTA

    if task == "reach-turn-valve":
        raise UserError("identify drives the arm's joints, not the gripper: choose reach-valve, push-valve or turn-valve")
    from bc2rl.hardware import SIM_ENV_SETTINGS

    # the simulator's settings, not the arm's defaults: the steps end as the servos clear Moving, so the fit
    # sees the transients
    options = {"continuous": True, "delta": IDENTIFY_DELTA, **SIM_ENV_SETTINGS}
    record(task=task, dataset=out, episodes=episodes, source="excitation", keys_file=keys_file, keyboard=keyboard,
           keymap=None, noise=0.0, expert_style="precise", camera=False, camera_size=128, gui=False, display=display,
           variant="thesis", env_kwargs=json.dumps(options), seed=0,
           resume=resume, overwrite=overwrite, robot=setup, policy=None, pace=0.5)


def _proposer(model: Path, task: str, env):
    """The policy a correction session runs, refused in one line if it was trained for another task or env."""
    from bc2rl.policy.evaluation import check_spaces
    from bc2rl.rl.models import load_model
    from bc2rl.teleop.corrections import PolicyProposer

    loaded = load_model(model, task)
    proposer = PolicyProposer(loaded, env)
    check_spaces(loaded.policy, proposer.view)
    return proposer


def _session_summary(stats, total: int, dataset: Path) -> None:
    """The table a recording session ends with: what it saved, and how to look at it."""
    import numpy as np

    n = len(stats.saved)
    table = Table(title="recording session", show_header=False)
    table.add_row("episodes saved", f"{n} (the dataset now holds {total})")
    table.add_row("episodes discarded", str(stats.discarded))
    table.add_row("success rate", f"{stats.successes / n:.0%} ({stats.successes} of {n})" if n else "–")
    table.add_row("mean length", f"{np.mean(stats.lengths):.1f} frames" if n else "–")
    table.add_row("mean time per episode", f"{np.mean(stats.seconds):.1f} s" if n else "–")
    table.add_row("dataset", str(dataset))
    table.add_row("look at it", f"python cli.py datasets info {dataset}\n"
                                f"lerobot-dataset-viz --repo-id local/{dataset.resolve().name} --root {dataset} "
                                f"--episode-index 0 --save 1 --output-dir viz/")
    console.print(table)

