"""The main job: demonstrations → BC → PPO fine-tuning, against PPO from scratch on the same budget.

Every stage writes into one run folder: ``dataset/`` (unless ``--dataset`` is given), ``bc/``,
``finetune/``, ``ppo/``, ``summary.json`` and ``curves.png``.

Once BC is done, fine-tuning and PPO from scratch are independent: where the machine has the
cores they run side by side, each with its own held-out evaluation, and BC's evaluation beside
them (:data:`PARALLEL_JOBS`, through :func:`bc2rl.experiments.backends.run_jobs`' local processes,
one torch thread each). Each run learns what it would have learnt run here one after the other,
to the bit: it is initialised on this process's torch threads (``RunConfig.init_threads``), and
PPO's updates do not depend on the count (:func:`bc2rl.rl.training.run_threads`).
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path

from bc2rl.bc.trainer import load_bc, load_demonstrations, run_bc
from bc2rl.envs import get_task
from bc2rl.experiments.backends import run_jobs, warm_local_workers
from bc2rl.experiments.compare import LABELS, bc_run_config
from bc2rl.experiments.demos import record_demos
from bc2rl.experiments.plots import plot_curves
from bc2rl.policy.evaluation import HELDOUT_EPISODES, evaluate
from bc2rl.rl.models import load_model
from bc2rl.rl.training import (NO_STABILISERS, NO_WARM_START_PREP, STABILISER_DEFAULTS, WARM_START_DEFAULTS, RunConfig,
                               prepare_out, run_threads, run_training)

#: The jobs once BC is done, in the order they are handed out: each trains its run (BC: nothing to
#: train) and evaluates its policy on the held-out episodes.
PARALLEL_JOBS = ("finetune", "ppo", "bc")
STAGE_TEXT = {"finetune": "fine-tuning the BC policy", "ppo": "PPO from scratch"}
JOB_LABELS = {"finetune": "BC→PPO", "ppo": "PPO from scratch", "bc": "BC"}


def _policy_path(out: Path, name: str) -> Path:
    return out / "bc" if name == "bc" else out / name / "ppo.zip"


def _evaluate(out: Path, name: str, task: str, eval_episodes: int) -> dict:
    m = load_model(_policy_path(out, name), task)
    return evaluate(m.policy, m.task, m.env_kwargs, eval_episodes)


def stage_job(name: str, cfg: RunConfig | None, out: str, task: str, eval_episodes: int) -> dict:
    """One of :data:`PARALLEL_JOBS` (at module level: workers import it): train ``cfg`` into
    ``out/name`` (BC: no ``cfg``, nothing to train), then evaluate the policy on the held-out
    episodes. Returns the run's summary, the metrics and the seconds of each part."""
    out = Path(out)
    t0 = time.perf_counter()
    run = None if cfg is None else run_training(cfg, out / name, progress_bar=False)
    t1 = time.perf_counter()
    metrics = _evaluate(out, name, task, eval_episodes)
    return {"run": run, "metrics": metrics, "train_seconds": t1 - t0, "eval_seconds": time.perf_counter() - t1}


def pipeline_processes(workers: int = 0) -> int:
    """How many processes the jobs after BC get: ``workers``, or 0 for one per core; at most one per job."""
    return max(1, min(len(PARALLEL_JOBS), workers or os.cpu_count() or 1))


