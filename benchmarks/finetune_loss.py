"""Does fine-tuning keep what it has? The whole default path, as a user runs it, over seeds that each
record their own demonstrations: its start, its best checkpoint and its final model on held-out seeds.

    python benchmarks/finetune_loss.py --cells reach-turn-sparse-20-x1 --seeds 5 --out runs/finetune_loss
    python benchmarks/finetune_loss.py --cells reach-turn-sparse-20-x1 --seeds 5 --out runs/finetune_loss --finished

For each cell (a task, its reward, a demonstration set, a budget and a method) and seed k, this runs
``record`` (expert demonstrations from seed 10,000 + 1,000 k, the seed's own draw:
:func:`bc2rl.policy.evaluation.demo_draw_seed`), ``bc`` and ``finetune`` with the CLI's defaults but
what the cell names, then replays on the same held-out seeds (from 1,000,000) BC, the run's start
(``start_model.zip``: after any pre-training, before the first update), its best curve checkpoint
(``best_model.zip``) and its final model. Each pair is compared episode by episode (paired bootstrap
interval, McNemar's exact test: :mod:`late_gap`), against the targets: the final model at least its
start − 2 points, and within 3 points of its best checkpoint. Everything is kept under ``--out``; an
interrupted run resumes where it stopped (a ``finetune`` cut off, from its last resume point), and
``--finished`` writes the tables of the seed-runs finished so far without running anything.

A seed-run of the default path takes about 15 minutes alone on this 2-core machine: the whole matrix
(16 cells × 5 seeds, the 2× cells twice as long) is about 23 hours, so it runs across sessions, the
default path and its candidates first.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from late_gap import paired
from report import REPO, machine, rerun_command, write_section

DOC = REPO / "docs" / "results" / "few-demos.md"
#: ``finetune``'s default budget (its --timesteps).
DEFAULT_BUDGET = 100_000
#: The targets, in success-rate points: the final model no more than this below its start, and below its best.
BELOW_START, BELOW_BEST = 2.0, 3.0


@dataclass(frozen=True)
class Cell:
    task: str
    reward: str = "shaped"  # the env's reward while fine-tuning (finetune --env-kwargs)
    demos: int = 20
    style: str = "precise"  # the expert's: precise | human
    recorded: str = "shaped"  # the reward the dataset was recorded with (record's default: shaped)
    budget: float = 1.0  # times finetune's default
    method: tuple[str, ...] = ()  # finetune's options beyond its defaults (none: the method it picks)

    def label(self) -> str:
        parts = [self.task, f"{self.reward} reward", f"{self.demos} {'human-like' if self.style == 'human' else 'expert'}"]
        if self.recorded != "shaped":
            parts.append(f"recorded {self.recorded}")
        parts.append(f"{self.budget:g}× budget")
        if self.method:
            parts.append(" ".join(self.method))
        return ", ".join(parts)


def _cells() -> dict[str, Cell]:
    out = {}
    for task, name in (("reach-valve", "reach"), ("push-valve", "push")):
        for b in (1, 2):
            out[f"{name}-shaped-20-x{b}"] = Cell(task, budget=b)
    for n, style, name in ((20, "precise", "20"), (5, "precise", "5"), (20, "human", "20human")):
        for b in (1, 2):
            out[f"reach-turn-sparse-{name}-x{b}"] = Cell("reach-turn-valve", "sparse", n, style, budget=b)
    out["reach-turn-sparse-20-recorded-sparse"] = Cell("reach-turn-valve", "sparse", recorded="sparse")
    out["reach-turn-sparse-20-ppo"] = Cell("reach-turn-valve", "sparse", method=("--algo", "ppo"))
    out["reach-turn-sparse-20-residual"] = Cell("reach-turn-valve", "sparse", method=("--residual", "bc"))
    # candidates against the loss, each an option first (docs/results/few-demos.md, "Does fine-tuning keep what it has?")
    out["reach-turn-sparse-20-conservative"] = Cell("reach-turn-valve", "sparse", method=("--conservative-weight", "1.0"))
    out["reach-turn-sparse-20-anchor"] = Cell("reach-turn-valve", "sparse", method=("--anchor-weight", "1.0"))
    # a fifth of the budget: the default path's curves peak in its first 20,000 steps (the rate's decay and the
    # averaging scale with the run, so this is its own run, not the long one's early point)
    out["reach-turn-sparse-20-x0.2"] = Cell("reach-turn-valve", "sparse", budget=0.2)
    return out


CELLS = _cells()


def cli(*args: str) -> None:
    subprocess.run([sys.executable, str(REPO / "cli.py"), *args], check=True, cwd=REPO)


def _sparse(reward: str) -> list[str]:
    return ["--env-kwargs", json.dumps({"reward_mode": "sparse"})] if reward == "sparse" else []


def run_seed(cell: Cell, seed: int, folder: Path, default_budget: int | None = None) -> dict[str, Path]:
    """The cell's path on one seed (each stage only where it has not finished): {model: path}."""
    from bc2rl.policy.evaluation import demo_draw_seed

    demos, bc, run = folder / "demos", folder / "bc", folder / "finetune"
    if not (demos / "meta" / "info.json").exists():
        cli("record", "--task", cell.task, "--variant", "random", "--dataset", str(demos), "--episodes", str(cell.demos),
            "--source", "expert", "--expert-style", cell.style, "--seed", str(demo_draw_seed(seed)), "--no-display",
            *_sparse(cell.recorded), *(["--overwrite"] if demos.exists() else []))
    if not (bc / "bc_meta.json").exists():
        cli("bc", "--dataset", str(demos), "--task", cell.task, "--out", str(bc), "--seed", str(seed),
            *(["--overwrite"] if bc.exists() else []))
    if "result" not in (json.loads((run / "config.json").read_text()) if (run / "config.json").exists() else {}):
        budget = [] if cell.budget == 1 and default_budget is None else [
            "--timesteps", str(int(cell.budget * (default_budget or DEFAULT_BUDGET)))]
        again = ["--resume"] if (run / "resume" / "state.json").exists() else ["--overwrite"] if run.exists() else []
        cli("finetune", "--task", cell.task, "--init", str(bc), *_sparse(cell.reward), *budget, *cell.method,
            "--seed", str(seed), "--out", str(run), *again)  # a run cut off goes on from its last resume point
    return {"bc": bc, "start": run / "start_model.zip", "best": run / "best_model.zip", "final": run}


