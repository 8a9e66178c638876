"""Collect `cli.py compare` outputs into docs/RESULTS.md (tables, curves, targets).

    python benchmarks/results.py runs/compare_reach_thesis runs/compare_reach_random \
        runs/compare_push_thesis runs/compare_push_random

Each compare folder's table (its results.md), its curves (copied to docs/results/) and the
issue's targets, checked against its results.json, go into the section of RESULTS.md between
this script's markers; the prose around them is kept.
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
from pathlib import Path

from report import machine

DOC = Path(__file__).resolve().parent.parent / "docs" / "RESULTS.md"
BEGIN, END = "<!-- begin compare results -->", "<!-- end compare results -->"


def command(cfg: dict, folder: Path) -> str:
    return (f"python cli.py compare --task {cfg['task']} --variant {cfg['variant']} --seeds {cfg['seeds']} "
            f"--timesteps {cfg['timesteps']} --demos {cfg['demos']} --preset {cfg['preset']} "
            f"--eval-freq {cfg['eval_freq']} --eval-episodes {cfg['eval_episodes']}"
            f"{'' if cfg.get('eval_deterministic', True) else ' --stochastic-eval'} --out {folder}")


def targets(results: dict) -> list[str]:
    m, curves, cfg = results["methods"], results["curves"], results["config"]
    lines = []
    scratch = m["ppo"]["steps_to_95"]
    for method in ("bc_ppo", "bc_ppo_stab"):
        warm = m[method]["steps_to_95"]
        every = warm["reached"] == len(warm["per_seed"])
        if warm["reached"] == 0:
            verdict = "missed (never reached 95 %)"
        elif scratch["reached"] == 0:
            seeds = "" if every else f" on {warm['reached']} of {len(warm['per_seed'])} seeds, the others never"
            verdict = (f"{'met' if every else 'missed'}: {warm['mean']:,.0f} steps{seeds}; "
                       f"PPO from scratch never reached 95 % in {cfg['timesteps']:,} steps")
        else:
            ok = every and warm["mean"] <= scratch["mean"] / 5
            verdict = (f"{'met' if ok else 'missed'}: {warm['mean']:,.0f} vs {scratch['mean']:,.0f} steps "
                       f"(ratio {warm['mean'] / max(scratch['mean'], 1):.2f}; target ≤ 0.20"
                       f"{'' if warm['reached'] == len(warm['per_seed']) else '; not every seed reached it'})")
        lines.append(f"- {m[method]['label']} reaches 95 % in ≤ 1/5 of PPO's steps: {verdict}")
    for method in ("bc_ppo", "bc_ppo_stab"):
        drops = []
        for seed, runs in curves.items():
            bc = runs["bc"]["curve"][0]["success_rate"]
            low = min(r["success_rate"] for r in runs[method]["curve"])
            drops.append(bc - low)
        worst = max(drops)
        lines.append(f"- {m[method]['label']} never falls > 10 points below BC: "
                     f"{'met' if worst <= 0.10 + 1e-9 else 'missed'} (largest drop {worst * 100:.0f} points)")
    if cfg["task"] == "push-valve":
        for method in ("bc_ppo", "bc_ppo_stab"):
            f = m[method]["final_success"]["mean"]
            lines.append(f"- {m[method]['label']} final success ≥ 90 %: {'met' if f >= 0.9 else 'missed'} ({f:.1%})")
    return lines


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+", type=Path)
    args = ap.parse_args()
    images = DOC.parent / "results"
    images.mkdir(parents=True, exist_ok=True)
    body = [BEGIN, f"Machine: {machine()}. Regenerate this section with "
            f"`python benchmarks/results.py {' '.join(str(f) for f in args.folders)}`.", ""]
    for folder in args.folders:
        results = json.loads((folder / "results.json").read_text())
        cfg = results["config"]
        name = f"{cfg['task']}_{cfg['variant']}"
        shutil.copy(folder / "curves.png", images / f"{name}.png")
        body += [f"### {cfg['task']}, {cfg['variant']} variant", "", f"`{command(cfg, folder)}`", "",
                 (folder / "results.md").read_text().strip(), "", f"![{name}](results/{name}.png)", "",
                 "Targets:", "", *targets(results), ""]
    body.append(END)
    text = DOC.read_text() if DOC.exists() else "# Results\n\n" + BEGIN + "\n" + END + "\n"
    block = "\n".join(body)
    text = re.sub(re.escape(BEGIN) + ".*?" + re.escape(END), lambda _: block, text, flags=re.S)
    DOC.write_text(text)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
