"""Commands that run many jobs: ``map``, ``compare``, ``sweep`` and the main job, ``pipeline``."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from bc2rl.bc.budget import DEFAULT_EPOCHS, MIN_STEPS
from bc2rl.cli.common import (BC_LOSS_HELP, BC_REG_TARGET_HELP, BC_REG_WHEN_HELP, BC_TERM_HELP, CLASS_WEIGHTING_HELP,
                              ENV_KWARGS_HELP, EVAL_MODE_HELP, MODEL_ENV_KWARGS_HELP, RESIDUAL_STD_HELP,
                              RESIDUAL_TEMPERATURE_HELP, TASK_HELP, UserError, VARIANT_HELP, WARM_START_HELP, check_style, check_task,
                              help_panels, run_settings, overlay_env_kwargs, parse_env_kwargs, warm_start_options, app, console)
from bc2rl.envs import get_task
from bc2rl.experiments.compare import DEFAULT_METHODS, METHODS, RESIDUAL_VALUE_WARMUP
from bc2rl.policy.evaluation import HELDOUT_EPISODES, HELDOUT_SEED_BASE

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
    env_options: str | None = typer.Option(None, "--env-kwargs", help=MODEL_ENV_KWARGS_HELP),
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
            env_kwargs = check_task(task, variant)
            env_kwargs = {**env_kwargs, **overlay_env_kwargs(env_options, run_task, env_kwargs)}
        else:
            loaded = load_model(Path(model), task)
            run_task = loaded.task
            env_kwargs = {**loaded.env_kwargs, **check_task(run_task, variant)}
            env_kwargs = {**env_kwargs, **overlay_env_kwargs(env_options, run_task, env_kwargs)}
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
    try:
        with Progress(console=console, transient=True) as progress:
            bar = progress.add_task(f"map: {n_cells} cells × {episodes_per_cell} episodes", total=n_cells)
            rows = run_map(model, run_task, env_kwargs, axes, episodes_per_cell, deterministic=deterministic, seed=seed,
                           workers=workers, on_cell=lambda _: progress.advance(bar), backend=backend,
                           ray_address=ray_address)
    except MapError as e:
        raise UserError(str(e)) from None
    write_csv(rows, csv_path)
    mode = "greedy" if deterministic else "stochastic"
    plot_map(rows, axes, [training_range(run_task, variant, a.param) for a in axes],
             f"{label} on {run_task} ({variant} variant, {mode}): success over "
             f"{' × '.join(a.param for a in axes)}, {episodes_per_cell} episodes per cell", png_path)
    total = sum(r["successes"] for r in rows)
    console.print(f"{n_cells} cells, {total} of {n_cells * episodes_per_cell} episodes succeeded; wrote {csv_path} and {png_path}")


DEMO_NOISE_HELP = "Probability that the expert takes a random action instead (an imperfect operator)."
DEMO_STYLE_HELP = "precise (the expert itself) | human (the keyboard operator model: overshoot, slips, hesitations)."
BC_EPOCHS_HELP = (f"BC epochs (default: BC's, at most {DEFAULT_EPOCHS} or {MIN_STEPS:,} gradient steps' worth, "
                  "with early stopping; the thesis warm-started from 1 and 10).")


def _json_option(text: str | None, flag: str, nested: bool = True) -> dict:
    """A JSON option's object: of objects keyed by algorithm (``nested``), or of values."""
    import json

    example = '\'{"dqn": {"n_step": 10}}\'' if nested else '\'{"learning_rate_end": 0.0}\''
    if text is None:
        return {}
    try:
        value = json.loads(text)
    except json.JSONDecodeError as e:
        raise UserError(f"{flag} is not JSON ({e.msg}): give an object, e.g. {example}") from None
    if not isinstance(value, dict) or (nested and not all(isinstance(v, dict) for v in value.values())):
        raise UserError(f"{flag} must be a JSON object{' of objects' if nested else ''}, e.g. {example}")
    return value


