"""How much BC's outcome depends on which demonstrations a user records and on its training seed.

    python benchmarks/bc_spread.py --task reach-turn-valve --draws 5 --seeds 4 --out runs/bc_spread
    .venv-peers/bin/python benchmarks/bc_spread.py --task reach-turn-valve --draws 5 --seeds 4 --peer --out runs/bc_spread

For every (demonstration draw d, training seed s) pair: 20 expert demonstrations from episode seed
10,000 + 1,000 d (a compare's seed d records the same: :func:`bc2rl.policy.evaluation.demo_draw_seed`),
then ``cli.py bc --seed s`` with each variant's flags, and its held-out success (200 episodes from seed
1,000,000, BC's own report, greedy). ``--peer`` adds imitation 1.0.1's BC (its own loss, with its entropy
term; the same network, batch size and epoch budget as bc2rl's) on the same pairs: it needs the
.venv-peers environment (``make peers``). Per variant: the median over the pairs, the worst and the
best, and the issue's target: the worst within 10 points of the median. Everything is kept under
``--out``; an interrupted run resumes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
from report import REPO, machine, rerun_command, write_section

DOC = REPO / "docs" / "results" / "bc.md"
#: bc2rl's BC variants: the flags each adds to `cli.py bc`.
VARIANTS = {"mse": [], "mse-sqrt": ["--class-weighting", "sqrt"], "mse-inverse": ["--class-weighting", "inverse"],
            "nll": ["--loss", "nll", "--val-fraction", "0"],
            # imitation's rate (Adam's default, 1e-3) where bc2rl's is 3e-3: is the seed's spread the step size?
            "nll-lr": ["--loss", "nll", "--val-fraction", "0", "--lr", "1e-3"]}
LABELS = {"mse": "MSE (the default)", "mse-sqrt": "MSE, class weighting sqrt",
          "mse-inverse": "MSE, class weighting inverse", "nll": "NLL, no validation split",
          "nll-lr": "NLL, no validation split, learning rate 1e-3"}
PEER = "imitation 1.0.1's BC"
#: The issue's bound on the worst run's distance below the median, in points.
TARGET_POINTS = 10.0


def demos(task: str, draw: int, out: Path, episodes: int) -> Path:
    from bc2rl.envs import get_task
    from bc2rl.experiments.demos import record_demos
    from bc2rl.policy.evaluation import demo_draw_seed

    return record_demos(task, get_task(task).env_kwargs("random"), out / f"draw_{draw}" / "dataset", episodes,
                        seed=demo_draw_seed(draw))


def bc2rl_run(task: str, dataset: Path, folder: Path, seed: int, flags: list[str], episodes: int) -> float:
    report = folder / "bc_report.json"
    if not report.exists():
        subprocess.run([sys.executable, str(REPO / "cli.py"), "bc", "--dataset", str(dataset), "--task", task, "--out",
                        str(folder), "--seed", str(seed), "--eval-episodes", str(episodes), *flags,
                        *(["--overwrite"] if folder.exists() else [])],
                       check=True, cwd=REPO)
    return 100 * json.loads(report.read_text())["deterministic"]["success_rate"]


def peer_run(task: str, dataset: Path, folder: Path, seed: int, episodes: int) -> float:
    """imitation's BC on the same demonstrations, network, batch size and epochs as bc2rl's default."""
    done = folder / "result.json"
    if done.exists():
        return json.loads(done.read_text())["success"]
    from imitation.algorithms import bc
    from peers import demo_trajectories, expert_frames

    from bc2rl.bc.budget import epoch_budget
    from bc2rl.bc.trainer import BCConfig
    from bc2rl.envs import get_task, make_env
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.policy.network import build_policy

    env_kwargs = get_task(task).env_kwargs("random")
    trajectories = demo_trajectories(dataset, task, env_kwargs)
    cfg = BCConfig(seed=seed)
    env = make_env(task, **env_kwargs)
    try:
        import torch as th

        th.manual_seed(seed)
        learner = bc.BC(observation_space=env.observation_space, action_space=env.action_space,
                        rng=np.random.default_rng(seed), demonstrations=trajectories,
                        policy=build_policy(env.observation_space, env.action_space, cfg.arch), batch_size=cfg.batch_size)
        learner.train(n_epochs=epoch_budget(cfg, expert_frames(trajectories)), progress_bar=False)
        success = 100 * evaluate(learner.policy, task, env_kwargs, episodes, modes=("deterministic",),
                                 env=env)["deterministic"]["success_rate"]
    finally:
        env.close()
    folder.mkdir(parents=True, exist_ok=True)
    done.write_text(json.dumps({"success": success}))
    return success


def summary_row(label: str, values: list[float]) -> str:
    v = np.array(values)
    median, worst = float(np.median(v)), float(v.min())
    met = "met" if median - worst <= TARGET_POINTS else "missed"
    return (f"| {label} | {len(v)} | {median:.1f}% | {worst:.1f}% | {float(v.max()):.1f}% | {median - worst:.1f} | "
            f"{float(np.mean(v < 90)) * 100:.0f}% | {met} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--task", default="reach-turn-valve")
    ap.add_argument("--draws", type=int, default=5, help="Demonstration draws (each 20 expert episodes of its own).")
    ap.add_argument("--seeds", type=int, default=4, help="BC training seeds per draw.")
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--episodes", type=int, default=200, help="Held-out episodes per BC run.")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS), metavar="VARIANT")
    ap.add_argument("--peer", action="store_true", help=f"Add {PEER} (run with .venv-peers/bin/python).")
    ap.add_argument("--out", type=Path, default=Path("runs/bc_spread"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    if args.peer:
        from peers import require_imitation

        require_imitation("benchmarks/bc_spread.py --peer")
    results: dict[str, dict[str, float]] = {}
    for d in range(args.draws):
        dataset = demos(args.task, d, args.out, args.demos)
        for s in range(args.seeds):
            pair = f"draw {d}, seed {s}"
            for name in args.variants:
                folder = args.out / f"draw_{d}" / name / f"seed_{s}"
                results.setdefault(LABELS[name], {})[pair] = bc2rl_run(args.task, dataset, folder, s, VARIANTS[name], args.episodes)
            if args.peer:
                results.setdefault(PEER, {})[pair] = peer_run(args.task, dataset, args.out / f"draw_{d}" / "peer" / f"seed_{s}",
                                                               s, args.episodes)
        (args.out / "results.json").write_text(json.dumps(results, indent=1))
    pairs = list(next(iter(results.values())))
    lines = ["| BC | pairs | median | worst | best | median − worst, points | pairs below 90 % | worst within 10 points |",
             "|---|---:|---:|---:|---:|---:|---:|---|"]
    lines += [summary_row(name, list(r.values())) for name, r in results.items()]
    lines += ["", "| pair | " + " | ".join(results) + " |", "|---|" + "---:|" * len(results)]
    lines += [f"| {p} | " + " | ".join(f"{results[n][p]:.1f}%" for n in results) + " |" for p in pairs]
    body = (f"Command: `{rerun_command('bc_spread.py', args)}`. Machine: {machine()}.\n\n"
            f"{args.task} random: {args.draws} demonstration draws × {args.seeds} training seeds, {args.demos} expert "
            f"demonstrations each (draw d from episode seed 10,000 + 1,000 d), greedy held-out success on "
            f"{args.episodes} episodes from seed 1,000,000 per run (BC's own report).\n\n" + "\n".join(lines))
    print(body)
    if not args.no_write:
        write_section(f"bc_spread {args.task}", body, DOC)


if __name__ == "__main__":
    main()
