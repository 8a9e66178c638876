"""Is a run's late gap real? The final model against its best curve checkpoint, episode by episode.

    python benchmarks/late_gap.py --runs runs/few/20-expert/offpolicy-decay:dqn_demo runs/few/5-expert/offpolicy-decay:dqn_demo

A compare records each run's held-out success for its final model and for its best checkpoint
(SB3's ``best_model.zip``, picked by the curve's 30-episode evaluations) on the same 200 held-out
seeds, but only as rates. This script replays both models greedily on those seeds (the replay
must give the recorded rates, or it stops), so each episode is a pair: the difference of the two
rates comes with a paired 95 % interval (bootstrap over the episodes) and McNemar's exact test on
the episodes the two models disagree on. The issue's target, "the final model within 3 points of
its best checkpoint", reads as met, missed, or below the 200 episodes' resolution.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from report import REPO, machine, rerun_command, write_section

DOC = REPO / "docs" / "results" / "few-demos.md"
BOOTSTRAP = 10_000
#: The issue's bound on the final model's loss from its best checkpoint, in success-rate points.
TARGET_POINTS = 3.0


def outcomes(path: Path, task: str, env_kwargs: dict, episodes: int) -> np.ndarray:
    """Greedy success (0/1) of the model at ``path`` (a run folder: its final model; or a .zip) on
    the held-out seeds."""
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    loaded = load_model(path, task)
    r = evaluate(loaded.policy, task, env_kwargs, episodes, modes=("deterministic",), wrap=loaded.wrap, per_episode=True)
    return np.array(r["deterministic"]["successes"], dtype=float)


def paired(final: np.ndarray, best: np.ndarray, seed: int = 0) -> dict:
    """The final − best difference in points, its paired bootstrap 95 % interval, the discordant
    episodes and McNemar's exact p-value."""
    from scipy.stats import binomtest

    rng = np.random.default_rng(seed)
    d = final - best
    idx = rng.integers(0, len(d), size=(BOOTSTRAP, len(d)))
    lo, hi = np.percentile(d[idx].mean(axis=1), [2.5, 97.5])
    gained, lost = int((d > 0).sum()), int((d < 0).sum())
    p = binomtest(min(gained, lost), gained + lost, 0.5).pvalue if gained + lost else 1.0
    return {"diff": 100 * d.mean(), "ci95": (100 * lo, 100 * hi), "gained": gained, "lost": lost, "p": float(p)}


def verdict(row: dict) -> str:
    """The target read on these episodes: met, missed, and whether the loss is told apart from none."""
    lo, hi = row["ci95"]
    if row["diff"] >= -TARGET_POINTS:
        return "met"
    if hi < -TARGET_POINTS:
        return "missed: the whole interval more than 3 points below"
    if hi < 0:
        return "missed: a loss, more than 3 points on these episodes"
    return "missed on these episodes; not told apart from no loss"


def run_rows(folder: Path, method: str) -> list[dict]:
    results = json.loads((folder / "results.json").read_text())
    cfg = results["config"]
    rows = []
    for seed in sorted(int(p.name.split("_")[1]) for p in folder.glob("seed_*")):
        run = folder / f"seed_{seed}" / method
        done_file = run / "done.json"
        if not done_file.exists():
            continue
        done = json.loads(done_file.read_text())
        n = done["final"]["deterministic"]["episodes"]
        final = outcomes(run, cfg["task"], cfg["env_options"], n)
        best = outcomes(run / "best_model.zip", cfg["task"], cfg["env_options"], n)
        for name, got, recorded in (("final", final, done["final"]["deterministic"]["success_rate"]),
                                    ("best", best, done["best_checkpoint"]["deterministic"]["success_rate"])):
            if abs(got.mean() - recorded) > 1e-9:
                raise SystemExit(f"{run}: the {name} model replays at {got.mean():.3f}, the compare recorded "
                                 f"{recorded:.3f}; rerun the compare with this code, then this script")
        rows.append({"run": str(folder.relative_to(REPO) if folder.is_relative_to(REPO) else folder),
                     "method": method, "seed": seed,
                     "final": 100 * final.mean(), "best": 100 * best.mean(), **paired(final, best)})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| run | method | seed | final | best checkpoint | final − best, points [95 % CI] | episodes won / lost | McNemar p | target (within 3 points) |",
             "|---|---|---:|---:|---:|---:|---:|---:|---|"]
    for r in rows:
        lo, hi = r["ci95"]
        lines.append(f"| {r['run']} | {r['method']} | {r['seed']} | {r['final']:.1f}% | {r['best']:.1f}% | "
                     f"{r['diff']:+.1f} [{lo:+.1f}, {hi:+.1f}] | {r['gained']} / {r['lost']} | {r['p']:.3f} | {verdict(r)} |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", nargs="+", required=True, metavar="FOLDER:METHOD",
                    help="compare folders and the method whose runs to replay, e.g. runs/few/5-expert/offpolicy-decay:dqn_demo")
    ap.add_argument("--no-write", action="store_true", help="print the table, leave docs/results/few-demos.md as it is")
    args = ap.parse_args()
    rows = []
    for spec in args.runs:
        folder, sep, method = spec.rpartition(":")
        if not sep or not (Path(folder) / "results.json").exists():
            raise SystemExit(f"--runs {spec}: give a compare folder (with results.json) and a method, FOLDER:METHOD")
        found = run_rows(Path(folder).resolve(), method)
        if not found:
            raise SystemExit(f"--runs {spec}: no finished {method} run in {folder}; check the method's name")
        rows += found
    body = (f"Command: `{rerun_command('late_gap.py', args)}`. Machine: {machine()}.\n\n"
            "Each run's final model and its best curve checkpoint, replayed greedily on the same held-out seeds "
            "(from 1,000,000; the replay reproduces the compare's recorded rates exactly). The interval is a paired "
            f"bootstrap over the episodes ({BOOTSTRAP:,} resamples); McNemar's exact test counts the episodes only one of "
            "the two models solves.\n\n" + table(rows))
    print(body)
    if not args.no_write:
        write_section("late_gap", body, DOC)


if __name__ == "__main__":
    main()
