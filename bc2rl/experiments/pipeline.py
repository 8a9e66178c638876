"""The main job: demonstrations → BC → PPO fine-tuning, against PPO from scratch on the same budget.

Every stage writes into one run folder: ``dataset/`` (unless ``--dataset`` is given), ``bc/``,
``finetune/``, ``ppo/``, ``summary.json`` and ``curves.png``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from bc2rl.bc.trainer import load_bc, load_demonstrations, run_bc
from bc2rl.envs import get_task
from bc2rl.experiments.compare import LABELS, bc_run_config
from bc2rl.experiments.demos import record_demos
from bc2rl.experiments.plots import plot_curves
from bc2rl.policy.evaluation import HELDOUT_EPISODES, evaluate
from bc2rl.rl.models import load_model
from bc2rl.rl.training import (NO_STABILISERS, NO_WARM_START_PREP, STABILISER_DEFAULTS, WARM_START_DEFAULTS, RunConfig,
                               prepare_out, run_training)


def run_pipeline(task: str, out: Path | str, dataset: Path | str | None = None, demos: int = 20,
                 timesteps: int = 30_000, seed: int = 0, variant: str = "random", eval_episodes: int = HELDOUT_EPISODES,
                 n_envs: int = 2, overwrite: bool = False, on_stage: Callable[[str, str], None] | None = None,
                 progress_bar: bool = True, demo_noise: float = 0.0, demo_style: str = "precise",
                 bc_epochs: int | None = None) -> dict:
    """Run every stage; returns the summary (also in ``out/summary.json``). The final evaluation
    plays ``eval_episodes`` held-out episodes per policy and mode."""
    out = Path(out)
    say = on_stage or (lambda stage, text: None)
    env_kwargs = get_task(task).env_kwargs(variant)
    if dataset is not None:  # demonstrations BC cannot train on (other task, bad env options) are refused before out
        load_demonstrations(dataset, task)[1].close()
    prepare_out(out, overwrite)
    t0 = time.perf_counter()
    times = {}
    if dataset is None:
        say("record", f"recording {demos} expert demonstrations into {out / 'dataset'}")
        dataset = record_demos(task, env_kwargs, out / "dataset", demos, seed=seed, noise=demo_noise, style=demo_style)
    else:
        say("record", f"using the demonstrations in {dataset}")
    times["record"] = time.perf_counter() - t0
    say("bc", "behaviour cloning")
    run_bc(dataset, task, out / "bc", bc_run_config(seed, bc_epochs))
    times["bc"] = time.perf_counter() - t0 - sum(times.values())
    runs, configs = {}, {}
    for stage, init, stabilisers, prep in (("finetune", str(out / "bc"), STABILISER_DEFAULTS, WARM_START_DEFAULTS),
                                           ("ppo", None, NO_STABILISERS, NO_WARM_START_PREP)):
        say(stage, f"{'fine-tuning the BC policy' if init else 'PPO from scratch'} for {timesteps:,} env steps")
        kwargs = load_bc(init)[1]["env_kwargs"] if init else env_kwargs
        cfg = RunConfig(task=task, timesteps=timesteps, env_kwargs=kwargs, stabilisers=dict(stabilisers),
                        warm_start=dict(prep), init=init, n_envs=n_envs, seed=seed)
        runs[stage], configs[stage] = run_training(cfg, out / stage, progress_bar=progress_bar), cfg
        times[stage] = time.perf_counter() - t0 - sum(times.values())
    say("evaluate", f"evaluating BC, BC→PPO and PPO on the same {eval_episodes} held-out episodes")
    metrics = {}
    for name, path in (("bc", out / "bc"), ("finetune", out / "finetune" / "ppo.zip"), ("ppo", out / "ppo" / "ppo.zip")):
        m = load_model(path, task)
        metrics[name] = evaluate(m.policy, m.task, m.env_kwargs, eval_episodes)
    times["evaluate"] = time.perf_counter() - t0 - sum(times.values())
    mode = "deterministic" if configs["finetune"].eval_deterministic else "stochastic"  # as the run resolved it
    # BC's level on the curve episodes is BC→PPO's first point (the default warm start leaves the actor as BC's).
    bc_curve = runs["finetune"]["curve"][0]["success_rate"]
    per_seed = {0: {"bc": {"curve": [{"env_steps": 0, "success_rate": bc_curve}]},
                    "bc_ppo": {"curve": runs["finetune"]["curve"]}, "ppo": {"curve": runs["ppo"]["curve"]}}}
    plot = plot_curves(per_seed, {m: LABELS[m] for m in ("ppo", "bc", "bc_ppo")},
                       f"{task} ({variant}): {mode} success on the curve episodes", out / "curves.png")
    summary = {"task": task, "variant": variant, "dataset": str(dataset), "timesteps": timesteps, "seed": seed,
               "eval_episodes": eval_episodes, "metrics": metrics, "stage_seconds": times,
               "total_seconds": time.perf_counter() - t0, "plot": str(plot),
               "curves": {k: v["curve"] for k, v in runs.items()}}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary

