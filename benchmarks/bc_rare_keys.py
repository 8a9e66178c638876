"""BC that keeps the rare keys: BC from 20 expert demonstrations with each loss (:data:`VARIANTS`:
the thesis's MSE with each class weighting of ``cli.py bc --class-weighting``, and the negative
log-likelihood with and without BC's validation split), 5 seeds, greedy and stochastic held-out
success, on reach-turn-valve, reach-valve and push-valve (random variants).

    python benchmarks/bc_rare_keys.py --tasks reach-turn-valve reach-valve push-valve --seeds 5

Each (task, variant) pair is one ``cli.py compare --methods bc`` folder
(``runs/rare/<task>/<variant>``; reach-turn-valve with the sparse reward, as its fine-tunes run);
rerun the same command and finished runs are kept. The table goes into docs/results/few-demos.md between this
script's markers.
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

import numpy as np
from report import NLL_BC, REPO, add_backend_options, heldout_iqm, machine, rerun_command, run_compare, write_section

DOC = REPO / "docs" / "results" / "few-demos.md"
#: BC's settings per variant, as compare options (a variant named as a class weighting: MSE with it).
VARIANTS = {
    "none": ["--bc-class-weighting", "none"],
    "sqrt": ["--bc-class-weighting", "sqrt"],
    "inverse": ["--bc-class-weighting", "inverse"],
    "nll": ["--bc-loss", NLL_BC["loss"]],
    "nll-noval": ["--bc-loss", NLL_BC["loss"], "--bc-val-fraction", str(NLL_BC["val_fraction"])],
}
VARIANT_TEXT = {"none": "MSE", "sqrt": "MSE, class weighting sqrt", "inverse": "MSE, class weighting inverse",
                "nll": "NLL", "nll-noval": "NLL, no validation split"}
#: The env options each task's compares run with: reach-turn-valve's fine-tunes use the sparse reward.
ENV_KWARGS = {"reach-turn-valve": {"reward_mode": "sparse"}}


def compare_args(task: str, variant: str, args) -> list[str]:
    cmd = ["compare", "--task", task, "--variant", "random", "--seeds", str(args.seeds), "--methods", "bc",
           "--demos", str(args.demos), *VARIANTS[variant], "--out", str(args.out / task / variant)]
    if task in ENV_KWARGS:
        cmd[5:5] = ["--env-kwargs", json.dumps(ENV_KWARGS[task])]
    return cmd


def rarest_share(dataset: Path, task: str) -> float:
    """The share of frames of the least demonstrated action (among those demonstrated)."""
    from bc2rl.bc.trainer import load_demonstrations

    demos, env = load_demonstrations(dataset, task)
    env.close()
    counts = np.bincount(demos.actions)
    return float(counts[counts > 0].min() / counts.sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["reach-turn-valve", "reach-valve", "push-valve"])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=VARIANTS)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--out", type=Path, default=Path("runs/rare"))
    add_backend_options(ap)
    args = ap.parse_args()
    lines = [f"Command: `{rerun_command('bc_rare_keys.py', args)}`. Machine: {machine()}.", "",
             f"BC from {args.demos} expert demonstrations (random variants), {args.seeds} seeds per cell; held-out success "
             "is the IQM over seeds with its stratified-bootstrap 95 % interval, 200 episodes per seed and mode from "
             "seed 1,000,000.", "",
             "| task | BC's loss | greedy, held-out | stochastic, held-out | greedy per seed | rarest action's "
             "share of frames |", "|---|---|---:|---:|---|---:|"]
    commands = []
    for task in args.tasks:
        for variant in args.variants:
            cmd = compare_args(task, variant, args)
            res = run_compare(cmd, args)
            per_seed = [seed["bc"]["final"]["deterministic"]["success_rate"] for seed in res["curves"].values()]
            share = rarest_share(args.out / task / variant / "dataset", task)
            lines.append(f"| {task} | {VARIANT_TEXT[variant]} | {heldout_iqm(res, 'bc', 'deterministic')} "
                         f"| {heldout_iqm(res, 'bc', 'stochastic')} | {', '.join(f'{s:.1%}' for s in per_seed)} "
                         f"| {share:.1%} |")
            commands.append(f"- {task}, {VARIANT_TEXT[variant]}: `python cli.py {shlex.join(cmd)}`")
    lines += ["", "Each row's command:", "", *commands, ""]
    write_section("bc_rare_keys", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
