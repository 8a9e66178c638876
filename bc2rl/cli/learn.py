"""Commands that learn and evaluate one policy: ``bc``, ``finetune``, ``train`` and ``eval``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from bc2rl.bc.budget import DEFAULT_EPOCHS, MIN_STEPS, MIN_VAL_EPISODES
from bc2rl.cli.robot import load, real_env_factory, robot_faults
from bc2rl.cli.common import (BC_LOSS_HELP, BC_REG_TARGET_HELP, BC_REG_WHEN_HELP, BC_TERM_HELP, CLASS_WEIGHTING_HELP,
                              ENV_KWARGS_HELP, EVAL_MODE_HELP, MODEL_ENV_KWARGS_HELP, PPO_OPTION_HELP, RESIDUAL_STD_HELP,
                              RESIDUAL_TEMPERATURE_HELP, STABILISER_HELP, TASK_HELP, TORCH_THREADS_HELP, UserError,
                              VARIANT_HELP, VEC_ENV_HELP, WARM_START_HELP, check_task, overlay_env_kwargs,
                              help_panels, run_settings, parse_env_kwargs, warm_start_options, app, console)
from bc2rl.policy.evaluation import HELDOUT_EPISODES, HELDOUT_SEED_BASE, PROBE_EPISODES


def _parse_hidden(hidden: str, flag: str = "--hidden") -> list[int]:
    try:
        return [int(h) for h in hidden.split(",")]
    except ValueError:
        raise UserError(f"{flag} {hidden!r}: give layer sizes separated by commas, e.g. 400,400") from None


@app.command()
@help_panels({
    "Training": ("batch_size", "lr", "min_steps", "class_weighting", "val_fraction", "patience", "eval_episodes"),
    "The network": ("hidden", "activation", "ortho_init", "continuous", "log_std"),
    "Corrections": ("takeover_weight", "policy_frame_weight"),
})
@run_settings()
def bc(
    dataset: list[Path] = typer.Option(..., help="LeRobot dataset of demonstrations (repeat it for several: "
                                       "demonstrations and corrections, of one task and env)."),
    task: str = typer.Option(..., help=TASK_HELP),
    out: Path = typer.Option(..., help="Run folder for bc_policy.pth, bc_meta.json, bc_report.json, tensorboard/."),
    takeover_weight: float = typer.Option(1.0, min=0.0, help="Corrections: the weight of the operator's takeover frames."),
    policy_frame_weight: float = typer.Option(0.0, min=0.0, help="Corrections: the weight of the policy's own frames "
                                              "(0: left out, as HG-DAgger trains on the human segments only)."),
    epochs: int | None = typer.Option(None, help=f"Epochs at most (default: {DEFAULT_EPOCHS}, or as many as make --min-steps "
                                      "gradient steps; early stopping may end sooner)."),
    min_steps: int = typer.Option(MIN_STEPS, min=0, help="Without --epochs: train for at least this many gradient "
                                  "steps' worth of epochs (so a few demonstrations get enough updates to fit them)."),
    batch_size: int = typer.Option(32, help="Minibatch size."),
    lr: float = typer.Option(3e-3, help="Adam learning rate."),
    seed: int = typer.Option(0, help="Seed of the weights, the split and the shuffling."),
    loss: str = typer.Option("mse", help=BC_LOSS_HELP + "."),
    class_weighting: str = typer.Option("none", help=CLASS_WEIGHTING_HELP),
    val_fraction: float = typer.Option(0.1, min=0.0, max=0.9, help="Share of episodes held out for validation "
                                       f"(none when that is fewer than {MIN_VAL_EPISODES}: BC then trains its whole budget)."),
    patience: int = typer.Option(10, min=1, help="Stop after this many epochs without a better validation loss "
                                 "(without a validation split BC trains its whole budget)."),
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

    check_task(task)
    try:
        arch = architecture(_parse_hidden(hidden), activation, ortho_init)
    except ValueError as e:
        raise UserError(str(e)) from None
    cfg = BCConfig(epochs=epochs, min_steps=min_steps, batch_size=batch_size, learning_rate=lr, seed=seed, loss=loss,
                   class_weighting=class_weighting, val_fraction=val_fraction, patience=patience, log_std=log_std, eval_episodes=eval_episodes, arch=arch,
                   takeover_weight=takeover_weight, policy_frame_weight=policy_frame_weight)
    env_kwargs = {} if continuous is None else {"continuous": continuous}
    columns = (TextColumn("BC"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[losses]}"), TimeElapsedColumn())
    progress = Progress(*columns, console=console)  # started at the first epoch: input errors print alone
    bar = progress.add_task("bc", total=None, losses="")

    def on_epoch(log) -> None:
        if not progress.live.is_started:
            progress.start()
        val = "–" if log.val_loss is None else f"{log.val_loss:.4f}"
        progress.update(bar, completed=log.epoch, total=log.max_epochs, losses=f"train {log.train_loss:.4f}  val {val}")

    try:
        report = run_bc(dataset if len(dataset) > 1 else dataset[0], task, out, cfg, overwrite=overwrite,
                        env_kwargs=env_kwargs, on_epoch=on_epoch)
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


# The options finetune and train share (typer reads an Annotated alias like an inline typer.Option).
NEnvs = Annotated[int, typer.Option(min=1, help="Parallel envs.")]
VecEnvKind = Annotated[str, typer.Option(help=VEC_ENV_HELP)]
TorchThreads = Annotated[int, typer.Option(min=0, help=TORCH_THREADS_HELP)]
Seed = Annotated[int, typer.Option()]
EvalFreq = Annotated[int, typer.Option(help="Env steps between evaluations.")]
EvalEpisodes = Annotated[int, typer.Option(help="Curve episodes per evaluation (fixed seeds).")]
StochasticEval = Annotated[bool | None, typer.Option("--stochastic-eval/--deterministic-eval", help=EVAL_MODE_HELP)]
CheckpointFreq = Annotated[int, typer.Option(help="Env steps between checkpoints.")]
PPOFloat = Annotated[float | None, typer.Option(help=PPO_OPTION_HELP)]
PPOInt = Annotated[int | None, typer.Option(help=PPO_OPTION_HELP)]
PPOIntPerEnv = Annotated[int | None, typer.Option(help=PPO_OPTION_HELP + " (per env)")]
OFF_HELP = "(--algo dqn|sac; default: bc2rl.rl.offpolicy.OFFPOLICY_DEFAULTS)"
OffFloat = Annotated[float | None, typer.Option(help=OFF_HELP)]
OffInt = Annotated[int | None, typer.Option(help=OFF_HELP)]
Overwrite = Annotated[bool, typer.Option(help="Replace an existing run folder.")]
Select = Annotated[str, typer.Option(help="The model the run's folder names: final (its last weights) | best (its "
                                     "curve's best checkpoint, on the curve's own seeds).")]
Resume = Annotated[bool, typer.Option("--resume", help="Go on with the killed run in --out from its last resume "
                                      "point (one every --checkpoint-freq env steps): give its command as it was.")]


def _run_ppo(task: str, out: Path, timesteps: int, init: Path | None, variant: str | None, preset: str,
             n_envs: int, seed: int, eval_freq: int, eval_episodes: int, stochastic_eval: bool | None, checkpoint_freq: int,
             overwrite: bool, overrides: dict, stabilisers: dict, warm_start: dict, env_options: str | None,
             residual: dict | None = None, vec_env: str = "auto", torch_threads: int = 0,
             demo_resets: dict | None = None, jsrl: dict | None = None, algo: str = "ppo",
             offpolicy: dict | None = None, demos: list[Path] | None = None, select: str = "final",
             resume: bool = False) -> None:
    from bc2rl.rl.offpolicy import model_file
    from bc2rl.rl.training import START_MODEL, RunConfig, RunError, resolve_ppo, run_training

    try:
        ppo = resolve_ppo(preset, overrides if algo == "ppo" else None)
    except RunError as e:
        raise UserError(str(e)) from None
    env_kwargs = _trained_env_kwargs(task, init, variant, env_options)
    cfg = RunConfig(task=task, timesteps=timesteps, env_kwargs=env_kwargs, preset=preset, ppo=ppo,
                    stabilisers=stabilisers, warm_start=warm_start,
                    init=None if init is None or residual else str(init), residual=residual,
                    n_envs=n_envs, vec_env=vec_env, torch_threads=torch_threads or None, seed=seed,
                    eval_freq=eval_freq, eval_episodes=eval_episodes, eval_deterministic=None if stochastic_eval is None else not stochastic_eval,
                    checkpoint_freq=checkpoint_freq, demo_resets=demo_resets, jsrl=jsrl, algo=algo, offpolicy=offpolicy,
                    demos=[str(d) for d in demos] if demos else None, select=select)
    final = out / model_file(algo)
    try:
        if resume and overwrite:
            raise RunError("--resume goes on with the run in --out and --overwrite replaces it: pass one of them")
        summary = run_training(cfg, out, overwrite=overwrite, resume=resume)
    except RunError as e:
        raise UserError(str(e)) from None
    except KeyboardInterrupt:
        console.print(f"[yellow]interrupted:[/] the model so far is in {final}; --resume goes on from the last resume point")
        raise typer.Exit(130) from None
    what = f"residual PPO over {'BC' if residual['base'] == 'bc' else 'the expert'}" if residual else \
        ("BC→PPO" if init else "PPO") if algo == "ppo" else f"{algo.upper()} with demonstrations"
    what += " with resets to demonstration states" if demo_resets is not None else (" with a BC roll-in (JSRL)" if jsrl is not None else "")
    table = Table(title=f"{what} on {task}: {out}")
    for col in ("env steps", "success", "mean return", "mean length", "wall time, s"):
        table.add_column(col, justify="right")
    for row in summary["curve"]:
        table.add_row(f"{int(row['env_steps']):,}", f"{row['success_rate']:.0%}", f"{row['mean_return']:.2f}",
                      f"{row['mean_length']:.1f}", f"{row['wall_time']:.0f}")
    console.print(table)
    if "curriculum" in summary:
        c = summary["curriculum"]
        changes = ", ".join(f"{h['env_steps']:,}" for h in c["history"][1:]) or "none"
        console.print(f"curriculum: stage {c['stage']} of 0..{c['curriculum']['stages'] - 1} at the end; "
                      f"stage changes at env steps {changes}")
    console.print(f"saved {final}, {out / 'best_model.zip'}, {out / START_MODEL} (before the first update), "
                  f"{out / 'curve.csv'}")
    for line in curve_verdict(summary["curve"], final, out, summary.get("selected")):
        console.print(line, soft_wrap=True)  # whole lines: the command copies as it is


def curve_verdict(curve: list[dict], final: Path, out: Path, selected: str | None = None) -> list[str]:
    """What a finished run's curve says of its models (its own evaluation seeds, not held-out ones) and
    which file to evaluate: the final model, or the checkpoint ``selected`` (``finetune --select best``)."""
    if not curve:
        return []
    first, last = curve[0], curve[-1]
    best = max(curve, key=lambda r: r["success_rate"])
    kept = max(curve, key=lambda r: r["mean_return"])  # SB3's EvalCallback keeps the first best mean return
    lines = [f"curve (its own evaluation seeds): start {first['success_rate']:.0%}, best {best['success_rate']:.0%} at "
             f"{int(best['env_steps']):,} env steps, last {last['success_rate']:.0%}"]
    if selected is not None and selected != final.name:
        return [f"the run's model is its selected checkpoint {out / selected} (--select best: "
                f"{kept['success_rate']:.0%} at {int(kept['env_steps']):,} env steps on the curve's own seeds, the "
                f"best mean return); the final weights, {last['success_rate']:.0%} there, are {final}", *lines,
                f"evaluate on held-out seeds: python cli.py eval {out}"]
    gap = round(100 * (best["success_rate"] - last["success_rate"]))
    if gap > 3:
        lines.append(f"[yellow]the final model ends {gap} points below the curve's best[/]; {out / 'best_model.zip'} "
                     f"holds the best mean return ({kept['success_rate']:.0%} at {int(kept['env_steps']):,} env steps): "
                     "compare both on held-out seeds")
    lines.append(f"evaluate on held-out seeds: python cli.py eval {final}")
    return lines


def _trained_env_kwargs(task: str, init: Path | None, variant: str | None, env_options: str | None) -> dict:
    """The env options of the env a run trains in: the variant's, else the BC run's, then --env-kwargs."""
    if init is not None:
        from bc2rl.bc.trainer import BCError, load_bc

        try:
            _, meta = load_bc(init)
        except BCError as e:
            raise UserError(str(e)) from None
        env_kwargs = check_task(task, variant) if variant else meta["env_kwargs"]
    else:
        env_kwargs = check_task(task, variant or "thesis")
    return {**env_kwargs, **parse_env_kwargs(env_options, task, variant or "thesis")}


def _flags(names: list[str]) -> str:
    return ", ".join("--" + n.replace("_", "-") for n in names)


def _ppo_overrides(learning_rate, gamma, ent_coef, clip_range, clip_range_end, clip_decay_steps, n_epochs,
                   batch_size, n_steps, gae_lambda, learning_rate_end=None, average_last=None) -> dict:
    return {"learning_rate": learning_rate, "gamma": gamma, "ent_coef": ent_coef, "clip_range": clip_range,
            "clip_range_end": clip_range_end, "clip_decay_steps": clip_decay_steps, "n_epochs": n_epochs,
            "batch_size": batch_size, "n_steps": n_steps, "gae_lambda": gae_lambda,
            "learning_rate_end": learning_rate_end, "average_last": average_last}


#: The panels finetune and train share.
RUN_PANEL = {"Evaluation, checkpoints and parallelism": ("n_envs", "vec_env", "torch_threads", "eval_freq",
                                                         "eval_episodes", "stochastic_eval", "checkpoint_freq")}
PPO_PANEL = {"PPO's hyper-parameters": ("preset", "learning_rate", "gamma", "ent_coef", "clip_range", "clip_range_end",
                                        "clip_decay_steps", "n_epochs", "batch_size", "n_steps", "gae_lambda",
                                        "learning_rate_end", "average_last")}
#: finetune's options by purpose: the task, the data, the budget and the output come first (no panel)
FINETUNE_PANELS = {
    **RUN_PANEL,
    **PPO_PANEL,
    "The warm start and its stabilisers (ppo)": ("critic_warmup", "actor_lr_ramp", "bc_reg_weight", "bc_reg_steps",
                                                "bc_reg_loss", "bc_reg_target", "bc_reg_when", "actor_lr_scale",
                                                "target_entropy", "value_pretrain"),
    "Exploration curricula (ppo)": ("demo_resets", "jsrl", "curriculum_stages", "curriculum_threshold",
                                    "curriculum_window", "task_start_share", "jsrl_horizon"),
    "Residual PPO": ("residual", "residual_temperature", "residual_std"),
    "Off-policy learning (dqn, sac)": ("dataset", "demo_share", "n_step", "pretrain_steps", "margin", "margin_weight",
                                       "conservative_weight", "anchor_weight", "q_from_bc", "actor_from_bc", "gradient_steps", "train_freq",
                                       "buffer_size",
                                       "learning_starts", "target_update_interval", "tau", "exploration_eps",
                                       "exploration_final_eps", "exploration_fraction", "n_critics", "target_subset",
                                       "critic_hidden", "critic_activation", "takeover_penalty"),
}


@app.command()
@help_panels(FINETUNE_PANELS)
@run_settings()
def finetune(
    task: str = typer.Option(..., help=TASK_HELP),
    algo: str | None = typer.Option(None, help="ppo (from the BC actor) | dqn (Discrete actions, the demonstrations "
                                    "kept) | sac (Box actions, as RLPD). Default: dqn where the reward is sparse, the "
                                    "actions Discrete and there are demonstrations; ppo otherwise."),
    init: Path | None = typer.Option(None, help="BC run folder (`cli.py bc`): PPO's start, --residual bc's frozen base, "
                                     "or dqn's and sac's demonstrations and architecture."),
    out: Path = typer.Option(..., help="Run folder."),
    timesteps: int = typer.Option(100_000, help="Env steps of training."),
    select: Select = "final",
    variant: str | None = typer.Option(None, help=VARIANT_HELP + " (default: the BC run's env options)"),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    preset: str = typer.Option("default", help="Hyper-parameters: default | thesis."),
    critic_warmup: int | None = typer.Option(None, "--critic-warmup", "--value-warmup",
                                             help="Env steps with the actor frozen while the critic learns. " + STABILISER_HELP),
    actor_lr_ramp: int | None = typer.Option(None, help="Env steps over which the actor's learning rate ramps up after the warm-up. " + STABILISER_HELP),
    bc_reg_weight: float | None = typer.Option(None, help="Initial weight of the BC term in PPO's loss (0: off). " + BC_TERM_HELP),
    bc_reg_steps: int | None = typer.Option(None, help="Env steps over which the BC term decays to 0 (0: constant). " + BC_TERM_HELP),
    bc_reg_loss: str | None = typer.Option(None, help="The BC term: mse (between the actor's and the target's outputs) | kl "
                                           "(KL divergence from the target's action distribution). (default: mse)"),
    bc_reg_target: str | None = typer.Option(None, help=BC_REG_TARGET_HELP + " " + BC_TERM_HELP),
    bc_reg_when: str | None = typer.Option(None, help=BC_REG_WHEN_HELP + " " + BC_TERM_HELP),
    actor_lr_scale: float | None = typer.Option(None, help="Scale the actor's updates by this, in (0, 1] (a lower "
                                                "actor learning rate than the critic's). (default: 1)"),
    target_entropy: float | None = typer.Option(None, help="Temper the loaded logits to this mean entropy (nats) over "
                                                "the demonstration states, greedy actions unchanged (0: off). " + WARM_START_HELP),
    value_pretrain: int | None = typer.Option(None, help="Epochs of regressing the critic on the demonstrations' "
                                              "discounted returns before PPO starts (0: off). " + WARM_START_HELP),
    demo_resets: bool = typer.Option(False, help="Start training episodes from states along the BC run's successful "
                                     "demonstrations (replayed from their recorded seeds and actions), moved back to the "
                                     "task's own starts as the training success rises (a reverse curriculum)."),
    jsrl: bool = typer.Option(False, help="A guide roll-in (JSRL): the BC policy (greedy) acts for the first h steps of "
                              "each training episode, PPO from there; h shrinks to 0 as the training success rises."),
    curriculum_stages: int | None = typer.Option(None, help="--demo-resets/--jsrl: stages of the curriculum, the last "
                                                 "the task's own starts (stage s starts 1-(s+1)/stages along the "
                                                 "demonstrations or the horizon). (default: 5)"),
    curriculum_threshold: float | None = typer.Option(None, help="--demo-resets/--jsrl: move to the next stage when "
                                                      "the success rate over the last --curriculum-window training "
                                                      "episodes started at this one reaches this. (default: 0.6)"),
    curriculum_window: int | None = typer.Option(None, help="--demo-resets/--jsrl: episodes the success rate is "
                                                 "measured over. (default: 20)"),
    task_start_share: float | None = typer.Option(None, help="--demo-resets/--jsrl: share of the training episodes "
                                                  "that start from the task's own starts throughout. (default: 0.1)"),
    jsrl_horizon: int | None = typer.Option(None, help="--jsrl: the guide's steps at the start of the curriculum's "
                                            "scale (default: the demonstrations' median length)."),
    residual: str | None = typer.Option(None, help="Residual PPO: learn a correction to a base, `expert` (the "
                                        "task's scripted expert) or `bc` (the --init BC policy, frozen)."),
    residual_temperature: float = typer.Option(1.0, help="With --residual, discrete actions: " + RESIDUAL_TEMPERATURE_HELP),
    residual_std: float = typer.Option(0.1, help="With --residual, Box actions: " + RESIDUAL_STD_HELP),
    n_envs: Annotated[int | None, typer.Option(min=1, help="Parallel envs (default: 2 for ppo, 1 for dqn and sac).")] = None,
    vec_env: VecEnvKind = "auto",
    torch_threads: TorchThreads = 0,
    seed: Seed = 0,
    eval_freq: EvalFreq = 2_000,
    eval_episodes: EvalEpisodes = 50,
    stochastic_eval: StochasticEval = None,
    checkpoint_freq: CheckpointFreq = 20_000,
    learning_rate: PPOFloat = None,
    gamma: PPOFloat = None,
    ent_coef: PPOFloat = None,
    clip_range: PPOFloat = None,
    clip_range_end: PPOFloat = None,
    clip_decay_steps: PPOInt = None,
    n_epochs: PPOInt = None,
    batch_size: PPOInt = None,
    n_steps: PPOIntPerEnv = None,
    gae_lambda: PPOFloat = None,
    dataset: list[Path] | None = typer.Option(None, help="--algo dqn|sac: a demonstration dataset (repeat it for "
                                              "several), replayed in the trained env for its rewards (instead of "
                                              "--init's datasets)."),
    demo_share: OffFloat = None,
    n_step: OffInt = None,
    pretrain_steps: OffInt = None,
    margin: Annotated[float | None, typer.Option(help="dqn: DQfD's margin of the demonstrated action's value. " + OFF_HELP)] = None,
    margin_weight: Annotated[float | None, typer.Option(help="dqn: the weight λ of DQfD's margin loss (0: off). " + OFF_HELP)] = None,
    conservative_weight: Annotated[float | None, typer.Option(help="dqn: the weight of CQL's regulariser, logsumexp Q − "
                                                              "Q of the batch's action (0: off). " + OFF_HELP)] = None,
    anchor_weight: Annotated[float | None, typer.Option(help="dqn: the weight of DQfD's margin loss on the online "
                                                        "transitions, toward the start's greedy action (the Q network "
                                                        "after pre-training; 0: off). " + OFF_HELP)] = None,
    q_from_bc: Annotated[bool | None, typer.Option("--q-from-bc/--no-q-from-bc", help="dqn: start the Q network "
                                                   "from the --init BC actor's layers. " + OFF_HELP)] = None,
    actor_from_bc: Annotated[bool | None, typer.Option("--actor-from-bc/--no-actor-from-bc", help="sac: start the "
                                                       "actor from the --init BC run's (Box actions: bc "
                                                       "--continuous). " + OFF_HELP)] = None,
    gradient_steps: OffInt = None,
    train_freq: OffInt = None,
    buffer_size: OffInt = None,
    learning_starts: OffInt = None,
    target_update_interval: Annotated[int | None, typer.Option(help="dqn: env steps between target updates. " + OFF_HELP)] = None,
    tau: OffFloat = None,
    exploration_eps: Annotated[float | None, typer.Option(help="dqn: ε at the start. " + OFF_HELP)] = None,
    exploration_final_eps: Annotated[float | None, typer.Option(help="dqn: ε at the end of its decay. " + OFF_HELP)] = None,
    exploration_fraction: Annotated[float | None, typer.Option(help="dqn: share of the run over which ε decays. " + OFF_HELP)] = None,
    learning_rate_end: Annotated[float | None, typer.Option(help="The learning rate decays linearly to this by the "
                                                            "last env step (equal to the rate: constant; dqn's "
                                                            "default 0 where the reward is sparse, constant where "
                                                            "it is shaped; ppo's and sac's constant).")] = None,
    average_last: Annotated[float | None, typer.Option(help="ppo, dqn: the final model is the average of the weights "
                                                       "(ppo: the policy's, dqn: the Q network's) over this last "
                                                       "share of the run (0: off; dqn's default 0.5 where its rate "
                                                       "decays to 0, off where it is constant; ppo's off).")] = None,
    n_critics: Annotated[int | None, typer.Option(help="sac: critics in the ensemble. " + OFF_HELP)] = None,
    target_subset: Annotated[int | None, typer.Option(help="sac: critics the target's minimum takes, drawn at random. " + OFF_HELP)] = None,
    critic_hidden: Annotated[str | None, typer.Option(help="sac: the critics' hidden layer sizes, e.g. 256,256 "
                                                      "(RLPD's, the default; the actor's are BC's). " + OFF_HELP)] = None,
    critic_activation: Annotated[str | None, typer.Option(help="sac: the critics' activation (relu, RLPD's, the "
                                                          "default; tanh or elu). " + OFF_HELP)] = None,
    takeover_penalty: Annotated[float | None, typer.Option(help="Corrections (RLIF): subtracted from the reward of each "
                                                           "policy step an operator took over from. " + OFF_HELP)] = None,
    overwrite: Overwrite = False,
    resume: Resume = False,
) -> None:
    """Fine-tune a BC policy with PPO (warm start; the stabilisers are options), learn a residual
    correction to the expert or to a frozen BC policy (--residual), or learn off-policy with the
    demonstrations kept in every batch (--algo dqn|sac)."""
    from bc2rl.rl.offpolicy import ALGOS, default_algo
    from bc2rl.rl.training import NO_STABILISERS, NO_WARM_START_PREP, STABILISER_DEFAULTS

    ppo_only = {"residual": residual, "critic_warmup": critic_warmup, "actor_lr_ramp": actor_lr_ramp,
                "bc_reg_weight": bc_reg_weight, "bc_reg_steps": bc_reg_steps, "bc_reg_loss": bc_reg_loss,
                "bc_reg_target": bc_reg_target, "bc_reg_when": bc_reg_when, "actor_lr_scale": actor_lr_scale,
                "target_entropy": target_entropy, "value_pretrain": value_pretrain, "ent_coef": ent_coef,
                "clip_range": clip_range, "clip_range_end": clip_range_end, "clip_decay_steps": clip_decay_steps,
                "n_epochs": n_epochs, "n_steps": n_steps, "gae_lambda": gae_lambda,
                "preset": None if preset == "default" else preset, "demo_resets": demo_resets or None,
                "jsrl": jsrl or None}
    ppo_given = [k for k, v in ppo_only.items() if v is not None]
    if algo is None:
        algo = "ppo" if ppo_given else default_algo(_trained_env_kwargs(task, init, variant, env_kwargs),
                                                   bool(init or dataset))
        if algo != "ppo":
            console.print(f"--algo {algo}: the reward is sparse and the actions Discrete, where DQN with the "
                          "demonstrations kept measured best (docs/results/few-demos.md, \"Few demonstrations\"); "
                          "--algo ppo for PPO", highlight=False)
    if algo not in ALGOS:
        raise UserError(f"unknown --algo {algo!r}: choose {', '.join(ALGOS)}")
    off = {"demo_share": demo_share, "n_step": n_step, "pretrain_steps": pretrain_steps, "margin": margin,
           "margin_weight": margin_weight, "conservative_weight": conservative_weight,
           "anchor_weight": anchor_weight, "q_from_bc": q_from_bc,
           "actor_from_bc": actor_from_bc,
           "gradient_steps": gradient_steps,
           "train_freq": train_freq, "buffer_size": buffer_size, "learning_starts": learning_starts,
           "target_update_interval": target_update_interval, "tau": tau, "exploration_initial_eps": exploration_eps,
           "exploration_final_eps": exploration_final_eps, "exploration_fraction": exploration_fraction,
           "n_critics": n_critics, "target_subset": target_subset, "takeover_penalty": takeover_penalty,
           "critic_hidden": _parse_hidden(critic_hidden, "--critic-hidden") if critic_hidden else None,
           "critic_activation": critic_activation}
    off_given = [k for k, v in off.items() if v is not None] + (["dataset"] if dataset else [])
    if algo == "ppo" and off_given:
        raise UserError(f"{_flags(off_given)} {'is' if len(off_given) == 1 else 'are'} for --algo dqn or sac: "
                        "pass --algo dqn|sac, or drop them")
    if algo != "ppo":
        shared = {"learning_rate": learning_rate, "gamma": gamma, "batch_size": batch_size,
                  "learning_rate_end": learning_rate_end, "average_last": average_last}
        if ppo_given:
            raise UserError(f"{_flags(ppo_given)} {'is' if len(ppo_given) == 1 else 'are'} PPO's: --algo {algo} takes none "
                            "(drop them)")
        if init is None and not dataset:
            raise UserError(f"--algo {algo} needs demonstrations: pass --dataset DIR (or --init BC_RUN, its datasets)")
        overrides = {k: v for k, v in {**off, **shared}.items() if v is not None}
        _run_ppo(task, out, timesteps, init, variant, preset, n_envs or 1, seed, eval_freq, eval_episodes,
                 stochastic_eval, checkpoint_freq, overwrite, {}, dict(NO_STABILISERS), dict(NO_WARM_START_PREP),
                 env_kwargs, vec_env=vec_env, torch_threads=torch_threads, algo=algo, offpolicy=overrides,
                 demos=dataset, select=select, resume=resume)
        return

    given = {"critic_warmup_steps": critic_warmup, "actor_lr_ramp_steps": actor_lr_ramp, "bc_reg_weight": bc_reg_weight,
             "bc_reg_steps": bc_reg_steps, "bc_reg_loss": bc_reg_loss, "bc_reg_target": bc_reg_target,
             "bc_reg_when": bc_reg_when, "actor_lr_scale": actor_lr_scale}
    # a residual run has no warm-started actor for the default BC term; given explicitly, it is refused
    defaults = STABILISER_DEFAULTS if residual is None else NO_STABILISERS
    stabilisers = {**defaults, **{k: v for k, v in given.items() if v is not None}}
    spec = None
    if residual is None:
        if init is None:
            raise UserError("finetune needs --init RUN (a BC run to warm-start from) or --residual expert|bc")
        warm_start = warm_start_options(target_entropy, value_pretrain)
    else:
        # the warm start's preparations are off; given explicitly, run_training refuses them in one line
        warm_start = {**NO_WARM_START_PREP, **{k: v for k, v in (("target_entropy", target_entropy),
                                                                   ("value_pretrain_epochs", value_pretrain)) if v}}
        spec = {"base": residual, "init": None if init is None else str(init), "temperature": residual_temperature,
                "std": residual_std}
    explore = _exploration_options(demo_resets, jsrl, curriculum_stages, curriculum_threshold, curriculum_window,
                                   task_start_share, jsrl_horizon)
    _run_ppo(task, out, timesteps, init, variant, preset, n_envs or 2, seed, eval_freq, eval_episodes, stochastic_eval,
             checkpoint_freq, overwrite, _ppo_overrides(learning_rate, gamma, ent_coef, clip_range, clip_range_end, clip_decay_steps,
                                       n_epochs, batch_size, n_steps, gae_lambda, learning_rate_end, average_last),
             stabilisers, warm_start, env_kwargs,
             residual=spec, vec_env=vec_env, torch_threads=torch_threads,
             demo_resets=explore if demo_resets else None, jsrl=explore if jsrl else None, select=select,
             resume=resume)


def _exploration_options(demo_resets: bool, jsrl: bool, stages, threshold, window, share, horizon) -> dict | None:
    """The curriculum settings of --demo-resets / --jsrl (run_training checks them), or None; its
    options refused in one line without either."""
    from bc2rl.rl.training import DEMO_RESETS_DEFAULTS, JSRL_DEFAULTS

    given = {"stages": stages, "threshold": threshold, "window": window, "task_share": share}
    if not (demo_resets or jsrl):
        named = [f"--{k}" for k, v in (("curriculum-stages", stages), ("curriculum-threshold", threshold),
                                       ("curriculum-window", window), ("task-start-share", share),
                                       ("jsrl-horizon", horizon)) if v is not None]
        if named:
            raise UserError(f"{', '.join(named)} set the curriculum of --demo-resets or --jsrl: add one of them")
        return None
    if horizon is not None and not jsrl:
        raise UserError("--jsrl-horizon sizes the guide's roll-in: add --jsrl, or drop it")
    defaults = JSRL_DEFAULTS if jsrl else DEMO_RESETS_DEFAULTS
    return {**defaults, **{k: v for k, v in given.items() if v is not None},
            **({"horizon": horizon} if jsrl else {})}


@app.command()
@help_panels({**RUN_PANEL, **PPO_PANEL})
@run_settings()
def train(
    task: str = typer.Option(..., help=TASK_HELP),
    out: Path = typer.Option(..., help="Run folder."),
    timesteps: int = typer.Option(100_000, help="Env steps of PPO."),
    select: Select = "final",
    variant: str = typer.Option("thesis", help=VARIANT_HELP),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    preset: str = typer.Option("default", help="Hyper-parameters: default | thesis."),
    n_envs: NEnvs = 2,
    vec_env: VecEnvKind = "auto",
    torch_threads: TorchThreads = 0,
    seed: Seed = 0,
    eval_freq: EvalFreq = 2_000,
    eval_episodes: EvalEpisodes = 50,
    stochastic_eval: StochasticEval = None,
    checkpoint_freq: CheckpointFreq = 20_000,
    learning_rate: PPOFloat = None,
    gamma: PPOFloat = None,
    ent_coef: PPOFloat = None,
    clip_range: PPOFloat = None,
    clip_range_end: PPOFloat = None,
    clip_decay_steps: PPOInt = None,
    n_epochs: PPOInt = None,
    batch_size: PPOInt = None,
    n_steps: PPOIntPerEnv = None,
    gae_lambda: PPOFloat = None,
    learning_rate_end: Annotated[float | None, typer.Option(help="The learning rate decays linearly to this by the "
                                                            "last env step (default: constant).")] = None,
    average_last: Annotated[float | None, typer.Option(help="The final model is the average of the policy's weights "
                                                       "over this last share of the run (default: 0, off).")] = None,
    overwrite: Overwrite = False,
    resume: Resume = False,
) -> None:
    """PPO from scratch, with the same architecture and hyper-parameters as finetune."""
    from bc2rl.rl.training import NO_STABILISERS, NO_WARM_START_PREP

    _run_ppo(task, out, timesteps, None, variant, preset, n_envs, seed, eval_freq, eval_episodes, stochastic_eval,
             checkpoint_freq, overwrite, _ppo_overrides(learning_rate, gamma, ent_coef, clip_range, clip_range_end, clip_decay_steps,
                                       n_epochs, batch_size, n_steps, gae_lambda, learning_rate_end, average_last),
             dict(NO_STABILISERS), dict(NO_WARM_START_PREP),
             env_kwargs, vec_env=vec_env, torch_threads=torch_threads, resume=resume, select=select)


@app.command()
@run_settings()
def dagger(
    init: Path = typer.Option(..., help="The BC run to start from (its demonstrations stay in every retraining)."),
    out: Path = typer.Option(..., help="Folder for round_<r>/corrections, round_<r>/bc, rounds.csv and rounds.json "
                             "(an existing one resumes)."),
    rounds: int = typer.Option(5, min=1, help="Rounds of correction and retraining."),
    episodes_per_round: int = typer.Option(5, min=1, help="Corrected episodes per round."),
    seed: int = typer.Option(0, help="Seed of every retraining."),
    eval_episodes: int = typer.Option(HELDOUT_EPISODES, min=1, help="Held-out episodes of each round's evaluation."),
    probe_episodes: int = typer.Option(PROBE_EPISODES, min=0, help="Held-out episodes on which the stand-in operator "
                                       "watches each round's policy, nothing recorded: its takeover rate on episodes "
                                       "that stay the same from round to round (0: none)."),
) -> None:
    """HG-DAgger, headless: the scripted expert corrects the policy, BC retrains on the demonstrations and every
    round's takeovers, the held-out success is measured; one row per round."""
    from bc2rl.bc.trainer import BCError
    from bc2rl.experiments.dagger import run_dagger
    from bc2rl.policy.evaluation import ModelError

    table = Table(title=f"HG-DAgger from {init} ({episodes_per_round} corrected episodes a round)")
    for col in ("round", "takeover rate", "probed takeover rate", "labelled frames", "success", "95 % CI"):
        table.add_column(col, justify="right")

    def row(r) -> None:
        lo, hi = r.success_ci95
        rate = f"{r.takeover_rate:.1%} ({r.takeover_frames} of {r.frames})" if r.round else "–"
        probe = "–" if r.probe_takeover_rate is None else f"{r.probe_takeover_rate:.1%} ({r.probe_episodes} episodes)"
        table.add_row(str(r.round), rate, probe, str(r.labelled_frames), f"{r.success_rate:.1%}", f"{lo:.1%}–{hi:.1%}")
        console.print(f"round {r.round}: success {r.success_rate:.1%} on {r.episodes} held-out episodes", highlight=False)

    try:
        run_dagger(init, out, rounds, episodes_per_round, seed=seed, eval_episodes=eval_episodes, on_round=row,
                   probe_episodes=probe_episodes)
    except (BCError, ModelError, ValueError) as e:
        raise UserError(str(e)) from None
    console.print(table)
    console.print(f"rounds: {out / 'rounds.csv'}")