@app.command()
@help_panels({
    "Demonstrations": ("demos", "demo_noise", "demo_style", "demo_draw"),
    "Behaviour cloning": ("bc_epochs", "bc_class_weighting", "bc_loss", "bc_val_fraction", "lerobot_steps"),
    "The warm start and its stabilisers (ppo)": ("target_entropy", "value_pretrain", "value_warmup", "bc_reg_weight",
                                                "bc_reg_steps", "bc_reg_loss", "bc_reg_target", "bc_reg_when",
                                                "actor_lr_scale"),
    "Residual PPO and exploration curricula": ("residual_temperature", "residual_std", "curriculum_threshold",
                                               "task_start_share"),
    "Hyper-parameters": ("ppo_kwargs", "offpolicy_kwargs"),
    "Evaluation": ("eval_freq", "eval_episodes", "heldout_episodes", "stochastic_eval"),
    "Where the runs go": ("workers", "backend", "ray_address"),
})
@run_settings()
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
    demo_draw: str = typer.Option("per-seed", help="per-seed: each seed records its own demonstrations (seed k from "
                                  "episode seed 10,000 + 1,000 k), so the intervals cover which demonstrations a user "
                                  "records; fixed: every seed learns from one set, from episode seed 0 (compares made "
                                  "before this option)."),
    bc_epochs: int | None = typer.Option(None, min=1, help=BC_EPOCHS_HELP),
    bc_class_weighting: str = typer.Option("none", help="BC: " + CLASS_WEIGHTING_HELP),
    bc_loss: str | None = typer.Option(None, help="BC: " + BC_LOSS_HELP + " (default: bc's)."),
    bc_val_fraction: float | None = typer.Option(None, help="BC: the share of episodes held out for validation and "
                                                 "early stopping (0: none, BC trains its whole budget on them all; "
                                                 "default: bc's)."),
    target_entropy: float | None = typer.Option(None, help="BC→PPO: temper the loaded logits to this mean entropy, "
                                                "nats (0: off). " + WARM_START_HELP),
    value_pretrain: int | None = typer.Option(None, help="BC→PPO: epochs of critic regression on the demonstrations' "
                                              "returns (0: off). " + WARM_START_HELP),
    bc_reg_weight: float | None = typer.Option(None, min=0.0, help="BC→PPO: initial weight of a BC term in PPO's loss "
                                               "(0: off). " + BC_TERM_HELP),
    bc_reg_steps: int | None = typer.Option(None, min=0, help="BC→PPO: env steps over which the BC term decays to 0 "
                                            "(0: constant). " + BC_TERM_HELP),
    bc_reg_loss: str | None = typer.Option(None, help="BC→PPO: the BC term, mse | kl (KL divergence from the target's "
                                           "action distribution). " + BC_TERM_HELP),
    bc_reg_target: str | None = typer.Option(None, help="BC→PPO: " + BC_REG_TARGET_HELP + " " + BC_TERM_HELP),
    bc_reg_when: str | None = typer.Option(None, help="BC→PPO: " + BC_REG_WHEN_HELP + " " + BC_TERM_HELP),
    actor_lr_scale: float | None = typer.Option(None, help="BC→PPO: scale the actor's updates by this, in (0, 1] (default: 1)."),
    residual_temperature: float = typer.Option(1.0, help="Residual methods, discrete actions: " + RESIDUAL_TEMPERATURE_HELP),
    residual_std: float = typer.Option(0.1, help="Residual methods, Box actions: " + RESIDUAL_STD_HELP),
    value_warmup: int = typer.Option(RESIDUAL_VALUE_WARMUP, min=0, help="Residual methods: env steps that train only the critic."),
    lerobot_steps: int | None = typer.Option(None, min=1, help="LeRobot methods: lerobot-train steps (default: "
                                             "bc2rl.lerobot_env.train.CPU_SETTINGS)."),
    curriculum_threshold: float | None = typer.Option(None, help="bc_ppo_resets/bc_ppo_jsrl: the training success "
                                                      "rate that moves the curriculum to its next stage (default: 0.6)."),
    task_start_share: float | None = typer.Option(None, help="bc_ppo_resets/bc_ppo_jsrl: share of the training "
                                                  "episodes from the task's own starts throughout (default: 0.1)."),
    offpolicy_kwargs: str | None = typer.Option(None, help="dqn_demo / sac_demo: hyper-parameters over "
                                                "bc2rl.rl.offpolicy.OFFPOLICY_DEFAULTS, as JSON keyed by algorithm, "
                                                "e.g. '{\"dqn\": {\"n_step\": 10}}'."),
    preset: str = typer.Option("default", help="Hyper-parameters: default | thesis."),
    ppo_kwargs: str | None = typer.Option(None, help="Every PPO method's hyper-parameters over the preset's "
                                          "(bc2rl.rl.training.PRESETS), as JSON, e.g. '{\"learning_rate_end\": 0.0, "
                                          "\"average_last\": 0.5}'."),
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
    from bc2rl.rl.training import PRESETS, STABILISER_DEFAULTS

    check_task(task, variant)
    if preset not in PRESETS:
        raise UserError(f"unknown preset {preset!r}: choose {' or '.join(PRESETS)}")
    warm_start = warm_start_options(target_entropy, value_pretrain)
    given = {"bc_reg_weight": bc_reg_weight, "bc_reg_steps": bc_reg_steps, "bc_reg_loss": bc_reg_loss,
             "bc_reg_target": bc_reg_target, "bc_reg_when": bc_reg_when, "actor_lr_scale": actor_lr_scale}
    check_style(demo_style, "--demo-style")
    try:
        cfg = CompareConfig(task=task, variant=variant, env_kwargs=parse_env_kwargs(env_kwargs, task, variant),
                            seeds=seeds,
                            timesteps=timesteps, demos=demos,
                            demo_noise=demo_noise, demo_style=demo_style, demo_draw=demo_draw, bc_epochs=bc_epochs,
                            bc_class_weighting=bc_class_weighting, bc_loss=bc_loss, bc_val_fraction=bc_val_fraction,
                            preset=preset,
                            eval_freq=eval_freq, eval_episodes=eval_episodes, heldout_episodes=heldout_episodes,
                            eval_deterministic=None if stochastic_eval is None else not stochastic_eval,
                            methods=tuple(m.strip() for m in methods.split(",") if m.strip()), warm_start=warm_start,
                            stabilisers={**STABILISER_DEFAULTS, **{k: v for k, v in given.items() if v is not None}},
                            residual={"temperature": residual_temperature, "std": residual_std,
                                      "value_warmup": value_warmup},
                            lerobot={} if lerobot_steps is None else {p: {"steps": lerobot_steps} for p in ("diffusion", "act")},
                            curriculum={k: v for k, v in (("threshold", curriculum_threshold),
                                                          ("task_share", task_start_share)) if v is not None},
                            offpolicy=_json_option(offpolicy_kwargs, "--offpolicy-kwargs"),
                            ppo=_json_option(ppo_kwargs, "--ppo-kwargs", nested=False),
                            workers=workers, backend=backend, ray_address=ray_address)
        with Progress(console=console) as progress:
            bar = progress.add_task(f"compare {task} ({variant})", total=seeds)
            results = run_compare(cfg, out, on_seed_done=lambda s: progress.advance(bar))
    except ValueError as e:
        raise UserError(str(e)) from None
    console.print(markdown_table(results, cfg), soft_wrap=True)
    console.print(f"wrote {out / 'results.json'}, {out / 'results.md'}, {out / 'curves.png'}")