def run_pipeline(task: str, out: Path | str, dataset: Path | str | None = None, demos: int = 20,
                 timesteps: int = 30_000, seed: int = 0, variant: str = "random", eval_episodes: int = HELDOUT_EPISODES,
                 n_envs: int = 2, overwrite: bool = False, on_stage: Callable[[str, str], None] | None = None,
                 progress_bar: bool = True, demo_noise: float = 0.0, demo_style: str = "precise",
                 bc_epochs: int | None = None, workers: int = 0) -> dict:
    """Run every stage; returns the summary (also in ``out/summary.json``). The final evaluation
    plays ``eval_episodes`` held-out episodes per policy and mode. ``workers``: processes for the
    jobs after BC (:func:`pipeline_processes`; 1: one stage after the other in this process, with
    the progress bars). ``on_stage(stage, text)`` hears each stage start, and with parallel jobs
    ``parallel`` (what runs side by side) and ``done`` (each job's end)."""
    out = Path(out)
    say = on_stage or (lambda stage, text: None)
    env_kwargs = get_task(task).env_kwargs(variant)
    if dataset is not None:  # demonstrations BC cannot train on (other task, bad env options) are refused before out
        load_demonstrations(dataset, task)[1].close()
    prepare_out(out, overwrite)
    t0 = time.perf_counter()
    processes = pipeline_processes(workers)
    if processes > 1:  # the workers' imports beside the recording and BC
        warm_local_workers()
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
    configs = {}
    for stage, init, stabilisers, prep in (("finetune", str(out / "bc"), STABILISER_DEFAULTS, WARM_START_DEFAULTS),
                                           ("ppo", None, NO_STABILISERS, NO_WARM_START_PREP)):
        kwargs = load_bc(init)[1]["env_kwargs"] if init else env_kwargs
        configs[stage] = RunConfig(task=task, timesteps=timesteps, env_kwargs=kwargs, stabilisers=dict(stabilisers),
                                   warm_start=dict(prep), init=init, n_envs=n_envs, seed=seed,
                                   eval_deterministic=get_task(task).evaluates_greedily(kwargs))
    evaluating = f"evaluating BC, BC→PPO and PPO on the same {eval_episodes} held-out episodes"
    runs, metrics, parallel = {}, {}, None
    if processes > 1:
        for stage, cfg in configs.items():
            say(stage, f"{STAGE_TEXT[stage]} for {timesteps:,} env steps")
            cfg.init_threads = run_threads(cfg)  # initialised as it would be here: the same run, to the bit
        say("evaluate", evaluating)
        say("parallel", f"side by side: [3/5] and [4/5], each then evaluated, and BC's evaluation: "
                        f"{len(PARALLEL_JOBS)} jobs on {processes} local processes, 1 torch thread each "
                        f"(the networks initialised on {configs['ppo'].init_threads}, as in this process)")
        jobs = [(name, configs.get(name), str(out), task, eval_episodes) for name in PARALLEL_JOBS]

        def done(r) -> None:
            job, name = r.value, PARALLEL_JOBS[r.index]
            trained = f"{job['train_seconds']:.0f} s training, " if job["run"] else ""
            say("done", f"done: {JOB_LABELS[name]} ({trained}{job['eval_seconds']:.0f} s evaluating)")

        t_parallel = time.perf_counter()
        results = {PARALLEL_JOBS[r.index]: r.value for r in run_jobs(stage_job, jobs, backend="local",
                                                                     workers=processes, on_done=done)}
        for name in ("finetune", "ppo"):
            runs[name] = results[name]["run"]
            times[name] = results[name]["train_seconds"]
        metrics = {name: results[name]["metrics"] for name in ("bc", "finetune", "ppo")}
        times["evaluate"] = sum(results[name]["eval_seconds"] for name in PARALLEL_JOBS)
        parallel = {"backend": "local", "processes": processes, "jobs": list(PARALLEL_JOBS),
                    "torch_threads": 1, "init_threads": configs["ppo"].init_threads,
                    "wall_seconds": time.perf_counter() - t_parallel}
    else:
        for stage, cfg in configs.items():
            say(stage, f"{STAGE_TEXT[stage]} for {timesteps:,} env steps")
            runs[stage] = run_training(cfg, out / stage, progress_bar=progress_bar)
            times[stage] = time.perf_counter() - t0 - sum(times.values())
        say("evaluate", evaluating)
        for name in ("bc", "finetune", "ppo"):
            metrics[name] = _evaluate(out, name, task, eval_episodes)
        times["evaluate"] = time.perf_counter() - t0 - sum(times.values())
    mode = "deterministic" if configs["finetune"].eval_deterministic else "stochastic"  # as the curves evaluated
    # BC's level on the curve episodes is BC→PPO's first point (the default warm start leaves the actor as BC's).
    bc_curve = runs["finetune"]["curve"][0]["success_rate"]
    per_seed = {0: {"bc": {"curve": [{"env_steps": 0, "success_rate": bc_curve}]},
                    "bc_ppo": {"curve": runs["finetune"]["curve"]}, "ppo": {"curve": runs["ppo"]["curve"]}}}
    plot = plot_curves(per_seed, {m: LABELS[m] for m in ("ppo", "bc", "bc_ppo")},
                       f"{task} ({variant}): {mode} success on the curve episodes", out / "curves.png")
    # stage_seconds: each stage's own time; with parallel jobs they overlap (parallel: the jobs' wall time)
    summary = {"task": task, "variant": variant, "dataset": str(dataset), "timesteps": timesteps, "seed": seed,
               "eval_episodes": eval_episodes, "metrics": metrics, "stage_seconds": times,
               "total_seconds": time.perf_counter() - t0, "plot": str(plot),
               "curves": {k: v["curve"] for k, v in runs.items()}, "parallel": parallel}
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary

