"""Why PPO leaves a good BC policy where it was, and what makes the warm start keep learning.

    python benchmarks/warm_start.py [--task reach-valve] [--seeds 5] [--timesteps 40000]

For a good BC policy (20 expert demonstrations, BC to early stopping) and a poor one (the same, 1
epoch), fine-tunes with each warm-start preparation or regulariser below (``cli.py compare`` folders under
``runs/warm_start/<task>/``, resumable), and reports held-out success (IQM over seeds with 95 %
intervals) and what SB3 logs over PPO's first updates (entropy, approx KL, clip fraction,
explained variance, value loss; from each run's ``progress.csv``), beside PPO from scratch. The
tables go into docs/results/warm-start.md between this script's markers.
"""

from __future__ import annotations

import argparse
import csv
import json
import shlex
from pathlib import Path

import numpy as np

from report import REPO, add_backend_options, heldout_iqm, machine, run_compare, write_section

DOC = REPO / "docs" / "results" / "warm-start.md"
#: Each preparation's compare options (flag → value) beyond the defaults of ``cli.py compare``.
NO_TERM = {"bc_reg_weight": 0}
SETTINGS: dict[str, dict] = {
    "weights only": {"target_entropy": 0, "value_pretrain": 0, **NO_TERM},
    "tempered to 0.5 nats": {"target_entropy": 0.5, "value_pretrain": 0, **NO_TERM},
    "critic pre-trained (20 epochs)": {"target_entropy": 0, "value_pretrain": 20, **NO_TERM},
    "sharpened to 0.05 nats + critic pre-trained": {"target_entropy": 0.05, "value_pretrain": 20, **NO_TERM},
    "tempered up to 1.2 nats + critic pre-trained": {"target_entropy": 1.2, "value_pretrain": 20, **NO_TERM},
    "KL-to-BC term (weight 0.1) + critic pre-trained": {"target_entropy": 0, "value_pretrain": 20,
                                                        "bc_reg_weight": 0.1, "bc_reg_steps": 0, "bc_reg_loss": "kl",
                                                        "bc_reg_target": "bc", "bc_reg_when": "always"},
    "actor learning rate × 0.3 + critic pre-trained": {"target_entropy": 0, "value_pretrain": 20,
                                                       "actor_lr_scale": 0.3, **NO_TERM},
    "demo term, NLL (weight 0.1 → 0 over 20,000 steps) + critic pre-trained": {
        "target_entropy": 0, "value_pretrain": 20, "bc_reg_weight": 0.1, "bc_reg_steps": 20_000,
        "bc_reg_loss": "kl", "bc_reg_target": "demos", "bc_reg_when": "always"},
    "demo term, MSE (weight 1.0 → 0 over 20,000 steps) + critic pre-trained": {
        "target_entropy": 0, "value_pretrain": 20, "bc_reg_weight": 1.0, "bc_reg_steps": 20_000,
        "bc_reg_loss": "mse", "bc_reg_target": "demos", "bc_reg_when": "always"},
}
#: What ``finetune``, ``compare`` and ``pipeline`` do by default from each start (WARM_START_DEFAULTS
#: and STABILISER_DEFAULTS in bc2rl/rl/training.py): the demo term only over a BC run cut short, at
#: weight 5.0, which the demonstration matrix measures (benchmarks/demo_quality.py), so no cell here
#: is the poor start's default.
DEFAULT = {"good BC (to early stopping)": "critic pre-trained (20 epochs)", "poor BC (1 epoch)": None}
#: The good start is capped at 30 epochs, BC's default budget when these runs were made (for 20
#: demonstrations BC's default budget now measures the same: "BC's training budget").
STARTS: dict[str, dict] = {"good BC (to early stopping)": {"bc_epochs": 30}, "poor BC (1 epoch)": {"bc_epochs": 1}}
#: SB3's logged quantities (progress.csv columns) and how the table names them.
DIAGNOSTICS = {"train/entropy_loss": "entropy", "train/approx_kl": "approx KL", "train/clip_fraction": "clip fraction",
               "train/explained_variance": "explained variance", "train/value_loss": "value loss"}
FIRST_UPDATES = 5


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name).strip("_")


