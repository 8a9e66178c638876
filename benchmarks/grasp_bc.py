"""BC on reach-turn-valve from more demonstrations: does the greedy policy learn to close the gripper?

    python benchmarks/grasp_bc.py [--demos 20 50 100] [--seeds 5]

One ``cli.py compare --methods bc`` per demonstration count (``runs/grasp_bc/<n>``, resumable):
BC trained with 5 seeds on the expert's demonstrations, each scored on the held-out episodes in
both modes. Writes its table into docs/results/grasp.md between this script's markers.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from report import REPO, add_backend_options, heldout_iqm, machine, rerun_command, run_compare, write_section

from bc2rl.datasets.lerobot_io import load_arrays, open_dataset

DOC = REPO / "docs" / "results" / "grasp.md"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", nargs="+", type=int, default=[20, 50, 100])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path("runs/grasp_bc"))
    add_backend_options(ap)
    args = ap.parse_args()
    lines = [f"Command: `{rerun_command('grasp_bc.py', args)}`. Machine: {machine()}.", "",
             "| expert demonstrations | close presses / frames | BC held-out, greedy | BC held-out, stochastic "
             "| per seed, greedy [95 % Wilson interval] |",
             "|---:|---:|---:|---:|---|"]
    commands = []
    for n in args.demos:
        cmd = ["compare", "--task", "reach-turn-valve", "--variant", "random", "--methods", "bc", "--demos", str(n),
               "--seeds", str(args.seeds), "--out", str(args.out / str(n))]
        res = run_compare(cmd, args)
        per_seed = [seed["bc"]["final"]["deterministic"] for seed in res["curves"].values()]
        actions = load_arrays(open_dataset(args.out / str(n) / "dataset"))["action"]
        closes = int((actions[:, -1] < 0).sum())  # the gripper command is the action's last component
        seeds = ", ".join(f"{f['success_rate']:.1%} [{f['success_ci95'][0]:.1%}, {f['success_ci95'][1]:.1%}]" for f in per_seed)
        lines.append(f"| {n} | {closes:,} / {len(actions):,} | {heldout_iqm(res, 'bc', 'deterministic')} "
                     f"| {heldout_iqm(res, 'bc', 'stochastic')} | {seeds} |")
        commands.append(f"- {n}: `python cli.py {shlex.join(cmd)}`")
    lines += ["", f"{args.seeds} BC seeds per row, IQM over seeds [95 % CI] of 200 held-out episodes each. "
              "Each row's command:", "", *commands, ""]
    write_section("grasp_bc", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
