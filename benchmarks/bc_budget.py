"""BC's training budget: how many gradient steps, and which validation split, few and many
demonstrations need.

    python benchmarks/bc_budget.py [--tasks reach-valve push-valve] [--seeds 5]

For 3, 20 and 100 expert demonstrations on each task's random variant (recorded as
``cli.py compare`` records them, so the demonstration-quality matrix's datasets), trains BC with
each budget below on seeds 0 … S−1 and evaluates it greedily on the held-out episodes (IQM over
seeds with 95 % intervals). Resumable: finished BC runs under ``runs/bc_budget`` are kept. The
table goes into docs/results/bc.md between this script's markers.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from report import REPO, machine, write_section

DOC = REPO / "docs" / "results" / "bc.md"
DEMOS = (3, 20, 100)
#: Each budget's BCConfig fields over BC's defaults (bc2rl.bc.trainer).
BUDGETS: dict[str, dict] = {
    "at most 30 epochs; a validation split of 1 episode allowed (BC's budget before)": {"epochs": 30, "min_val_episodes": 1},
    "at most 30 epochs or 200 steps; no split of fewer than 2 episodes (the default)": {},
    "at most 30 epochs or 1,000 steps; no split of fewer than 2 episodes": {"min_steps": 1_000},
    "at most 30 epochs or 1,000 steps; no validation split": {"min_steps": 1_000, "val_fraction": 0.0},
}


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.split(";")[0] + name.split(";")[1]).strip("_")[:60]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["reach-valve", "push-valve"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("runs/bc_budget"))
    args = ap.parse_args()

    from bc2rl.bc.trainer import BCConfig, run_bc
    from bc2rl.envs import get_task
    from bc2rl.experiments.compare import fmt_interval
    from bc2rl.experiments.demos import record_demos
    from bc2rl.experiments.stats import iqm_interval
    from bc2rl.policy.evaluation import HELDOUT_EPISODES

    lines = [f"Command: `python benchmarks/bc_budget.py --tasks {' '.join(args.tasks)} --seeds {args.seeds}`. "
             f"Machine: {machine()}.", "",
             f"BC from expert demonstrations on each task's random variant, {args.seeds} seeds per cell (the "
             f"demonstrations are the same, the weights, split and shuffling are seeded). Greedy held-out success on "
             f"{HELDOUT_EPISODES} episodes per seed, IQM over seeds with 95 % interval; gradient steps and epochs "
             "are the mean over seeds of those BC ran (with a validation split, early stopping ends most runs before the budget).", ""]
    for task in args.tasks:
        env_kwargs = get_task(task).env_kwargs("random")
        lines += [f"**{task}**", "", "| budget | " + " | ".join(f"{n} demonstrations" for n in DEMOS) + " |",
                  "|---|" + "---:|" * len(DEMOS)]
        cells: dict[str, list[str]] = {name: [] for name in BUDGETS}
        for n in DEMOS:
            dataset = record_demos(task, env_kwargs, args.out / task / f"{n}_expert" / "dataset", n)
            for name, fields in BUDGETS.items():
                rates, steps, epochs = [], [], []
                for seed in range(args.seeds):
                    folder = args.out / task / f"{n}_expert" / slug(name) / f"seed_{seed}"
                    if not (folder / "bc_report.json").exists():
                        run_bc(dataset, task, folder, BCConfig(seed=seed, **fields), overwrite=True, tensorboard=False)
                    report = json.loads((folder / "bc_report.json").read_text())
                    meta = json.loads((folder / "bc_meta.json").read_text())
                    rates.append(report["deterministic"]["success_rate"])
                    steps.append(report["epochs_run"] * meta["budget"]["steps_per_epoch"])
                    epochs.append(report["epochs_run"])
                i = iqm_interval(rates)
                cells[name].append(f"{fmt_interval(i['iqm'], i['ci95'])} ({np.mean(steps):,.0f} steps, "
                                   f"{np.mean(epochs):.0f} epochs)")
                print(task, n, name, cells[name][-1], flush=True)
        lines += [f"| {name} | " + " | ".join(row) + " |" for name, row in cells.items()] + [""]
    write_section("bc_budget", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