def outcomes(path: Path, task: str, env_kwargs: dict, episodes: int, cache: Path) -> np.ndarray:
    """Success (0/1) of the model at ``path`` on the held-out seeds, in the task's evaluation mode, cached."""
    if cache.exists():
        return np.load(cache)
    from bc2rl.envs import get_task
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    m = load_model(path, task)
    mode = "deterministic" if get_task(task).evaluates_greedily(env_kwargs) else "stochastic"
    r = evaluate(m.policy, m.task, env_kwargs, episodes, modes=(mode,), wrap=m.wrap, per_episode=True)[mode]
    got = np.array(r["successes"], dtype=float)
    np.save(cache, got)
    return got


def measure(cell: Cell, seed: int, folder: Path, episodes: int, default_budget: int | None = None) -> dict:
    paths = run_seed(cell, seed, folder, default_budget)
    run = json.loads((paths["final"] / "config.json").read_text())
    got = {k: outcomes(p, cell.task, run["env_kwargs"], episodes, folder / f"heldout_{k}.npy") for k, p in paths.items()}
    curve = [float(line.split(",")[1]) for line in (paths["final"] / "curve.csv").read_text().splitlines()[1:]]
    return {"seed": seed, "algo": run["algo"], **{k: 100 * v.mean() for k, v in got.items()},
            "vs_start": paired(got["final"], got["start"]), "vs_best": paired(got["final"], got["best"]),
            "curve": {"start": 100 * curve[0], "best": 100 * max(curve), "last": 100 * curve[-1]}}


def _iqm(values: list[float]) -> str:
    from bc2rl.experiments.compare import fmt_interval
    from bc2rl.experiments.stats import iqm_interval

    i = iqm_interval([v / 100 for v in values])
    return fmt_interval(i["iqm"], i["ci95"])


def _diff(d: dict) -> str:
    lo, hi = d["ci95"]
    return f"{d['diff']:+.1f} [{lo:+.1f}, {hi:+.1f}], p {d['p']:.2f}"


def tables(results: dict[str, list[dict]], episodes: int) -> str:
    lines = ["| cell | method | seeds | BC | start | best checkpoint | final | final ≥ start − 2, seeds | "
             "final within 3 of best, seeds | the curve's pick at least the final on held-out, seeds |",
             "|---|---|---:|---:|---:|---:|---:|---|---|---|"]
    for name, rows in results.items():
        cell = CELLS[name]
        keep = sum(r["vs_start"]["diff"] >= -BELOW_START for r in rows)
        near = sum(r["vs_best"]["diff"] >= -BELOW_BEST for r in rows)
        picked = sum(r["best"] >= r["final"] for r in rows)  # model selection by the curve, judged on held-out seeds
        lines.append(f"| {cell.label()} | {', '.join(sorted({r['algo'] for r in rows}))} | {len(rows)} | "
                     + " | ".join(_iqm([r[k] for r in rows]) for k in ("bc", "start", "best", "final"))
                     + f" | {keep}/{len(rows)} | {near}/{len(rows)} | {picked}/{len(rows)} |")
    lines += ["", f"Per seed ({episodes} held-out episodes each; final − start and final − best in points, paired "
              "bootstrap 95 % interval, McNemar's p; the curve's own points on its evaluation seeds beside):", "",
              "| cell | seed | BC | start | best | final | final − start | final − best | curve start / best / last |",
              "|---|---:|---:|---:|---:|---:|---|---|---|"]
    for name, rows in results.items():
        for r in rows:
            c = r["curve"]
            lines.append(f"| {name} | {r['seed']} | {r['bc']:.1f}% | {r['start']:.1f}% | {r['best']:.1f}% | "
                         f"{r['final']:.1f}% | {_diff(r['vs_start'])} | {_diff(r['vs_best'])} | "
                         f"{c['start']:.0f} / {c['best']:.0f} / {c['last']:.0f}% |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cells", nargs="+", default=list(CELLS), choices=list(CELLS), metavar="CELL",
                    help=f"Cells to run, of: {', '.join(CELLS)} (default: all).")
    ap.add_argument("--seeds", type=int, default=5, help="Seeds per cell, each with its own demonstrations.")
    ap.add_argument("--episodes", type=int, default=200, help="Held-out episodes per model.")
    ap.add_argument("--out", type=Path, default=Path("runs/finetune_loss"))
    ap.add_argument("--budget", type=int, default=None,
                    help=f"The 1× budget, env steps (default: finetune's own, {DEFAULT_BUDGET:,}; less for a quick look).")
    ap.add_argument("--no-write", action="store_true", help="print the tables, leave docs/results/few-demos.md as it is")
    ap.add_argument("--finished", action="store_true", help="run nothing: the tables of the seed-runs already "
                    "finished (a run under way, or cut off, reported so far)")
    args = ap.parse_args()
    results = {}
    for name in args.cells:
        seeds = [s for s in range(args.seeds) if not args.finished
                 or all((args.out / name / f"seed_{s}" / f"heldout_{k}.npy").exists() for k in ("bc", "start", "best", "final"))]
        results[name] = [measure(CELLS[name], s, args.out / name / f"seed_{s}", args.episodes, args.budget) for s in seeds]
        if not args.finished:
            (args.out / "results.json").write_text(json.dumps(results, indent=1))
    results = {name: rows for name, rows in results.items() if rows}
    body = (f"Command: `{rerun_command('finetune_loss.py', args)}`. Machine: {machine()}.\n\n"
            "Each seed records its own expert demonstrations (from seed 10,000 + 1,000 k), then runs `bc` and `finetune` "
            "at their defaults but what the cell names. Success on the same held-out seeds (from 1,000,000), in the "
            "task's evaluation mode; across seeds the IQM with its 95 % interval (rliable). *Start*: `start_model.zip`, "
            "the policy before the first update (after any pre-training). Targets: the final model ≥ its start − 2 "
            "points, and within 3 points of its best checkpoint.\n\n" + tables(results, args.episodes))
    print(body)
    if not args.no_write:
        write_section("finetune_loss", body, DOC)


if __name__ == "__main__":
    main()
