"""The demonstration-quality matrix: BC and BC→PPO from demonstrations of several qualities,
against PPO from scratch, on both tasks' random variants (the thesis's 1- and 10-epoch warm
starts, generalised).

    python benchmarks/demo_quality.py --tasks reach-valve --seeds 5 --timesteps 80000
    python benchmarks/demo_quality.py --tasks push-valve --seeds 5 --timesteps 20000

Each cell is one ``cli.py compare`` folder (``runs/quality/<task>/<cell>``, methods bc and
bc_ppo); PPO from scratch, which uses no demonstrations, runs once per task
(``runs/quality/<task>/scratch``) and is shared by every cell. Everything is resumable: rerun the
same command and finished runs are kept. The table goes into docs/results/demo-quality.md between this script's
markers (one section per task), with the commands, the thesis's figures and the issue's targets
checked.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from report import REPO, add_backend_options, heldout_iqm, machine, rerun_command, run_compare, steps, write_section

DOC = REPO / "docs" / "results" / "demo-quality.md"
#: The cells: name → compare options (the demonstrations and BC's epochs).
CELLS: dict[str, dict] = {
    "20 expert, BC to early stopping": {"demos": 20},
    "20 expert, BC 1 epoch": {"demos": 20, "bc_epochs": 1},
    "20 noisy (P = 0.3), BC to early stopping": {"demos": 20, "demo_noise": 0.3},
    "20 human-like, BC to early stopping": {"demos": 20, "demo_style": "human"},
    "3 expert, BC to early stopping": {"demos": 3},
    "100 expert, BC to early stopping": {"demos": 100},
}
#: Cells whose warm start is imperfect: the speed target (90 % in ≤ 1/3 of scratch's steps) applies.
IMPERFECT = ("20 expert, BC 1 epoch", "20 noisy (P = 0.3), BC to early stopping", "20 human-like, BC to early stopping",
             "3 expert, BC to early stopping")
THESIS = {
    "reach-valve": "1-epoch BC 65 % → PPO 90 % in 500 episodes, about half of PPO's; 10-epoch BC 100 % → PPO 97 %",
    "push-valve": "BC from 20 demonstrations 3/10 on the real arm; BC → PPO 1 success in 312 simulated episodes",
}


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.split(",")[0]).strip("_") + (
        "_1epoch" if "1 epoch" in name else "")


def compare_args(task: str, folder: Path, options: dict, args, methods: str) -> list[str]:
    cmd = ["compare", "--task", task, "--variant", "random", "--seeds", str(args.seeds), "--timesteps",
           str(args.timesteps), "--methods", methods, "--eval-freq", str(args.eval_freq), "--eval-episodes",
           str(args.eval_episodes), "--out", str(folder)]
    for key, value in options.items():
        cmd += [f"--{key.replace('_', '-')}", str(value)]
    return cmd


def targets(cell: str, scratch: dict, m: dict) -> list[str]:
    """The issue's targets for one cell: speed (imperfect warm starts), improvement over BC, no collapse."""
    out = []
    warm, base = m["bc_ppo"]["steps_to_90"], scratch["steps_to_90"]
    if cell in IMPERFECT:
        if warm["reached"] < len(warm["per_seed"]):
            out.append(f"speed missed (BC→PPO reached 90 % on {warm['reached']} of {len(warm['per_seed'])} seeds)")
        elif base["reached"] == 0:
            out.append("speed met (PPO from scratch never reached 90 %)")
        else:
            ratio = warm["mean"] / max(base["mean"], 1.0)
            out.append(f"speed {'met' if ratio <= 1 / 3 + 1e-9 else 'missed'} (ratio {ratio:.2f}, target ≤ 0.33"
                       f"{'' if base['reached'] == len(base['per_seed']) else '; scratch reached 90 % on only ' + str(base['reached']) + ' seeds'})")
    bc, ft = m["bc"]["heldout"]["iqm"]["iqm"], m["bc_ppo"]["heldout"]["iqm"]["iqm"]
    if bc < 0.97:
        need = bc + (1.0 - bc) / 2
        out.append(f"improvement {'met' if ft >= need - 1e-9 else 'missed'} ({bc:.1%} → {ft:.1%}, target ≥ {need:.1%})")
    drop = m["bc_ppo"]["worst_drop_below_base"]["max"]
    out.append(f"never 10 points below BC {'met' if drop <= 0.10 + 1e-9 else 'missed'} (worst {drop * 100:.0f} points)")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["reach-valve", "push-valve"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=50_000)
    ap.add_argument("--eval-freq", type=int, default=2_000)
    ap.add_argument("--eval-episodes", type=int, default=50)
    ap.add_argument("--out", type=Path, default=Path("runs/quality"))
    add_backend_options(ap)
    args = ap.parse_args()
    command = rerun_command("demo_quality.py", args)
    for task in args.tasks:
        lines = [f"Command: `{command}`. Machine: {machine()}.", ""]
        root = args.out / task
        scratch_cmd = compare_args(task, root / "scratch", {}, args, "ppo")
        scratch_results = run_compare(scratch_cmd, args)
        scratch = scratch_results["methods"]["ppo"]
        h = scratch["heldout"]
        other = "stochastic" if h["mode"] == "deterministic" else "deterministic"
        lines += [f"### {task}, random variant", "",
                  f"{args.seeds} seeds per method, {args.timesteps:,} PPO env steps, the default warm start, curves on "
                  f"{args.eval_episodes} {h['mode']} episodes every {args.eval_freq:,} steps, held-out success on "
                  f"{h['episodes_per_seed']} {h['mode']} episodes per seed from seed {h['first_seed']:,} (IQM over seeds, "
                  f"stratified-bootstrap 95 % interval). PPO from scratch (`python cli.py {shlex.join(scratch_cmd)}`): "
                  f"held-out {heldout_iqm(scratch_results, 'ppo', h['mode'])} ({heldout_iqm(scratch_results, 'ppo', other)} {other}), 90 % at "
                  f"{steps(scratch['steps_to_90'])} steps. Thesis: {THESIS[task]}.", "",
                  "| demonstrations | BC held-out | BC→PPO held-out | BC→PPO steps to 90 % (scratch: "
                  f"{steps(scratch['steps_to_90'])}) | P(BC→PPO > scratch) | P(BC→PPO > BC) | targets "
                  f"| BC held-out, {other} | BC→PPO held-out, {other} |",
                  "|---|---:|---:|---:|---:|---:|---|---:|---:|"]
        commands = []
        for cell, options in CELLS.items():
            cmd = compare_args(task, root / slug(cell), options, args, "bc,bc_ppo")
            res = run_compare(cmd, args)
            m, p = res["methods"], res["probability_of_improvement"]
            # PPO from scratch's held-out scores are shared: P(BC→PPO > scratch) is computed against them.
            from bc2rl.experiments.stats import probability_of_improvement

            vs = probability_of_improvement(m["bc_ppo"]["heldout"]["per_seed"], h["per_seed"])
            lines.append(f"| {cell} | {heldout_iqm(res, 'bc', h['mode'])} | {heldout_iqm(res, 'bc_ppo', h['mode'])} "
                         f"| {steps(m['bc_ppo']['steps_to_90'])} | {vs['probability']:.2f} "
                         f"| {p['bc_ppo>bc']['probability']:.2f} | {'; '.join(targets(cell, scratch, m))} "
                         f"| {heldout_iqm(res, 'bc', other)} | {heldout_iqm(res, 'bc_ppo', other)} |")
            commands.append(f"- {cell}: `python cli.py {shlex.join(cmd)}`")
        lines += ["", "Each cell's command:", "", *commands, ""]
        write_section(f"demo_quality {task}", "\n".join(lines), doc=DOC)
        print("wrote", DOC)


if __name__ == "__main__":
    main()
