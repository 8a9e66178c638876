"""The bc2rl command line (typer). ``python cli.py --help`` from a checkout, or ``bc2rl --help``."""

from __future__ import annotations

import sys
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

from bc2rl.envs import TASKS, get_task
from bc2rl.envs.tasks import VARIANTS
from bc2rl.experiments.compare import DEFAULT_METHODS, METHODS, RESIDUAL_VALUE_WARMUP
from bc2rl.policy.evaluation import HELDOUT_EPISODES, HELDOUT_SEED_BASE

app = typer.Typer(
    help="From keyboard demonstrations to a fine-tuned PPO policy on OpenManipulator-X valve tasks.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
console = Console()
err_console = Console(stderr=True)

TASK_HELP = f"Task: {' | '.join(TASKS)}."
VARIANT_HELP = f"Task variant: {' | '.join(VARIANTS)} (random: valve position, handle angle, joint noise)."


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


@app.callback()
def _root() -> None:
    """From keyboard demonstrations to a fine-tuned PPO policy on OpenManipulator-X valve tasks."""


def _check_style(style: str, flag: str) -> None:
    """Refuse an unknown expert operator style, naming the flag it came from."""
    from bc2rl.envs.experts import EXPERT_STYLES

    if style not in EXPERT_STYLES:
        raise UserError(f"unknown {flag} {style!r}: choose {' or '.join(EXPERT_STYLES)}")


def _warm_start(target_entropy: float | None, value_pretrain: int | None) -> dict:
    """The warm-start preparations asked for, each unset one at its default (WARM_START_DEFAULTS)."""
    from bc2rl.rl.training import WARM_START_DEFAULTS

    given = {"target_entropy": target_entropy, "value_pretrain_epochs": value_pretrain}
    return {k: WARM_START_DEFAULTS[k] if v is None else v for k, v in given.items()}


def _check_task(task: str, variant: str = "thesis") -> dict:
    try:
        return get_task(task).env_kwargs(variant)
    except ValueError as e:
        raise UserError(str(e)) from None


@app.command()
def experts(
    episodes: int = typer.Option(200, help="Seeded episodes per task."),
    task: list[str] = typer.Option(list(TASKS), help=TASK_HELP),
    variant: str = typer.Option("thesis", help=VARIANT_HELP),
    seed: int = typer.Option(0, help="First episode seed."),
    noise: float = typer.Option(0.0, min=0.0, max=1.0, help="Probability of a random action instead of the expert's."),
    style: str = typer.Option("precise", help="precise (the expert itself) | human (the keyboard operator model)."),
) -> None:
    """Roll out the scripted experts (or an imperfect operator driving them) and print their success table."""
    from rich.progress import Progress

    from bc2rl.envs import make_env
    from bc2rl.envs.experts import make_expert
    from bc2rl.envs.rollout import run_episode, summarise

    _check_style(style, "--style")
    who = "Scripted experts" if style == "precise" and not noise else f"Expert, {style}, noise {noise:g}"
    table = Table(title=f"{who} ({variant} variant, {episodes} seeded episodes each)")
    for col in ("task", "success", "95 % CI", "mean return", "mean length"):
        table.add_column(col, justify="left" if col == "task" else "right")
    with Progress(console=console, transient=True) as progress:
        for name in task:
            env = make_env(name, **_check_task(name, variant))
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
def record(
    task: str = typer.Option(..., help=TASK_HELP),
    dataset: Path = typer.Option(..., help="Dataset folder (LeRobot v3.0)."),
    episodes: int = typer.Option(20, min=1, help="Episodes to record in this session."),
    source: str = typer.Option("keys", help="keys (a person, or --keys-file) | expert (the scripted expert)."),
    keys_file: Path | None = typer.Option(None, help="Scripted key sequence (whitespace-separated key names)."),
    keyboard: str = typer.Option("auto", help="Key source: auto | pynput | terminal | gui."),
    keymap: str | None = typer.Option(None, help="Remap joints, e.g. '2=w/s,3=e/d' (raise/lower keys)."),
    noise: float = typer.Option(0.0, min=0.0, max=1.0, help="Expert source: probability of a random action."),
    expert_style: str = typer.Option("precise", help="Expert source: precise (the expert itself) | human (a "
                                     "keyboard operator model: overshoot, slips, hesitations; see the README)."),
    camera: bool = typer.Option(False, help="Record observation.images.front (video)."),
    camera_size: int = typer.Option(128, min=16, help="Camera image height and width, pixels."),
    gui: bool | None = typer.Option(None, help="Show the PyBullet GUI window (default: when a display exists)."),
    display: bool = typer.Option(True, help="Show the live operator panel."),
    variant: str = typer.Option("thesis", help=VARIANT_HELP),
    seed: int = typer.Option(0, help="Episode k of the dataset starts from seed + k."),
    resume: bool = typer.Option(False, help="Append to an existing dataset (same task and features)."),
    overwrite: bool = typer.Option(False, help="Replace an existing dataset."),
) -> None:
    """Record demonstrations (keyboard, scripted keys or the scripted expert) into a LeRobot dataset."""
    from bc2rl.datasets.lerobot_io import DatasetError, DatasetWriter
    from bc2rl.envs import make_env
    from bc2rl.teleop.display import OperatorDisplay
    from bc2rl.teleop.keys import FileKeySource, KeyMap, KeySourceError, has_display, open_key_source
    from bc2rl.teleop.recorder import ExpertCommands, KeyboardCommands, RecordingStats, expert_source
    from bc2rl.teleop.recorder import record as record_loop

    env_kwargs = _check_task(task, variant)
    if source not in ("keys", "expert"):
        raise UserError(f"unknown --source {source!r}: choose keys or expert")
    if keys_file is not None and source != "keys":
        raise UserError("--keys-file goes with --source keys")
    if expert_style != "precise" and source != "expert":
        raise UserError("--expert-style goes with --source expert")
    show_gui = has_display() if gui is None else gui
    if show_gui and not has_display():
        raise UserError("--gui needs a display (none found): drop --gui")
    env = make_env(task, **env_kwargs)
    cam = (camera_size, camera_size) if camera else None
    keys = None
    try:
        try:
            who = expert_source(noise, expert_style, seed) if source == "expert" else {"source": "keys"}
            writer = DatasetWriter(dataset, task, env, env_kwargs, camera=cam, resume=resume, overwrite=overwrite,
                                   source=who)
            if show_gui:  # the window opens once keys answer: keys pressed into a window still busy are lost
                writer.prepare()
                env.close()
                env = make_env(task, render_mode="human", **env_kwargs)
            keymap_obj = KeyMap.parse(env.unwrapped.active_joints, keymap, gripper=env.unwrapped.gripper_actions)
            if source == "expert":
                commands = ExpertCommands(env, noise=noise, seed=seed, style=expert_style)
            else:
                keys = FileKeySource(keys_file) if keys_file is not None else open_key_source(keyboard, env)
                commands = KeyboardCommands(keys, keymap_obj, env.unwrapped.delta)
        except (DatasetError, KeySourceError, ValueError) as e:
            raise UserError(str(e)) from None
        panel = OperatorDisplay(task, keymap_obj.help() if source == "keys" else f"scripted expert ({expert_style}, noise {noise})",
                                console, env=env) if display else None
        stats = RecordingStats()
        try:
            if panel:
                with panel:
                    record_loop(env, commands, writer, episodes, seed=seed, camera=cam, display=panel, stats=stats)
            else:
                record_loop(env, commands, writer, episodes, seed=seed, camera=cam, stats=stats)
        except KeyboardInterrupt:
            console.print("[yellow]interrupted:[/] the current episode was discarded")
            _session_summary(stats, writer.num_episodes, dataset)
            raise typer.Exit(130) from None
    finally:
        if keys is not None:
            keys.close()
        env.close()
    _session_summary(stats, writer.num_episodes, dataset)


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


def _parse_env_kwargs(text: str | None, task: str, variant: str) -> dict:
    """``--env-kwargs`` JSON, checked by building the task's env with it once."""
    import json

    from bc2rl.envs import make_env

    if not text:
        return {}
    try:
        kwargs = json.loads(text)
    except json.JSONDecodeError as e:
        raise UserError(f"--env-kwargs is not JSON ({e.msg}): pass an object such as '{{\"observe_valve\": false}}'") from None
    if not isinstance(kwargs, dict):
        raise UserError("--env-kwargs must be a JSON object of env options, e.g. '{\"observe_valve\": false}'")
    try:
        make_env(task, **{**_check_task(task, variant), **kwargs}).close()
    except (TypeError, ValueError) as e:
        raise UserError(f"--env-kwargs {text}: {str(e).split(' was raised')[0]} (the README lists the env options)") from None
    return kwargs


def _parse_hidden(hidden: str) -> list[int]:
    try:
        return [int(h) for h in hidden.split(",")]
    except ValueError:
        raise UserError(f"--hidden {hidden!r}: give layer sizes separated by commas, e.g. 400,400") from None


@app.command()
def bc(
    dataset: Path = typer.Option(..., help="LeRobot dataset of demonstrations."),
    task: str = typer.Option(..., help=TASK_HELP),
    out: Path = typer.Option(..., help="Run folder for bc_policy.pth, bc_meta.json, bc_report.json, tensorboard/."),
    epochs: int = typer.Option(30, help="Epochs at most (early stopping may end sooner)."),
    batch_size: int = typer.Option(32, help="Minibatch size."),
    lr: float = typer.Option(3e-3, help="Adam learning rate."),
    seed: int = typer.Option(0, help="Seed of the weights, the split and the shuffling."),
    loss: str = typer.Option("mse", help="mse (the thesis: on action probabilities or Gaussian means) | nll."),
    val_fraction: float = typer.Option(0.1, min=0.0, max=0.9, help="Share of episodes held out for validation."),
    patience: int = typer.Option(10, min=1, help="Stop after this many epochs without a better validation loss."),
    log_std: float | None = typer.Option(None, help="Box actions: log std of the policy (default: from the demonstrations' spread)."),
    eval_episodes: int = typer.Option(HELDOUT_EPISODES, min=0, help="Held-out evaluation episodes after training (0: none)."),
    hidden: str = typer.Option("400,400", help="Hidden layer sizes of the actor and of the critic."),
    activation: str = typer.Option("tanh", help="tanh | relu | elu."),
    ortho_init: bool = typer.Option(True, help="SB3's orthogonal initialisation."),
    continuous: bool | None = typer.Option(None, help="Train a Box-action policy (or --no-continuous: Discrete) (default: as recorded)."),
    overwrite: bool = typer.Option(False, help="Replace an existing run folder."),
) -> None:
    """Behaviour cloning: train the PPO actor on a dataset's demonstrations."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from bc2rl.bc.trainer import BCConfig, BCError, run_bc
    from bc2rl.policy.network import architecture

    _check_task(task)
    try:
        arch = architecture(_parse_hidden(hidden), activation, ortho_init)
    except ValueError as e:
        raise UserError(str(e)) from None
    cfg = BCConfig(epochs=epochs, batch_size=batch_size, learning_rate=lr, seed=seed, loss=loss,
                   val_fraction=val_fraction, patience=patience, log_std=log_std, eval_episodes=eval_episodes, arch=arch)
    env_kwargs = {} if continuous is None else {"continuous": continuous}
    columns = (TextColumn("BC"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[losses]}"), TimeElapsedColumn())
    progress = Progress(*columns, console=console)  # started at the first epoch: input errors print alone
    bar = progress.add_task("bc", total=epochs, losses="")

    def on_epoch(log) -> None:
        if not progress.live.is_started:
            progress.start()
        val = "–" if log.val_loss is None else f"{log.val_loss:.4f}"
        progress.update(bar, completed=log.epoch, losses=f"train {log.train_loss:.4f}  val {val}")

    try:
        report = run_bc(dataset, task, out, cfg, overwrite=overwrite, env_kwargs=env_kwargs, on_epoch=on_epoch)
    except BCError as e:
        raise UserError(str(e)) from None
    finally:
        if progress.live.is_started:
            progress.stop()
    _print_eval(f"BC policy {out} (best epoch {report['best_epoch']} of {report['epochs_run']})", report)


def _print_eval(title: str, metrics: dict) -> None:
    """A rich table of deterministic / stochastic evaluation metrics, with the episodes' seeds and
    how many distinct initial configurations they covered."""
    first = next((m for m in (metrics.get("deterministic"), metrics.get("stochastic")) if m), None)
    if first and "first_seed" in first:
        title += (f" (seeds {first['first_seed']:,}–{first['first_seed'] + first['episodes'] - 1:,}: "
                  f"{first['distinct_configurations']:,} distinct initial configurations)")
    table = Table(title=title)
    for col in ("mode", "episodes", "success", "95 % CI", "mean return", "mean length"):
        table.add_column(col, justify="left" if col == "mode" else "right", no_wrap=True)
    for mode in ("deterministic", "stochastic"):
        m = metrics.get(mode)
        if m:
            lo, hi = m["success_ci95"]
            table.add_row(mode, str(m["episodes"]), f"{m['success_rate']:.1%}", f"{lo:.1%}–{hi:.1%}",
                          f"{m['mean_return']:.2f}", f"{m['mean_length']:.1f}")
    console.print(table)


# ---------------------------------------------------------------------------------------- PPO
PPO_OPTION_HELP = "(default: the preset's)"
ENV_KWARGS_HELP = ("Env options on top of the variant's, as JSON, e.g. '{\"reward_mode\": \"sparse\"}' "
                   "(the README lists them).")
STABILISER_HELP = "(default: off; docs/RESULTS.md says why)"
WARM_START_HELP = "(default: bc2rl.rl.training.WARM_START_DEFAULTS; docs/RESULTS.md says why)"
RESIDUAL_TEMPERATURE_HELP = ("the base's logits are divided by this before the residual's are added "
                             "(below 1: rollouts keep closer to the base).")
RESIDUAL_STD_HELP = "the residual's initial standard deviation (the residual's mean starts at 0)."
VEC_ENV_HELP = ("auto (SubprocVecEnv when each env can have a core of its own, else DummyVecEnv) | dummy "
                "(every env in this process) | subproc.")
TORCH_THREADS_HELP = ("Torch threads while training (0: one beside env subprocesses, else torch's default; "
                      "docs/BENCHMARKS.md, \"PPO training throughput\").")
EVAL_MODE_HELP = ("Curves evaluate the stochastic policy (the one PPO trains) or the greedy one "
                  "(default: greedy, except on push-valve without observe_targets, where greedy policies stall).")


def _run_ppo(task: str, out: Path, timesteps: int, init: Path | None, variant: str | None, preset: str,
             n_envs: int, seed: int, eval_freq: int, eval_episodes: int, stochastic_eval: bool | None, checkpoint_freq: int,
             overwrite: bool, overrides: dict, stabilisers: dict, warm_start: dict, env_options: str | None,
             residual: dict | None = None, vec_env: str = "auto", torch_threads: int = 0) -> None:
    from bc2rl.rl.training import RunConfig, RunError, resolve_ppo, run_training

    try:
        ppo = resolve_ppo(preset, overrides)
    except RunError as e:
        raise UserError(str(e)) from None
    if init is not None:
        from bc2rl.bc.trainer import BCError, load_bc

        try:
            _, meta = load_bc(init)
        except BCError as e:
            raise UserError(str(e)) from None
        env_kwargs = _check_task(task, variant) if variant else meta["env_kwargs"]
    else:
        env_kwargs = _check_task(task, variant or "thesis")
    env_kwargs = {**env_kwargs, **_parse_env_kwargs(env_options, task, variant or "thesis")}
    cfg = RunConfig(task=task, timesteps=timesteps, env_kwargs=env_kwargs, preset=preset, ppo=ppo,
                    stabilisers=stabilisers, warm_start=warm_start,
                    init=None if init is None or residual else str(init), residual=residual,
                    n_envs=n_envs, vec_env=vec_env, torch_threads=torch_threads or None, seed=seed,
                    eval_freq=eval_freq, eval_episodes=eval_episodes, eval_deterministic=None if stochastic_eval is None else not stochastic_eval,
                    checkpoint_freq=checkpoint_freq)
    try:
        summary = run_training(cfg, out, overwrite=overwrite)
    except RunError as e:
        raise UserError(str(e)) from None
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted:[/] the model so far is in {out / 'ppo.zip'}")
        raise typer.Exit(130) from None
    what = f"residual PPO over {'BC' if residual['base'] == 'bc' else 'the expert'}" if residual else \
        ("BC→PPO" if init else "PPO")
    table = Table(title=f"{what} on {task}: {out}")
    for col in ("env steps", "success", "mean return", "mean length", "wall time, s"):
        table.add_column(col, justify="right")
    for row in summary["curve"]:
        table.add_row(f"{int(row['env_steps']):,}", f"{row['success_rate']:.0%}", f"{row['mean_return']:.2f}",
                      f"{row['mean_length']:.1f}", f"{row['wall_time']:.0f}")
    console.print(table)
    console.print(f"saved {out / 'ppo.zip'}, {out / 'best_model.zip'}, {out / 'curve.csv'}")


def _ppo_overrides(learning_rate, gamma, ent_coef, clip_range, clip_range_end, clip_decay_steps, n_epochs,
                   batch_size, n_steps, gae_lambda) -> dict:
    return {"learning_rate": learning_rate, "gamma": gamma, "ent_coef": ent_coef, "clip_range": clip_range,
            "clip_range_end": clip_range_end, "clip_decay_steps": clip_decay_steps, "n_epochs": n_epochs,
            "batch_size": batch_size, "n_steps": n_steps, "gae_lambda": gae_lambda}


@app.command()
def finetune(
    task: str = typer.Option(..., help=TASK_HELP),
    init: Path | None = typer.Option(None, help="BC run folder (from `cli.py bc`) whose actor starts PPO "
                                     "(with --residual bc: the frozen base)."),
    residual: str | None = typer.Option(None, help="Residual PPO: learn a correction to a base, `expert` (the "
                                        "task's scripted expert) or `bc` (the --init BC policy, frozen)."),
    residual_temperature: float = typer.Option(1.0, help="With --residual, discrete actions: " + RESIDUAL_TEMPERATURE_HELP),
    residual_std: float = typer.Option(0.1, help="With --residual, Box actions: " + RESIDUAL_STD_HELP),
    out: Path = typer.Option(..., help="Run folder."),
    timesteps: int = typer.Option(100_000, help="Env steps of PPO."),
    variant: str | None = typer.Option(None, help=VARIANT_HELP + " (default: the BC run's env options)"),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    preset: str = typer.Option("default", help="Hyper-parameters: default | thesis."),
    critic_warmup: int | None = typer.Option(None, "--critic-warmup", "--value-warmup",
                                             help="Env steps with the actor frozen while the critic learns. " + STABILISER_HELP),
    actor_lr_ramp: int | None = typer.Option(None, help="Env steps over which the actor's learning rate ramps up after the warm-up. " + STABILISER_HELP),
    bc_reg_weight: float | None = typer.Option(None, help="Initial weight of the MSE-to-BC term in PPO's loss (0: off). " + STABILISER_HELP),
    bc_reg_steps: int | None = typer.Option(None, help="Env steps over which the BC term decays to 0 (0: constant). " + STABILISER_HELP),
    target_entropy: float | None = typer.Option(None, help="Temper the loaded logits to this mean entropy (nats) over "
                                                "the demonstration states, greedy actions unchanged (0: off). " + WARM_START_HELP),
    value_pretrain: int | None = typer.Option(None, help="Epochs of regressing the critic on the demonstrations' "
                                              "discounted returns before PPO starts (0: off). " + WARM_START_HELP),
    n_envs: int = typer.Option(2, min=1, help="Parallel envs."),
    vec_env: str = typer.Option("auto", help=VEC_ENV_HELP),
    torch_threads: int = typer.Option(0, min=0, help=TORCH_THREADS_HELP),
    seed: int = typer.Option(0),
    eval_freq: int = typer.Option(2_000, help="Env steps between evaluations."),
    eval_episodes: int = typer.Option(50, help="Curve episodes per evaluation (fixed seeds)."),
    stochastic_eval: bool | None = typer.Option(None, "--stochastic-eval/--deterministic-eval", help=EVAL_MODE_HELP),
    checkpoint_freq: int = typer.Option(20_000, help="Env steps between checkpoints."),
    learning_rate: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    gamma: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    ent_coef: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    clip_range: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    clip_range_end: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    clip_decay_steps: int | None = typer.Option(None, help=PPO_OPTION_HELP),
    n_epochs: int | None = typer.Option(None, help=PPO_OPTION_HELP),
    batch_size: int | None = typer.Option(None, help=PPO_OPTION_HELP),
    n_steps: int | None = typer.Option(None, help=PPO_OPTION_HELP + " (per env)"),
    gae_lambda: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    overwrite: bool = typer.Option(False, help="Replace an existing run folder."),
) -> None:
    """Fine-tune a BC policy with PPO (warm start; the stabilisers are options), or learn a
    residual correction to the expert or to a frozen BC policy (--residual)."""
    from bc2rl.rl.training import NO_WARM_START_PREP, STABILISER_DEFAULTS

    given = {"critic_warmup_steps": critic_warmup, "actor_lr_ramp_steps": actor_lr_ramp,
             "bc_reg_weight": bc_reg_weight, "bc_reg_steps": bc_reg_steps}
    stabilisers = {k: STABILISER_DEFAULTS[k] if v is None else v for k, v in given.items()}
    spec = None
    if residual is None:
        if init is None:
            raise UserError("finetune needs --init RUN (a BC run to warm-start from) or --residual expert|bc")
        warm_start = _warm_start(target_entropy, value_pretrain)
    else:
        # the warm start's preparations are off; given explicitly, run_training refuses them in one line
        warm_start = {**NO_WARM_START_PREP, **{k: v for k, v in (("target_entropy", target_entropy),
                                                                   ("value_pretrain_epochs", value_pretrain)) if v}}
        spec = {"base": residual, "init": None if init is None else str(init), "temperature": residual_temperature,
                "std": residual_std}
    _run_ppo(task, out, timesteps, init, variant, preset, n_envs, seed, eval_freq, eval_episodes, stochastic_eval,
             checkpoint_freq, overwrite, _ppo_overrides(learning_rate, gamma, ent_coef, clip_range, clip_range_end, clip_decay_steps,
                                       n_epochs, batch_size, n_steps, gae_lambda), stabilisers, warm_start, env_kwargs,
             residual=spec, vec_env=vec_env, torch_threads=torch_threads)


@app.command()
def train(
    task: str = typer.Option(..., help=TASK_HELP),
    out: Path = typer.Option(..., help="Run folder."),
    timesteps: int = typer.Option(100_000, help="Env steps of PPO."),
    variant: str = typer.Option("thesis", help=VARIANT_HELP),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    preset: str = typer.Option("default", help="Hyper-parameters: default | thesis."),
    n_envs: int = typer.Option(2, min=1, help="Parallel envs."),
    vec_env: str = typer.Option("auto", help=VEC_ENV_HELP),
    torch_threads: int = typer.Option(0, min=0, help=TORCH_THREADS_HELP),
    seed: int = typer.Option(0),
    eval_freq: int = typer.Option(2_000, help="Env steps between evaluations."),
    eval_episodes: int = typer.Option(50, help="Curve episodes per evaluation (fixed seeds)."),
    stochastic_eval: bool | None = typer.Option(None, "--stochastic-eval/--deterministic-eval", help=EVAL_MODE_HELP),
    checkpoint_freq: int = typer.Option(20_000, help="Env steps between checkpoints."),
    learning_rate: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    gamma: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    ent_coef: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    clip_range: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    clip_range_end: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    clip_decay_steps: int | None = typer.Option(None, help=PPO_OPTION_HELP),
    n_epochs: int | None = typer.Option(None, help=PPO_OPTION_HELP),
    batch_size: int | None = typer.Option(None, help=PPO_OPTION_HELP),
    n_steps: int | None = typer.Option(None, help=PPO_OPTION_HELP + " (per env)"),
    gae_lambda: float | None = typer.Option(None, help=PPO_OPTION_HELP),
    overwrite: bool = typer.Option(False, help="Replace an existing run folder."),
) -> None:
    """PPO from scratch, with the same architecture and hyper-parameters as finetune."""
    from bc2rl.rl.training import NO_STABILISERS, NO_WARM_START_PREP

    _run_ppo(task, out, timesteps, None, variant, preset, n_envs, seed, eval_freq, eval_episodes, stochastic_eval,
             checkpoint_freq, overwrite, _ppo_overrides(learning_rate, gamma, ent_coef, clip_range, clip_range_end, clip_decay_steps,
                                       n_epochs, batch_size, n_steps, gae_lambda), dict(NO_STABILISERS), dict(NO_WARM_START_PREP),
             env_kwargs, vec_env=vec_env, torch_threads=torch_threads)


@app.command("eval")
def eval_cmd(
    model: Path = typer.Argument(..., help="PPO .zip, PPO run folder, BC run folder, or LeRobot pretrained_model "
                                 "folder (or the lerobot-train output holding it)."),
    task: str | None = typer.Option(None, help=TASK_HELP + " (default: the model's)"),
    episodes: int = typer.Option(HELDOUT_EPISODES, min=1, help="Seeded episodes per mode."),
    variant: str | None = typer.Option(None, help=VARIANT_HELP + " (default: the env options the model was trained with)"),
    gui: bool = typer.Option(False, help="Watch in the PyBullet GUI (deterministic mode only)."),
    video: Path | None = typer.Option(None, help="Write the deterministic episodes (a LeRobot policy's) to this .mp4."),
    overwrite: bool = typer.Option(False, help="Replace an existing --video file."),
    seed: int = typer.Option(HELDOUT_SEED_BASE, help="First episode seed (default: the first held-out seed, "
                             "disjoint from demonstrations, curves and expert development)."),
) -> None:
    """Success rate (95 % CI), mean return and length, deterministic and stochastic (a LeRobot
    policy: the one way it acts, its select_action)."""
    from bc2rl.envs import make_env
    from bc2rl.envs.video import FrameRecorder, VideoWriter
    from bc2rl.policy.evaluation import ModelError, check_spaces, evaluate
    from bc2rl.rl.models import load_model
    from bc2rl.teleop.keys import has_display

    if task is not None:
        _check_task(task)
    if gui and video is not None:
        raise UserError("--gui and --video are exclusive: the GUI renders no frames to record")
    if gui and not has_display():
        raise UserError("--gui needs a display (none found): use --video eval.mp4 instead")
    try:
        loaded = load_model(model, task)
        policy, run_task, env_kwargs, kind = loaded.policy, loaded.task, loaded.env_kwargs, loaded.kind
        if variant:
            env_kwargs = {**env_kwargs, **_check_task(run_task, variant)}
        render_mode = "human" if gui else ("rgb_array" if video else None)
        env = loaded.wrap(make_env(run_task, render_mode=render_mode, **env_kwargs))
        writer = VideoWriter(video, fps=env.metadata["render_fps"], overwrite=overwrite) if video else None
        check_spaces(policy, env)
    except (ModelError, FileExistsError, ValueError) as e:
        raise UserError(str(e)) from None
    try:
        modes = loaded.modes[:1] if gui else loaded.modes
        metrics = {}
        for mode in modes:
            wrapped = FrameRecorder(env, writer) if writer and mode == modes[0] else env
            metrics.update(evaluate(policy, run_task, env_kwargs, episodes, modes=(mode,), env=wrapped, seed=seed))
        if writer:
            writer.close()
    finally:
        if writer:
            writer.abort()
        env.close()
    _print_eval(f"{kind.upper()} {model} on {run_task}", metrics)
    if video:
        console.print(f"video: {video}")


BACKEND_HELP = "Where the jobs run: local (processes on this machine) | ray (an embedded Ray, or the cluster of --ray-address)."
RAY_ADDRESS_HELP = "With --backend ray: the cluster to join (default: RAY_ADDRESS, else an embedded Ray)."


@app.command("map")
def map_cmd(
    model: str = typer.Argument(..., help="PPO .zip, PPO run folder, BC run folder, or `expert` (the scripted expert)."),
    x: str = typer.Option(..., "--x", help="First axis, PARAM:LO:HI:N; PARAM: valve_x, valve_z (offsets, m), "
                          "size_scale, handle_length, handle_radius, axle_radius (the valve's size), "
                          "handle_angle (rad), friction, damping."),
    y: str | None = typer.Option(None, "--y", help="Second axis (a heatmap); without it, a success curve."),
    task: str | None = typer.Option(None, help=TASK_HELP + " (default: the model's; required for `expert`)"),
    variant: str = typer.Option("random", help=VARIANT_HELP + " (what the unmapped parameters are drawn from)"),
    episodes_per_cell: int = typer.Option(20, min=1, help="Seeded episodes per cell (the same seeds in every cell)."),
    out: Path = typer.Option(..., help="Output prefix: writes PREFIX.csv and PREFIX.png."),
    stochastic: bool | None = typer.Option(None, "--stochastic/--deterministic",
                                           help="Policy mode (default: the task's evaluation mode)."),
    seed: int = typer.Option(HELDOUT_SEED_BASE, help="First episode seed of every cell (default: the held-out range)."),
    workers: int = typer.Option(0, min=0, help="Parallel processes (0: one per core)."),
    backend: str = typer.Option("local", help=BACKEND_HELP),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
    overwrite: bool = typer.Option(False, help="Replace existing PREFIX.csv / PREFIX.png."),
) -> None:
    """Success map: a policy's success rate over a grid of valve parameters (CSV and PNG)."""
    import math

    from rich.progress import Progress

    from bc2rl.experiments.maps import EXPERT, Axis, MapError, plot_map, run_map, training_range, write_csv
    from bc2rl.policy.evaluation import ModelError, check_spaces
    from bc2rl.rl.models import load_model

    csv_path, png_path = out.with_name(out.name + ".csv"), out.with_name(out.name + ".png")
    existing = [p for p in (csv_path, png_path) if p.exists()]
    if existing and not overwrite:
        raise UserError(f"{existing[0]} already exists: pass --overwrite to replace it")
    from bc2rl.experiments.backends import BackendError, check_backend

    try:
        check_backend(backend, ray_address)
        axes = [Axis.parse(a) for a in (x, y) if a is not None]
        if model == EXPERT:
            if task is None:
                raise UserError("mapping the expert needs --task")
            run_task, label = task, "scripted expert"
            env_kwargs = _check_task(task, variant)
        else:
            loaded = load_model(Path(model), task)
            run_task = loaded.task
            env_kwargs = {**loaded.env_kwargs, **_check_task(run_task, variant)}
            env = loaded.make_env(**env_kwargs)
            try:
                check_spaces(loaded.policy, env)
            finally:
                env.close()
            label = f"{loaded.kind.upper()} {model}"
    except (BackendError, MapError, ModelError, ValueError) as e:
        raise UserError(str(e)) from None
    spec = get_task(run_task)
    deterministic = spec.evaluates_greedily(env_kwargs) if stochastic is None else not stochastic
    n_cells = math.prod(a.n for a in axes)
    with Progress(console=console, transient=True) as progress:
        bar = progress.add_task(f"map: {n_cells} cells × {episodes_per_cell} episodes", total=n_cells)
        rows = run_map(model, run_task, env_kwargs, axes, episodes_per_cell, deterministic=deterministic, seed=seed,
                       workers=workers, on_cell=lambda _: progress.advance(bar), backend=backend,
                       ray_address=ray_address)
    write_csv(rows, csv_path)
    mode = "greedy" if deterministic else "stochastic"
    plot_map(rows, axes, [training_range(run_task, variant, a.param) for a in axes],
             f"{label} on {run_task} ({variant} variant, {mode}): success over "
             f"{' × '.join(a.param for a in axes)}, {episodes_per_cell} episodes per cell", png_path)
    total = sum(r["successes"] for r in rows)
    console.print(f"{n_cells} cells, {total} of {n_cells * episodes_per_cell} episodes succeeded; wrote {csv_path} and {png_path}")


DEMO_NOISE_HELP = "Probability that the expert takes a random action instead (an imperfect operator)."
DEMO_STYLE_HELP = "precise (the expert itself) | human (the keyboard operator model: overshoot, slips, hesitations)."
BC_EPOCHS_HELP = "BC epochs (default: up to 30 with early stopping; the thesis warm-started from 1 and 10)."


@app.command()
def compare(
    task: str = typer.Option(..., help=TASK_HELP),
    out: Path = typer.Option(..., help="Compare folder (resumable: finished runs are not re-run; --seeds and --methods can grow)."),
    seeds: int = typer.Option(5, min=1, help="Seeds per method."),
    timesteps: int = typer.Option(50_000, min=1, help="PPO env steps per run."),
    variant: str = typer.Option("random", help=VARIANT_HELP),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    methods: str = typer.Option(",".join(DEFAULT_METHODS), help=f"Comma-separated, from {', '.join(METHODS)}."),
    demos: int = typer.Option(20, min=1, help="Expert demonstrations recorded for BC."),
    demo_noise: float = typer.Option(0.0, min=0.0, max=1.0, help=DEMO_NOISE_HELP),
    demo_style: str = typer.Option("precise", help=DEMO_STYLE_HELP),
    bc_epochs: int | None = typer.Option(None, min=1, help=BC_EPOCHS_HELP),
    target_entropy: float | None = typer.Option(None, help="BC→PPO: temper the loaded logits to this mean entropy, "
                                                "nats (0: off). " + WARM_START_HELP),
    value_pretrain: int | None = typer.Option(None, help="BC→PPO: epochs of critic regression on the demonstrations' "
                                              "returns (0: off). " + WARM_START_HELP),
    residual_temperature: float = typer.Option(1.0, help="Residual methods, discrete actions: " + RESIDUAL_TEMPERATURE_HELP),
    residual_std: float = typer.Option(0.1, help="Residual methods, Box actions: " + RESIDUAL_STD_HELP),
    value_warmup: int = typer.Option(RESIDUAL_VALUE_WARMUP, min=0, help="Residual methods: env steps that train only the critic."),
    lerobot_steps: int | None = typer.Option(None, min=1, help="LeRobot methods: lerobot-train steps (default: "
                                             "bc2rl.lerobot_env.train.CPU_SETTINGS)."),
    preset: str = typer.Option("default", help="Hyper-parameters: default | thesis."),
    eval_freq: int = typer.Option(2_000, min=1, help="Env steps between curve evaluations."),
    eval_episodes: int = typer.Option(50, min=1, help="Curve episodes per evaluation (fixed seeds)."),
    heldout_episodes: int = typer.Option(HELDOUT_EPISODES, min=1, help="Held-out episodes per final policy and mode."),
    stochastic_eval: bool | None = typer.Option(None, "--stochastic-eval/--deterministic-eval", help=EVAL_MODE_HELP),
    workers: int = typer.Option(0, min=0, show_default=False, help="Parallel seed processes (default: one per core)."),
    backend: str = typer.Option("local", help=BACKEND_HELP),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
) -> None:
    """PPO from scratch vs BC vs BC→PPO (and optionally BC→PPO with stabilisers, the scripted
    expert, residual PPO over it or over BC, and LeRobot's Diffusion and ACT), over seeds."""
    from rich.progress import Progress

    from bc2rl.experiments.compare import CompareConfig, markdown_table, run_compare
    from bc2rl.rl.training import PRESETS

    _check_task(task, variant)
    if preset not in PRESETS:
        raise UserError(f"unknown preset {preset!r}: choose {' or '.join(PRESETS)}")
    warm_start = _warm_start(target_entropy, value_pretrain)
    _check_style(demo_style, "--demo-style")
    try:
        cfg = CompareConfig(task=task, variant=variant, env_kwargs=_parse_env_kwargs(env_kwargs, task, variant),
                            seeds=seeds,
                            timesteps=timesteps, demos=demos,
                            demo_noise=demo_noise, demo_style=demo_style, bc_epochs=bc_epochs, preset=preset,
                            eval_freq=eval_freq, eval_episodes=eval_episodes, heldout_episodes=heldout_episodes,
                            eval_deterministic=None if stochastic_eval is None else not stochastic_eval,
                            methods=tuple(m.strip() for m in methods.split(",") if m.strip()), warm_start=warm_start,
                            residual={"temperature": residual_temperature, "std": residual_std,
                                      "value_warmup": value_warmup},
                            lerobot={} if lerobot_steps is None else {p: {"steps": lerobot_steps} for p in ("diffusion", "act")},
                            workers=workers, backend=backend, ray_address=ray_address)
        with Progress(console=console) as progress:
            bar = progress.add_task(f"compare {task} ({variant})", total=seeds)
            results = run_compare(cfg, out, on_seed_done=lambda s: progress.advance(bar))
    except ValueError as e:
        raise UserError(str(e)) from None
    console.print(markdown_table(results, cfg), soft_wrap=True)
    console.print(f"wrote {out / 'results.json'}, {out / 'results.md'}, {out / 'curves.png'}")


@app.command()
def sweep(
    task: str = typer.Option(..., help=TASK_HELP),
    out: Path = typer.Option(..., help="Sweep folder (resumable: rerun with the same settings; --trials is the total)."),
    trials: int = typer.Option(20, min=1, help="Finished trials the study aims at."),
    init: Path | None = typer.Option(None, help="BC run to fine-tune (sweeps the warm start's settings too); "
                                     "without it, PPO from scratch."),
    variant: str = typer.Option("random", help=VARIANT_HELP + " (PPO from scratch; a BC run keeps its own)"),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    timesteps: int = typer.Option(30_000, min=1, help="Env steps per trial."),
    eval_freq: int = typer.Option(2_000, min=1, help="Env steps between a trial's curve evaluations."),
    eval_episodes: int = typer.Option(30, min=1, help="Curve episodes per evaluation (the score's episodes)."),
    heldout_episodes: int = typer.Option(100, min=1, help="Held-out episodes of each trial's final policy."),
    seed: int = typer.Option(0, help="PPO seed of every trial; the sampler's seed."),
    storage: str | None = typer.Option(None, help="Optuna storage URL shared by many workers, e.g. "
                                       "sqlite:///sweep.db (default: a journal file in --out)."),
    study_name: str = typer.Option("bc2rl", help="The study's name in the storage."),
    workers: int = typer.Option(1, min=1, help="Trials at once (local processes or Ray tasks)."),
    backend: str = typer.Option("local", help=BACKEND_HELP),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
) -> None:
    """Search PPO's (and the warm start's) settings with Optuna; prints the best as a command line."""
    from rich.progress import Progress

    from bc2rl.experiments.backends import BackendError, check_backend
    from bc2rl.experiments.sweep import SweepConfig, SweepError, run_sweep

    _check_task(task, variant)
    try:
        check_backend(backend, ray_address)
        cfg = SweepConfig(task=task, trials=trials, init=None if init is None else str(init), variant=variant,
                          env_kwargs=_parse_env_kwargs(env_kwargs, task, variant), timesteps=timesteps,
                          eval_freq=eval_freq, eval_episodes=eval_episodes, heldout_episodes=heldout_episodes,
                          seed=seed, storage=storage, study_name=study_name)
        with Progress(console=console) as progress:
            bar = progress.add_task(f"sweep {task}", total=None)
            result = run_sweep(cfg, out, backend=backend, workers=workers, address=ray_address,
                               on_trial=lambda _: progress.advance(bar))
    except (BackendError, SweepError, ValueError) as e:
        raise UserError(str(e)) from None
    console.print((out / "trials.md").read_text(), soft_wrap=True)
    best = result["best"]
    if best:
        console.print(f"best: trial {best['trial']}, curve AUC {best['curve_auc']:.3f}, held-out "
                      f"{best['heldout_success']:.1%}", soft_wrap=True)
    console.print(f"wrote {out / 'trials.csv'}, {out / 'trials.md'}, {out / 'best.json'}")


@app.command()
def pipeline(
    task: str = typer.Option("reach-valve", help=TASK_HELP),
    out: Path = typer.Option(Path("runs/pipeline"), help="Run folder for every stage's output."),
    dataset: Path | None = typer.Option(None, help="Use these demonstrations instead of recording expert ones."),
    demos: int = typer.Option(20, min=1, help="Expert demonstrations to record."),
    demo_noise: float = typer.Option(0.0, min=0.0, max=1.0, help=DEMO_NOISE_HELP),
    demo_style: str = typer.Option("precise", help=DEMO_STYLE_HELP),
    bc_epochs: int | None = typer.Option(None, min=1, help=BC_EPOCHS_HELP),
    timesteps: int = typer.Option(30_000, min=1, help="PPO env steps, for fine-tuning and for PPO from scratch alike."),
    variant: str = typer.Option("random", help=VARIANT_HELP),
    seed: int = typer.Option(0),
    eval_episodes: int = typer.Option(HELDOUT_EPISODES, min=1, help="Held-out evaluation episodes per policy and mode."),
    n_envs: int = typer.Option(2, min=1, help="Parallel envs (SubprocVecEnv)."),
    overwrite: bool = typer.Option(False, help="Replace an existing run folder."),
) -> None:
    """The main job: demonstrations → BC → PPO fine-tuning, against PPO from scratch on the same budget."""
    from bc2rl.bc.trainer import BCError
    from bc2rl.experiments.pipeline import run_pipeline
    from bc2rl.rl.training import RunError

    _check_task(task, variant)
    _check_style(demo_style, "--demo-style")
    stages = {"record": 1, "bc": 2, "finetune": 3, "ppo": 4, "evaluate": 5}

    def on_stage(stage: str, text: str) -> None:
        console.print(f"[bold]\\[{stages[stage]}/5][/] {text}")

    try:
        summary = run_pipeline(task, out, dataset=dataset, demos=demos, timesteps=timesteps, seed=seed, variant=variant,
                               eval_episodes=eval_episodes, n_envs=n_envs, overwrite=overwrite, on_stage=on_stage,
                               demo_noise=demo_noise, demo_style=demo_style, bc_epochs=bc_epochs)
    except (RunError, BCError) as e:
        raise UserError(str(e)) from None
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted:[/] what finished is in {out}")
        raise typer.Exit(130) from None
    distinct = summary["metrics"]["bc"]["deterministic"]["distinct_configurations"]
    table = Table(title=f"{task} ({variant}): {summary['eval_episodes']} held-out episodes ({distinct} distinct initial "
                        f"configurations), PPO budget {timesteps:,} env steps")
    for col in ("policy", "success", "95 % CI", "stochastic", "return", "length"):
        table.add_column(col, justify="left" if col == "policy" else "right", no_wrap=True)
    for name, label in (("bc", "BC"), ("finetune", "BC→PPO"), ("ppo", "PPO from scratch")):
        det, sto = summary["metrics"][name]["deterministic"], summary["metrics"][name]["stochastic"]
        lo, hi = det["success_ci95"]
        table.add_row(label, f"{det['success_rate']:.0%}", f"{lo:.0%}–{hi:.0%}", f"{sto['success_rate']:.0%}",
                      f"{det['mean_return']:.2f}", f"{det['mean_length']:.1f}")
    console.print(table)
    console.print(f"plot: {summary['plot']}   (total {summary['total_seconds']:.0f} s; everything is in {out})")


datasets_app = typer.Typer(help="Inspect and convert datasets.", no_args_is_help=True)
app.add_typer(datasets_app, name="datasets")


@datasets_app.command("info")
def datasets_info(dataset: Path = typer.Argument(..., help="Dataset folder.")) -> None:
    """Episodes, frames, tasks, success rate, episode lengths and per-feature stats."""
    import numpy as np

    from bc2rl.datasets.lerobot_io import DatasetError, load_arrays, open_dataset, read_sidecar

    try:
        ds = open_dataset(dataset)
    except DatasetError as e:
        raise UserError(str(e)) from None
    arrays = load_arrays(ds)
    ep = arrays["episode_index"]
    ends = np.flatnonzero(np.r_[ep[1:] != ep[:-1], True])
    lengths = np.diff(np.r_[-1, ends])
    success = arrays["next.success"][ends] if "next.success" in arrays else np.zeros(len(ends), bool)
    sidecar = read_sidecar(dataset) or {}
    summary = Table(title=f"{dataset}", show_header=False)
    summary.add_row("repo id", ds.repo_id)
    summary.add_row("task", str(sidecar.get("task", "?")))
    summary.add_row("task strings", "; ".join(ds.meta.tasks.index.tolist()))
    summary.add_row("fps", str(ds.fps))
    summary.add_row("episodes", str(ds.num_episodes))
    summary.add_row("frames", str(ds.num_frames))
    summary.add_row("success rate", f"{success.mean():.1%}" if len(success) else "–")
    summary.add_row("episode length", f"mean {lengths.mean():.1f}, min {lengths.min()}, max {lengths.max()}"
                    if len(lengths) else "–")
    summary.add_row("env options", str(sidecar.get("env_kwargs", {})))
    console.print(summary)
    stats = Table(title="per-feature stats (LeRobot meta/stats.json)")
    stats.add_column("feature", overflow="fold")  # folded, never cut: the names tell the features apart
    for col in ("dtype", "shape", "mean", "std", "min", "max"):
        stats.add_column(col, no_wrap=True, justify="right" if col not in ("dtype", "shape") else "left")
    # One line per dimension (the first six), so that narrow terminals wrap no number.
    fmt = lambda v: "\n".join(f"{x:.4g}" for x in np.asarray(v, dtype=float).reshape(-1)[:6])  # noqa: E731
    for key, feat in ds.features.items():
        st = (ds.meta.stats or {}).get(key)
        if st is None or key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
            continue
        stats.add_row(key, feat["dtype"], str(tuple(feat["shape"])), fmt(st["mean"]), fmt(st["std"]),
                      fmt(st["min"]), fmt(st["max"]))
    console.print(stats)


@datasets_app.command("replay")
def datasets_replay(
    dataset: Path = typer.Argument(..., help="Dataset folder."),
    episode: int = typer.Option(0, help="Episode index."),
    gui: bool = typer.Option(False, help="Show the replay in the PyBullet GUI, at the recorded rate."),
    video: Path | None = typer.Option(None, help="Write the replay to this .mp4 file."),
    overwrite: bool = typer.Option(False, help="Replace an existing --video file."),
) -> None:
    """Re-execute an episode's actions from its recorded initial state and check it matches."""
    from bc2rl.datasets.lerobot_io import DatasetError
    from bc2rl.datasets.replay import REPLAY_TOLERANCE, replay_episode
    from bc2rl.teleop.keys import has_display

    if gui and video is not None:
        raise UserError("--gui and --video are exclusive: the GUI renders no frames to record")
    if gui and not has_display():
        raise UserError("--gui needs a display (none found): use --video replay.mp4 instead")
    try:
        result = replay_episode(dataset, episode, gui=gui, video=video, overwrite=overwrite)
    except (DatasetError, FileExistsError, ValueError) as e:
        raise UserError(str(e)) from None
    table = Table(title=f"replay of episode {episode} of {dataset}", show_header=False)
    table.add_row("frames", str(result.frames))
    table.add_row("max joint error", f"{result.max_state_error:.2e} rad")
    table.add_row("max environment-state error", f"{result.max_env_state_error:.2e}")
    table.add_row("max reward error", f"{result.max_reward_error:.2e}")
    table.add_row("success (recorded / replayed)", f"{result.recorded_success} / {result.replayed_success}")
    table.add_row("ended where the recording ended", str(result.ended_together))
    console.print(table)
    if video is not None:
        console.print(f"video: {video}")
    if not result.matches:
        err_console.print(f"[bold red]the replay does not match the recording[/] (tolerance {REPLAY_TOLERANCE:g})")
        raise typer.Exit(1)
    console.print(f"[green]the replay matches the recording[/] (tolerance {REPLAY_TOLERANCE:g})")


@datasets_app.command("export-hdf5")
def datasets_export_hdf5(
    dataset: Path = typer.Argument(..., help="Dataset folder."),
    out: Path = typer.Argument(..., help="HDF5 file to write (robomimic layout)."),
    valid_fraction: float = typer.Option(0.1, min=0.0, max=1.0, help="Share of demos in mask/valid."),
    overwrite: bool = typer.Option(False, help="Replace an existing file."),
) -> None:
    """Export a dataset to robomimic's HDF5 layout."""
    from bc2rl.datasets.hdf5 import export_hdf5
    from bc2rl.datasets.lerobot_io import DatasetError

    try:
        summary = export_hdf5(dataset, out, overwrite=overwrite, valid_fraction=valid_fraction)
    except DatasetError as e:
        raise UserError(str(e)) from None
    console.print(f"wrote {summary['episodes']} demos ({summary['frames']} frames) to {out}")


@datasets_app.command("import-hdf5")
def datasets_import_hdf5(
    hdf5: Path = typer.Argument(..., help="robomimic-layout HDF5 file written for a bc2rl task."),
    dataset: Path = typer.Argument(..., help="Dataset folder to create."),
    overwrite: bool = typer.Option(False, help="Replace an existing dataset."),
) -> None:
    """Import a robomimic-layout HDF5 file as a LeRobot dataset."""
    from bc2rl.datasets.hdf5 import import_hdf5
    from bc2rl.datasets.lerobot_io import DatasetError

    try:
        summary = import_hdf5(hdf5, dataset, overwrite=overwrite)
    except DatasetError as e:
        raise UserError(str(e)) from None
    console.print(f"imported {summary['episodes']} episodes ({summary['frames']} frames) of {summary['task']} "
                  f"into {dataset}")


@datasets_app.command("viz")
def datasets_viz(
    dataset: Path = typer.Argument(..., help="Dataset folder."),
    episode: int = typer.Option(0, help="Episode index."),
    output_dir: Path | None = typer.Option(None, help="Save a .rrd file here instead of opening the rerun viewer."),
) -> None:
    """LeRobot's rerun viewer (lerobot-dataset-viz), with videos decoded by PyAV.

    lerobot-dataset-viz itself decodes with torchcodec, which needs FFmpeg's system libraries;
    this command opens the dataset with PyAV and hands it to the same viewer code.
    """
    from lerobot.scripts.lerobot_dataset_viz import visualize_dataset

    from bc2rl.datasets.lerobot_io import DatasetError, open_dataset

    try:
        ds = open_dataset(dataset)
        if not 0 <= episode < ds.num_episodes:
            raise DatasetError(f"{dataset} has episodes 0..{ds.num_episodes - 1}; --episode {episode} is not one")
        ds = open_dataset(dataset, episodes=[episode])
    except DatasetError as e:
        raise UserError(str(e)) from None
    path = visualize_dataset(ds, episode_index=episode, save=output_dir is not None, output_dir=output_dir)
    if path is not None:
        console.print(f"saved {path}")


def main() -> None:
    """Console-script entry point: user errors become one line on stderr and exit code 2."""
    try:
        app()
    except UserError as e:
        err_console.print(f"[bold red]error:[/] {e}", soft_wrap=True, highlight=False)
        sys.exit(2)


if __name__ == "__main__":
    main()
