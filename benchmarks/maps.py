"""Success maps of the expert, BC, BC→PPO and PPO from scratch on reach-valve and push-valve
(random variants), inside and beyond the training ranges: docs/MAPS.md.

    python benchmarks/maps.py [--episodes-per-cell 20] [--grid 7] [--remake xz angle_size]

The policies are seed 0 of the demonstration-quality matrix's "20 expert" cell and of its PPO from
scratch (``benchmarks/demo_quality.py``; run here, resumably, if ``runs/quality`` lacks them).
Each policy gets a map over the valve's x and z offsets (twice the training range each way) and one
over the handle's angle (beyond its range) × the valve's size (scaled 0.5–1.5×), through
``cli.py map``; the images go into
``docs/maps/`` and the tables into docs/MAPS.md between this script's markers.
"""

from __future__ import annotations

import argparse
import csv
import shlex
import subprocess
import sys
from pathlib import Path

from demo_quality import compare_args
from report import REPO, add_backend_options, backend_args, machine, rerun_command, write_section

DOC = REPO / "docs" / "MAPS.md"
HEADER = ("# Success maps\n\nWhere each policy succeeds, over the valve's parameters. Each section is written by "
          "`benchmarks/maps.py`; rerun the command beside it to refresh it.\n")
#: The budgets of demo_quality's commands in docs/results/demo-quality.md, whose seed-0 policies are mapped.
BUDGETS = {"reach-valve": 80_000, "push-valve": 20_000}
#: The handle-angle sweep of each task: beyond the training range on both sides.
ANGLES = {"reach-valve": (-3.6, 0.6), "push-valve": (-0.45, 0.45)}


def policies(task: str, quality: Path, backend=None) -> dict[str, str]:
    """Label → MODEL argument of ``cli.py map``; trains what is missing with demo_quality's compares."""
    args = argparse.Namespace(seeds=5, timesteps=BUDGETS[task], eval_freq=2_000, eval_episodes=50)
    runs = {"20_expert": ({"demos": 20}, "bc,bc_ppo"), "scratch": ({}, "ppo")}
    for cell, (options, methods) in runs.items():
        folder = quality / task / cell
        if not (folder / "seed_0").exists():
            cmd = compare_args(task, folder, options, args, methods)
            subprocess.run([sys.executable, str(REPO / "cli.py"), *cmd, *backend_args(backend)], check=True, cwd=REPO)
    return {"scripted expert": "expert", "BC": str(quality / task / "20_expert" / "seed_0" / "bc"),
            "BC→PPO": str(quality / task / "20_expert" / "seed_0" / "bc_ppo"),
            "PPO from scratch": str(quality / task / "scratch" / "seed_0" / "ppo")}


def rate(path: Path, inside) -> tuple[str, str]:
    """Success inside and outside the training ranges, all their cells' episodes pooled:
    rate [95 % Wilson interval] (episodes)."""
    from bc2rl.envs.rollout import wilson_interval

    with open(path) as f:
        rows = list(csv.DictReader(f))
    out = []
    for part in ([r for r in rows if inside(r)], [r for r in rows if not inside(r)]):
        k, n = sum(int(r["successes"]) for r in part), sum(int(r["episodes"]) for r in part)
        lo, hi = wilson_interval(k, n)
        out.append(f"{k / n:.0%} [{lo:.0%}, {hi:.0%}] ({n:,})" if n else "–")
    return out[0], out[1]


#: The size sweep: the whole valve scaled 0.5–1.5× (the training domain is 1×).
SIZES = (0.5, 1.5, 5)
KINDS = ("xz", "angle_size")