def first_updates(folder: Path) -> dict[str, float]:
    """Mean of each diagnostic over the run's first updates (entropy as a positive number)."""
    with (folder / "progress.csv").open() as f:
        rows = [r for r in csv.DictReader(f) if r.get("train/value_loss")]
    out = {}
    for key, name in DIAGNOSTICS.items():
        vals = [float(r[key]) for r in rows[:FIRST_UPDATES] if r.get(key)]
        out[name] = float(np.mean(vals)) * (-1 if key == "train/entropy_loss" else 1) if vals else float("nan")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="reach-valve")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=40_000)
    ap.add_argument("--out", type=Path, default=Path("runs/warm_start"))
    add_backend_options(ap)
    args = ap.parse_args()
    root = args.out / args.task
    base = ["compare", "--task", args.task, "--variant", "random", "--seeds", str(args.seeds),
            "--timesteps", str(args.timesteps)]
    scratch_cmd = base + ["--methods", "ppo", "--out", str(root / "scratch")]
    scratch = run_compare(scratch_cmd, args)
    diag = {"PPO from scratch": [first_updates(root / "scratch" / f"seed_{s}" / "ppo") for s in range(args.seeds)]}
    h = scratch["methods"]["ppo"]["heldout"]
    lines = [f"Command: `python benchmarks/warm_start.py --task {args.task} --seeds {args.seeds} --timesteps "
             f"{args.timesteps} --out {args.out}`. Machine: {machine()}.", "",
             f"{args.task}, random variant, 20 expert demonstrations, {args.seeds} seeds, {args.timesteps:,} PPO env "
             f"steps, held-out success on {h['episodes_per_seed']} {h['mode']} episodes per seed (IQM over seeds, "
             f"95 % interval). PPO from scratch: {heldout_iqm(scratch, 'ppo', h['mode'])} (`python cli.py {shlex.join(scratch_cmd)}`).", "",
             "| start | preparation | entropy after loading, nats | BC held-out | BC→PPO held-out "
             "| P(BC→PPO > BC) | worst drop below BC | steps to 90 % | BC held-out, stochastic "
             "| BC→PPO held-out, stochastic |", "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    commands = []
    for start, start_opts in STARTS.items():
        for name, opts in SETTINGS.items():
            folder = root / slug(start) / slug(name)
            cmd = base + ["--methods", "bc,bc_ppo"]
            for k, v in {**opts, **start_opts}.items():
                cmd += [f"--{k.replace('_', '-')}", str(v)]
            cmd += ["--out", str(folder)]
            res = run_compare(cmd, args)
            m = res["methods"]
            reports = [json.loads((folder / f"seed_{s}" / "bc_ppo" / "config.json").read_text())["warm_start_report"]
                       for s in range(args.seeds)]
            ent = np.mean([r["entropy_before"] for r in reports]), np.mean([r["entropy_after"] for r in reports])
            diag[f"BC→PPO, {start}, {name}"] = [first_updates(folder / f"seed_{s}" / "bc_ppo") for s in range(args.seeds)]
            s90 = m["bc_ppo"]["steps_to_90"]
            s90_text = f"{s90['mean']:,.0f} ({s90['reached']}/{args.seeds})" if s90["reached"] else "not reached"
            lines.append(f"| {start} | {name}{' **(the default)**' if name == DEFAULT[start] else ''} | {ent[0]:.2f} → {ent[1]:.2f} | {heldout_iqm(res, 'bc', h['mode'])} "
                         f"| {heldout_iqm(res, 'bc_ppo', h['mode'])} | {res['probability_of_improvement']['bc_ppo>bc']['probability']:.2f} "
                         f"| {m['bc_ppo']['worst_drop_below_base']['max'] * 100:.0f} points "
                         f"| {s90_text} | {heldout_iqm(res, 'bc', 'stochastic')} | {heldout_iqm(res, 'bc_ppo', 'stochastic')} |")
            commands.append(f"- {start}, {name}: `python cli.py {shlex.join(cmd)}`")
    lines += ["", f"What SB3 logged over the first {FIRST_UPDATES} PPO updates (mean over seeds):", "",
              "| run | " + " | ".join(DIAGNOSTICS.values()) + " |", "|---|" + "---:|" * len(DIAGNOSTICS)]
    for run_name, rows in diag.items():
        lines.append(f"| {run_name} | " + " | ".join(f"{np.nanmean([r[d] for r in rows]):.3g}" for d in DIAGNOSTICS.values()) + " |")
    lines += ["", "Commands:", "", *commands, ""]
    write_section("warm_start", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