@app.command("eval")
def eval_cmd(
    model: Path = typer.Argument(..., help="Model .zip, PPO/DQN/SAC run folder, BC run folder, or LeRobot pretrained_model "
                                 "folder (or the lerobot-train output holding it)."),
    task: str | None = typer.Option(None, help=TASK_HELP + " (default: the model's)"),
    episodes: int = typer.Option(HELDOUT_EPISODES, min=1, help="Seeded episodes per mode."),
    variant: str | None = typer.Option(None, help=VARIANT_HELP + " (default: the env options the model was trained with)"),
    env_options: str | None = typer.Option(None, "--env-kwargs", help=MODEL_ENV_KWARGS_HELP),
    gui: bool = typer.Option(False, help="Watch in the PyBullet GUI (deterministic mode only)."),
    video: Path | None = typer.Option(None, help="Write the deterministic episodes (a LeRobot policy's) to this .mp4."),
    overwrite: bool = typer.Option(False, help="Replace an existing --video file."),
    seed: int = typer.Option(HELDOUT_SEED_BASE, help="First episode seed (default: the first held-out seed, "
                             "disjoint from demonstrations, curves and expert development)."),
    robot: str | None = typer.Option(None, help="Deploy on the real arm (a setup file or a port; docs/REAL.md): "
                                     "the first mode only, the operator setting the valve before each episode "
                                     "and, without a valve sensor, confirming each success (y/n)."),
    keys_file: Path | None = typer.Option(None, help="--robot: the operator's keys from a file (else the keyboard)."),
) -> None:
    """Success rate (95 % CI), mean return and length, deterministic and stochastic (a LeRobot
    policy: the one way it acts, its select_action); on the real arm with --robot."""
    from bc2rl.envs import make_env
    from bc2rl.envs.video import FrameRecorder, VideoWriter
    from bc2rl.policy.evaluation import ModelError, check_spaces, evaluate
    from bc2rl.rl.models import load_model
    from bc2rl.teleop.keys import has_display

    if task is not None:
        check_task(task)
    if gui and video is not None:
        raise UserError("--gui and --video are exclusive: the GUI renders no frames to record")
    if gui and not has_display():
        raise UserError("--gui needs a display (none found): use --video eval.mp4 instead")
    try:
        loaded = load_model(model, task)
        policy, run_task, env_kwargs, kind = loaded.policy, loaded.task, loaded.env_kwargs, loaded.kind
        if variant:
            env_kwargs = {**env_kwargs, **check_task(run_task, variant)}
        env_kwargs = {**env_kwargs, **overlay_env_kwargs(env_options, run_task, env_kwargs)}
        render_mode = "human" if gui else ("rgb_array" if video else None)
        if robot is not None:
            if gui or video is not None:
                raise UserError("--robot deploys on the real arm: drop --gui and --video")
            with robot_faults():
                env = loaded.wrap(real_env_factory(load(robot), keys_file, judged=True)(run_task, env_kwargs))
        else:
            env = loaded.wrap(make_env(run_task, render_mode=render_mode, **env_kwargs))
        writer = VideoWriter(video, fps=env.metadata["render_fps"], overwrite=overwrite) if video else None
        check_spaces(policy, env)
    except (ModelError, FileExistsError, ValueError) as e:
        raise UserError(str(e)) from None
    try:
        modes = loaded.modes[:1] if gui or robot is not None else loaded.modes
        metrics = {}
        for mode in modes:
            wrapped = FrameRecorder(env, writer) if writer and mode == modes[0] else env
            with robot_faults():
                metrics.update(evaluate(policy, run_task, env_kwargs, episodes, modes=(mode,), env=wrapped, seed=seed))
        if writer:
            writer.close()
    finally:
        if writer:
            writer.abort()
        env.close()
    where = f" on the real arm ({robot})" if robot is not None else ""
    _print_eval(f"{kind.upper()} {loaded.file or model} on {run_task}{where}", metrics)
    if video:
        console.print(f"video: {video}")

