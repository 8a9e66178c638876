"""The grasp tasks' evidence: PPO from scratch, BC and BC→PPO on reach-turn-valve and turn-valve
(random variants), with the sparse reward and with the shaped one.

    python benchmarks/grasp_tasks.py --tasks reach-turn-valve --seeds 5 --timesteps 200000
    python benchmarks/grasp_tasks.py --tasks turn-valve --seeds 5 --timesteps 100000

Each (task, reward) pair is one ``cli.py compare`` folder (``runs/grasp/<task>/<reward>``) with
20 expert demonstrations and the default warm start; rerun the same command and finished runs are
kept. The tables go into docs/results/grasp.md between this script's markers (one section per task),
with the commands and the issue's targets checked:

- sparse reward: BC→PPO ≥ 90 % held-out while PPO from scratch stays ≤ 20 % at the same budget;
- shaped reward: BC→PPO reaches 90 % in ≤ 1/5 of scratch's steps.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
from pathlib import Path

from report import (REPO, add_backend_options, doc_link, heldout_iqm, machine, rerun_command, run_compare, steps,
                    write_section)

DOC = REPO / "docs" / "results" / "grasp.md"
REWARDS = ("sparse", "shaped")


def compare_args(task: str, reward: str, args) -> list[str]:
    return ["compare", "--task", task, "--variant", "random", "--env-kwargs", json.dumps({"reward_mode": reward}),
            "--seeds", str(args.seeds), "--timesteps", str(args.timesteps), "--methods", "ppo,bc,bc_ppo",
            "--demos", str(args.demos), "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes),
            "--out", str(args.out / task / reward)]


def target(reward: str, m: dict) -> str:
    """The issue's target for this reward, checked on the held-out IQMs and the curves."""
    if reward == "sparse":
        warm, scratch = m["bc_ppo"]["heldout"]["iqm"]["iqm"], m["ppo"]["heldout"]["iqm"]["iqm"]
        met = warm >= 0.90 - 1e-9 and scratch <= 0.20 + 1e-9
        return (f"{'met' if met else 'missed'}: BC→PPO {warm:.1%} (target ≥ 90 %), PPO from scratch {scratch:.1%} "
                "(target ≤ 20 %)")
    warm, scratch = m["bc_ppo"]["steps_to_90"], m["ppo"]["steps_to_90"]
    n = len(warm["per_seed"])
    if warm["reached"] < n:
        return f"missed: BC→PPO reached 90 % on {warm['reached']} of {n} seeds"
    if scratch["reached"] == 0:
        return "met: PPO from scratch never reached 90 %"
    ratio = warm["mean"] / max(scratch["mean"], 1.0)
    partial = "" if scratch["reached"] == n else f"; scratch reached 90 % on only {scratch['reached']} seeds"
    return f"{'met' if ratio <= 0.2 + 1e-9 else 'missed'}: steps ratio {ratio:.2f} (target ≤ 0.20{partial})"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["reach-turn-valve", "turn-valve"])
    ap.add_argument("--rewards", nargs="+", default=list(REWARDS), choices=REWARDS)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=200_000)
    ap.add_argument("--demos", type=int, default=20)
    ap.add_argument("--eval-freq", type=int, default=10_000)
    ap.add_argument("--eval-episodes", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path("runs/grasp"))
    add_backend_options(ap)
    args = ap.parse_args()
    command = rerun_command("grasp_tasks.py", args)
    for task in args.tasks:
        lines = [f"Command: `{command}`. Machine: {machine()}.", "",
                 f"### {task}, random variant" + ("" if args.demos == 20 else f", {args.demos} demonstrations"), "",
                 f"{args.seeds} seeds per method, {args.timesteps:,} PPO env steps, {args.demos} expert demonstrations, "
                 f"the default warm start, curves on {args.eval_episodes} episodes every {args.eval_freq:,} steps; "
                 "held-out success is the IQM over seeds with its stratified-bootstrap 95 % interval.", "",
                 "| reward | PPO from scratch, held-out | BC, held-out | BC→PPO, held-out | steps to 90 %: scratch "
                 "| steps to 90 %: BC→PPO | P(BC→PPO > scratch) | P(BC→PPO > BC) | wall time per run, s (scratch / BC→PPO) "
                 "| target |",
                 "|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
        commands, first = [], None
        for reward in args.rewards:
            cmd = compare_args(task, reward, args)
            res = run_compare(cmd, args)
            m, p = res["methods"], res["probability_of_improvement"]
            h = m["ppo"]["heldout"]
            first = first or h
            lines.append(f"| {reward} | {heldout_iqm(res, 'ppo', h['mode'])} | {heldout_iqm(res, 'bc', h['mode'])} "
                         f"| {heldout_iqm(res, 'bc_ppo', h['mode'])} | {steps(m['ppo']['steps_to_90'])} "
                         f"| {steps(m['bc_ppo']['steps_to_90'])} | {p['bc_ppo>ppo']['probability']:.2f} "
                         f"| {p['bc_ppo>bc']['probability']:.2f} | {m['ppo']['wall_time']['mean']:.0f} / "
                         f"{m['bc_ppo']['wall_time']['mean']:.0f} | {target(reward, m)} |")
            suffix = "" if args.demos == 20 else f"_{args.demos}demos"
            curves = REPO / "docs" / "grasp" / f"{task}_{reward}{suffix}.png"
            curves.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(args.out / task / reward / "curves.png", curves)
            commands.append(f"- {reward}: `python cli.py {shlex.join(cmd)}`; curves: "
                            f"[{curves.name}]({doc_link(curves, DOC)})")
        lines += ["", f"Held-out: {first['episodes_per_seed']} {first['mode']} episodes per seed from seed "
                  f"{first['first_seed']:,}. Each row's command:", "", *commands, ""]
        section = f"grasp_tasks {task}" + ("" if args.demos == 20 else f" {args.demos} demos")
        write_section(section, "\n".join(lines), doc=DOC)
        print("wrote", DOC)


if __name__ == "__main__":
    main()
