"""Comparisons: PPO from scratch, BC alone, BC→PPO (weights only) and BC→PPO with the stabilisers,
over several seeds, on the same budget, architecture, hyper-parameters and evaluation episodes.

Layout of ``out``: ``dataset/`` (expert demonstrations, recorded once), ``seed_<k>/<method>/``
(one BC or PPO run each, with ``done.json`` once finished, so an interrupted compare resumes
where it stopped), ``results.json``, ``results.md`` and ``curves.png``.
"""

from __future__ import annotations

import json
import os
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np

METHODS = ("ppo", "bc", "bc_ppo", "bc_ppo_stab")
LABELS = {"ppo": "PPO from scratch", "bc": "BC alone", "bc_ppo": "BC→PPO (weights only)",
          "bc_ppo_stab": "BC→PPO + stabilisers"}
THRESHOLDS = (0.90, 0.95)


@dataclass
class CompareConfig:
    task: str
    variant: str = "thesis"
    seeds: int = 5
    timesteps: int = 50_000
    demos: int = 20
    preset: str = "default"
    eval_freq: int = 2_000
    eval_episodes: int = 30
    eval_deterministic: bool | None = None  # None: the task's choice (TaskSpec.deterministic_eval)
    workers: int = 0  # 0: one per core, at most one per seed


def record_demos(task: str, env_kwargs: dict, root: Path, episodes: int, seed: int = 0) -> Path:
    """Expert demonstrations standing in for an operator (skipped when ``root`` is complete)."""
    from bc2rl.datasets.lerobot_io import DatasetWriter, open_dataset
    from bc2rl.envs import make_env
    from bc2rl.teleop.recorder import ExpertCommands, record

    if root.exists():
        try:
            if open_dataset(root).num_episodes == episodes:
                return root
        except Exception:  # noqa: BLE001  (unreadable or partial: record again)
            pass
        shutil.rmtree(root)
    env = make_env(task, **env_kwargs)
    try:
        record(env, ExpertCommands(env, seed=seed), DatasetWriter(root, task, env, env_kwargs), episodes, seed=seed)
    finally:
        env.close()
    return root


def _done(folder: Path) -> dict | None:
    path = folder / "done.json"
    return json.loads(path.read_text()) if path.exists() else None


def _mark_done(folder: Path, result: dict) -> None:
    tmp = folder / "done.json.tmp"
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, folder / "done.json")


def ppo_run_config(cfg: CompareConfig, seed: int, env_kwargs: dict, init: str | None, stabilisers: dict,
                   timesteps: int | None = None):
    """The RunConfig of one PPO run of a compare (one env; the compare's budget, preset and evaluation)."""
    from bc2rl.rl.training import RunConfig, resolve_ppo

    return RunConfig(task=cfg.task, timesteps=timesteps or cfg.timesteps, env_kwargs=env_kwargs, preset=cfg.preset,
                     ppo=resolve_ppo(cfg.preset), stabilisers=dict(stabilisers), init=init, n_envs=1, seed=seed,
                     eval_freq=cfg.eval_freq, eval_episodes=cfg.eval_episodes,
                     eval_deterministic=cfg.eval_deterministic, checkpoint_freq=10 ** 9)


def run_method(method: str, cfg: CompareConfig, seed: int, dataset: Path, folder: Path, env_kwargs: dict) -> dict:
    """One method on one seed; returns {"curve": [...], "wall_time": s} (BC: its evaluation as a flat curve)."""
    from bc2rl.bc.trainer import BCConfig, run_bc
    from bc2rl.rl.training import NO_STABILISERS, STABILISED, run_training

    done = _done(folder)
    if done is not None:
        return done
    if method == "bc":
        report = run_bc(dataset, cfg.task, folder, BCConfig(seed=seed, eval_episodes=cfg.eval_episodes),
                        overwrite=True, tensorboard=False)
        s = report["deterministic" if cfg.eval_deterministic else "stochastic"]
        result = {"curve": [{"env_steps": 0, "success_rate": s["success_rate"], "mean_return": s["mean_return"]}],
                  "wall_time": report["train_seconds"]}
    else:
        init = None if method == "ppo" else str(folder.parent / "bc")
        run = ppo_run_config(cfg, seed, env_kwargs, init, STABILISED if method == "bc_ppo_stab" else NO_STABILISERS)
        summary = run_training(run, folder, overwrite=True, progress_bar=False)
        result = {"curve": summary["curve"], "wall_time": summary["wall_time"]}
    _mark_done(folder, result)
    return result


def run_seed(cfg: CompareConfig, seed: int, out: Path) -> dict:
    """All methods on one seed (BC first: the warm starts need it)."""
    import torch

    from bc2rl.envs import get_task

    torch.set_num_threads(1)  # seeds run in parallel processes, one core each
    env_kwargs = get_task(cfg.task).env_kwargs(cfg.variant)
    dataset = out / "dataset"
    folder = out / f"seed_{seed}"
    results = {}
    for method in ("bc", "ppo", "bc_ppo", "bc_ppo_stab"):
        results[method] = run_method(method, cfg, seed, dataset, folder / method, env_kwargs)
    return results


def steps_to(curve: list[dict], threshold: float) -> float | None:
    """First evaluated env step with success ≥ threshold (0 if the start is above), or None."""
    for row in curve:
        if row["success_rate"] >= threshold - 1e-9:
            return float(row["env_steps"])
    return None