@app.command()
@run_settings()
def sweep(
    task: str = typer.Option(..., help=TASK_HELP),
    out: Path = typer.Option(..., help="Sweep folder (resumable: rerun with the same settings; --trials is the total)."),
    trials: int = typer.Option(20, min=1, help="Finished trials the study aims at."),
    init: Path | None = typer.Option(None, help="BC run to fine-tune (sweeps the warm start's settings too), or "
                                     "the base of --residual bc; without it, PPO from scratch."),
    residual: str | None = typer.Option(None, help="Residual PPO over `expert` or `bc` (the --init BC policy): "
                                        "sweeps the residual's settings too."),
    variant: str = typer.Option("random", help=VARIANT_HELP + " (PPO from scratch; a BC run keeps its own)"),
    env_kwargs: str | None = typer.Option(None, help=ENV_KWARGS_HELP),
    timesteps: int = typer.Option(30_000, min=1, help="Env steps per trial."),
    eval_freq: int = typer.Option(2_000, min=1, help="Env steps between a trial's curve evaluations."),
    eval_episodes: int = typer.Option(30, min=1, help="Curve episodes per evaluation (the score's episodes)."),
    heldout_episodes: int = typer.Option(100, min=1, help="Held-out episodes of each trial's final policy."),
    seed: int = typer.Option(0, help="PPO seed of every trial; the sampler's seed."),
    storage: str | None = typer.Option(None, help="Optuna storage shared by many workers: an RDB URL such as "
                                       "sqlite:///sweep.db, or a journal file's path (default: a journal file in --out)."),
    study_name: str = typer.Option("bc2rl", help="The study's name in the storage."),
    workers: int = typer.Option(1, min=1, help="Trials at once (local processes or Ray tasks)."),
    backend: str = typer.Option("local", help=BACKEND_HELP),
    ray_address: str | None = typer.Option(None, help=RAY_ADDRESS_HELP),
) -> None:
    """Search PPO's (and the warm start's or the residual's) settings with Optuna; prints the best as a command line."""
    from rich.progress import Progress

    from bc2rl.experiments.backends import BackendError, check_backend
    from bc2rl.experiments.sweep import SweepConfig, SweepError, check_sweep, run_sweep

    check_task(task, variant)
    try:
        check_backend(backend, ray_address)
        cfg = SweepConfig(task=task, trials=trials, init=None if init is None else str(init), residual=residual,
                          variant=variant, env_kwargs=parse_env_kwargs(env_kwargs, task, variant), timesteps=timesteps,
                          eval_freq=eval_freq, eval_episodes=eval_episodes, heldout_episodes=heldout_episodes,
                          seed=seed, storage=storage, study_name=study_name)
        check_sweep(cfg, out)  # its refusals print alone, before the progress bar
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
@run_settings()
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
    workers: int = typer.Option(0, min=0, help="Processes for the stages after BC, which run side by side (0: one "
                                "per core, at most 3; 1: one after the other, with progress bars). Same results."),
) -> None:
    """The main job: demonstrations → BC → PPO fine-tuning, against PPO from scratch on the same budget."""
    from bc2rl.bc.trainer import BCError
    from bc2rl.experiments.pipeline import run_pipeline
    from bc2rl.rl.training import RunError

    check_task(task, variant)
    check_style(demo_style, "--demo-style")
    stages = {"record": 1, "bc": 2, "finetune": 3, "ppo": 4, "evaluate": 5}

    def on_stage(stage: str, text: str) -> None:
        if stage in stages:
            console.print(f"[bold]\\[{stages[stage]}/5][/] {text}")
        else:  # parallel, done: what runs side by side, and each job's end
            console.print(f"      {text}", soft_wrap=True)

    try:
        summary = run_pipeline(task, out, dataset=dataset, demos=demos, timesteps=timesteps, seed=seed, variant=variant,
                               eval_episodes=eval_episodes, n_envs=n_envs, overwrite=overwrite, on_stage=on_stage,
                               demo_noise=demo_noise, demo_style=demo_style, bc_epochs=bc_epochs, workers=workers)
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