def main() -> None:
    from bc2rl.envs import get_task

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes-per-cell", type=int, default=20)
    ap.add_argument("--grid", type=int, default=7)
    ap.add_argument("--tasks", nargs="+", default=list(BUDGETS))
    ap.add_argument("--quality", type=Path, default=Path("runs/quality"))
    ap.add_argument("--remake", nargs="+", default=list(KINDS), choices=KINDS,
                    help="maps to make afresh; the others are read from their CSVs in docs/maps")
    add_backend_options(ap)
    args = ap.parse_args()
    images = REPO / "docs" / "maps"
    command = rerun_command("maps.py", args)
    s0, s1, sn = SIZES
    sizes = [round(s0 + i * (s1 - s0) / (sn - 1), 6) for i in range(sn)]
    for task in args.tasks:
        kw = get_task(task).env_kwargs("random")
        (x0, x1), (z0, z1), (a0, a1) = kw["valve_x_range"], kw["valve_z_range"], kw["handle_angle_range"]
        axes = {"xz": ["--x", f"valve_x:{2 * x0}:{2 * x1}:{args.grid}", "--y", f"valve_z:{2 * z0}:{2 * z1}:{args.grid}"],
                "angle_size": ["--x", f"handle_angle:{ANGLES[task][0]}:{ANGLES[task][1]}:{2 * args.grid - 1}",
                               "--y", f"size_scale:{s0}:{s1}:{sn}"]}
        inside = {"xz": lambda r: x0 - 1e-9 <= float(r["valve_x"]) <= x1 + 1e-9 and z0 - 1e-9 <= float(r["valve_z"]) <= z1 + 1e-9,
                  "angle_size": lambda r: a0 - 1e-9 <= float(r["handle_angle"]) <= a1 + 1e-9
                  and abs(float(r["size_scale"]) - 1.0) < 1e-9}
        lines = [f"Command: `{command}`. Machine: {machine()}.", "", f"### {task}, random variant", "",
                 f"{args.episodes_per_cell} episodes per cell, the same seeds in every cell (from 1,000,000), the "
                 "unmapped parameters drawn as the random variant draws them; greedy policies. Training ranges: "
                 f"valve x {x0:+.3f}…{x1:+.3f} m, z {z0:+.3f}…{z1:+.3f} m, handle angle {a0:+.2f}…{a1:+.2f} rad, "
                 f"the valve at its nominal size (1×; the size maps scale it {s0}–{s1}×).", "",
                 "| policy | valve x × z: inside the training ranges | outside | handle angle × size: inside | outside "
                 "| maps |", "|---|---:|---:|---:|---:|---|"]
        by_size = ["| policy | " + " | ".join(f"{v:g}×" for v in sizes) + " |", "|---|" + "---:|" * len(sizes)]
        commands = []
        for label, model in policies(task, args.quality, args).items():
            slug = f"{task}_{label.split()[0].lower().replace('→', '_')}"
            cells = []
            for kind in KINDS:
                cmd = ["map", model, "--task", task, *axes[kind], "--episodes-per-cell", str(args.episodes_per_cell),
                       "--out", str(images / f"{slug}_{kind}"), "--overwrite"]
                if kind in args.remake or not (images / f"{slug}_{kind}.csv").exists():
                    subprocess.run([sys.executable, str(REPO / "cli.py"), *cmd, *backend_args(args)], check=True, cwd=REPO)
                commands.append(f"- {label}, {kind.replace('_', ' × ')}: `python cli.py {shlex.join(cmd)}`")
                cells += rate(images / f"{slug}_{kind}.csv", inside[kind])
            lines.append(f"| {label} | {' | '.join(cells)} "
                         f"| [x × z](maps/{slug}_xz.png), [angle × size](maps/{slug}_angle_size.png) |")
            in_range = [lambda r, v=v: abs(float(r["size_scale"]) - v) < 1e-9 and a0 - 1e-9 <= float(r["handle_angle"]) <= a1 + 1e-9
                        for v in sizes]
            by_size.append(f"| {label} | " + " | ".join(rate(images / f"{slug}_angle_size.csv", f)[0] for f in in_range) + " |")
        lines += ["", "Success with all the cells' episodes pooled, [95 % Wilson interval] (episodes). By the valve's "
                  "size, with the handle angles inside the training range:", "", *by_size, "", "Each map's command:", "",
                  *commands, ""]
        write_section(f"maps {task}", "\n".join(lines), doc=DOC, header=HEADER)
        print("wrote", DOC)


if __name__ == "__main__":
    main()