def summarise(per_seed: dict[int, dict], cfg: CompareConfig) -> dict:
    """Per-method figures over seeds (the ones the markdown table prints)."""
    out = {}
    for method in METHODS:
        curves = [per_seed[s][method]["curve"] for s in sorted(per_seed)]
        entry = {"label": LABELS[method], "seeds": len(curves)}
        for thr in THRESHOLDS:
            steps = [steps_to(c, thr) for c in curves]
            reached = [x for x in steps if x is not None]
            entry[f"steps_to_{int(thr * 100)}"] = {"per_seed": steps, "reached": len(reached),
                                                  "mean": float(np.mean(reached)) if reached else None}
        finals = [c[-1]["success_rate"] for c in curves]
        lows = [min(r["success_rate"] for r in c) for c in curves]
        entry["final_success"] = {"mean": float(np.mean(finals)), "std": float(np.std(finals)), "per_seed": finals}
        entry["lowest_success"] = {"mean": float(np.mean(lows)), "min": float(np.min(lows)), "per_seed": lows}
        entry["start_success"] = {"mean": float(np.mean([c[0]["success_rate"] for c in curves]))}
        walls = [per_seed[s][method]["wall_time"] for s in sorted(per_seed)]
        entry["wall_time"] = {"mean": float(np.mean(walls))}
        out[method] = entry
    return out


def _fmt_steps(v: dict) -> str:
    n = len(v["per_seed"])
    if v["reached"] == 0:
        return "not reached"
    text = f"{v['mean']:,.0f}"
    return text if v["reached"] == n else f"{text} ({v['reached']}/{n} seeds; others not reached)"


def markdown_table(summary: dict, cfg: CompareConfig) -> str:
    lines = [f"**{cfg.task}**, {cfg.variant} variant: {cfg.seeds} seeds, {cfg.timesteps:,} env steps, "
             f"{cfg.demos} expert demonstrations, preset `{cfg.preset}`, {cfg.eval_episodes} "
             f"{'deterministic' if cfg.eval_deterministic else 'stochastic'} evaluation episodes "
             f"every {cfg.eval_freq:,} steps.", "",
             "| method | steps to 90 % | steps to 95 % | start success | final success (mean ± std) "
             "| lowest success (mean / worst seed) | wall time, s |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for method in METHODS:
        e = summary[method]
        lines.append(f"| {e['label']} | {_fmt_steps(e['steps_to_90'])} | {_fmt_steps(e['steps_to_95'])} "
                     f"| {e['start_success']['mean']:.0%} "
                     f"| {e['final_success']['mean']:.1%} ± {e['final_success']['std']:.1%} "
                     f"| {e['lowest_success']['mean']:.0%} / {e['lowest_success']['min']:.0%} "
                     f"| {e['wall_time']['mean']:.0f} |")
    return "\n".join(lines) + "\n"


def plot_curves(per_seed: dict[int, dict], title: str, path: Path) -> Path:
    """Success rate against env steps, mean ± std over seeds, one line per method present (BC: dashed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    first = per_seed[min(per_seed)]
    for method in (m for m in METHODS if m in first):
        curves = [per_seed[s][method]["curve"] for s in sorted(per_seed)]
        if method == "bc":
            vals = np.array([c[0]["success_rate"] for c in curves])
            ax.axhline(vals.mean(), ls="--", color="grey", label=f"{LABELS[method]} ({vals.mean():.0%})")
            continue
        n = min(len(c) for c in curves)
        steps = np.array([r["env_steps"] for r in curves[0][:n]])
        vals = np.array([[r["success_rate"] for r in c[:n]] for c in curves])
        mean, std = vals.mean(axis=0), vals.std(axis=0)
        ax.plot(steps, mean, label=LABELS[method])
        ax.fill_between(steps, np.clip(mean - std, 0, 1), np.clip(mean + std, 0, 1), alpha=0.2)
    ax.set_xlabel("env steps")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title(title)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run_compare(cfg: CompareConfig, out: Path | str, on_seed_done=None) -> dict:
    """Run (or resume) a comparison and write results.json, results.md and curves.png."""
    from bc2rl.envs import get_task

    out = Path(out)
    if cfg.eval_deterministic is None:
        cfg.eval_deterministic = get_task(cfg.task).deterministic_eval
    out.mkdir(parents=True, exist_ok=True)
    config_path = out / "compare.json"
    mine = {k: v for k, v in cfg.__dict__.items() if k != "workers"}
    if config_path.exists():  # resuming; --seeds may differ (each seed's runs do not depend on it)
        theirs = json.loads(config_path.read_text())
        diff = sorted(k for k in mine if k != "seeds" and theirs.get(k) != mine[k])
        if diff:
            raise ValueError(f"{out} holds a compare with other settings ({', '.join(diff)}): "
                             f"pass the same settings to resume, or another --out")
    config_path.write_text(json.dumps(mine, indent=1))
    env_kwargs = get_task(cfg.task).env_kwargs(cfg.variant)
    record_demos(cfg.task, env_kwargs, out / "dataset", cfg.demos)
    seeds = list(range(cfg.seeds))
    workers = cfg.workers or min(len(seeds), os.cpu_count() or 1)
    per_seed: dict[int, dict] = {}
    if workers <= 1:
        for s in seeds:
            per_seed[s] = run_seed(cfg, s, out)
            if on_seed_done:
                on_seed_done(s)
    else:
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_seed, cfg, s, out): s for s in seeds}
            for fut, s in futures.items():
                per_seed[s] = fut.result()
                if on_seed_done:
                    on_seed_done(s)
    summary = summarise(per_seed, cfg)
    results = {"config": mine, "methods": summary, "curves": {str(s): per_seed[s] for s in seeds}}
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "results.md").write_text(markdown_table(summary, cfg))
    mode = "deterministic" if cfg.eval_deterministic else "stochastic"
    plot_curves(per_seed, f"{cfg.task} ({cfg.variant}): {mode} success, mean ± std over {len(per_seed)} seeds",
                out / "curves.png")
    return results
