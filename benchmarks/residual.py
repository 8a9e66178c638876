"""Residual PPO against the scripted expert, BC, BC→PPO and PPO from scratch, where the expert is
imperfect.

    python benchmarks/residual.py --configs push-heavy push-wide push-wide-t3 reach-noise --seeds 5 --timesteps 50000

Each configuration is one ``cli.py compare`` folder (``runs/residual/<config>``) running the
expert, PPO from scratch, BC (20 expert demonstrations), BC→PPO (the default warm start), and
residual PPO over the expert and over BC (the compare's residual defaults: temperature 1, the
critic alone for the first 5,000 steps); rerun the same command and finished runs are kept. The
table goes into docs/results/residual.md between this script's markers, with the issue's target checked
where the expert is below 95 %: residual PPO over the expert ends above both the expert and PPO
from scratch (held-out IQM over seeds) and reaches 90 % in ≤ 1/5 of scratch's steps.
"""

from __future__ import annotations

import argparse
import json
import shlex
import shutil
from pathlib import Path

from report import (REPO, add_backend_options, copy_finished_runs, doc_link, heldout_iqm, machine, rerun_command,
                    run_compare, steps, write_section)

DOC = REPO / "docs" / "results" / "residual.md"
_WIDE = {"valve_x_range": [-0.03, 0.03], "valve_z_range": [-0.03, 0.03]}
#: name → (task, env options on top of the random variant, in words, compare's residual options).
CONFIGS: dict[str, tuple[str, dict, str, list[str]]] = {
    "push-heavy": ("push-valve", {"valve_friction_range": [0.002, 0.2], "valve_damping_range": [0.001, 0.1]},
                   "push-valve, friction 0.002–0.2 N·m and damping 0.001–0.1 N·m·s/rad", []),
    "push-wide": ("push-valve", _WIDE, "push-valve, valve pose ±3 cm (twice the variant's)", []),
    "push-wide-t3": ("push-valve", _WIDE, "the same, residual temperature 3", ["--residual-temperature", "3"]),
    "reach-noise": ("reach-valve", {"obs_noise": 0.02}, "reach-valve, observation noise 0.02", []),
}
#: A configuration that differs from another only in the residual options reuses that one's runs of
#: the other methods (copied: they do not depend on the residual options).
REUSES = {"push-wide-t3": "push-wide"}
NOT_RESIDUAL = ("expert", "ppo", "bc", "bc_ppo")
METHODS = ("expert", "ppo", "bc", "bc_ppo", "residual_expert", "residual_bc")


def compare_args(name: str, args, methods: tuple[str, ...] = METHODS, residual: list[str] | None = None,
                 out: Path | None = None) -> list[str]:
    """The ``cli.py compare`` arguments of configuration ``name`` (its own residual options unless
    ``residual`` gives others; its folder under ``args.out`` unless ``out`` is given)."""
    task, options, _, own = CONFIGS[name]
    return ["compare", "--task", task, "--variant", "random", "--env-kwargs", json.dumps(options),
            "--seeds", str(args.seeds), "--timesteps", str(args.timesteps), "--methods", ",".join(methods),
            "--eval-freq", str(args.eval_freq), "--eval-episodes", str(args.eval_episodes),
            *(own if residual is None else residual), "--out", str(out or args.out / name)]


def reuse_runs(name: str, args) -> None:
    """Copy the finished runs of the methods that ignore the residual options from the configuration
    ``name`` reuses (once: runs already there are kept)."""
    source = args.out / REUSES[name]
    if not (source / "results.json").exists():
        raise SystemExit(f"{name} reuses {source}'s runs: run --configs {REUSES[name]} first")
    copy_finished_runs(source, args.out / name, args.seeds, NOT_RESIDUAL)


def target(m: dict) -> str:
    """The issue's target, checked where it applies (the expert below 95 %)."""
    iqm = {k: m[k]["heldout"]["iqm"]["iqm"] for k in ("expert", "ppo", "residual_expert")}
    if iqm["expert"] >= 0.95:
        return f"does not apply (the expert is at {iqm['expert']:.1%})"
    above = iqm["residual_expert"] > iqm["expert"] and iqm["residual_expert"] > iqm["ppo"]
    res, scratch = m["residual_expert"]["steps_to_90"], m["ppo"]["steps_to_90"]
    n = len(res["per_seed"])
    if res["reached"] < n:
        speed, fast = f"residual reached 90 % on {res['reached']} of {n} seeds", False
    elif scratch["reached"] == 0:
        speed, fast = "PPO from scratch never reached 90 %", True
    else:
        ratio = res["mean"] / max(scratch["mean"], 1.0)
        speed, fast = f"steps ratio {ratio:.2f} (target ≤ 0.20)", ratio <= 0.2 + 1e-9
    ends = "ends above the expert and scratch" if above else "does not end above both the expert and scratch"
    return f"{'met' if above and fast else 'missed'}: {ends}; {speed}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=50_000)
    ap.add_argument("--eval-freq", type=int, default=5_000)
    ap.add_argument("--eval-episodes", type=int, default=30)
    ap.add_argument("--out", type=Path, default=Path("runs/residual"))
    add_backend_options(ap)
    args = ap.parse_args()
    command = rerun_command("residual.py", args)
    labels = ("scripted expert", "PPO from scratch", "BC", "BC→PPO", "residual over the expert", "residual over BC")
    lines = [f"Command: `{command}`. Machine: {machine()}.", "",
             f"{args.seeds} seeds per method, {args.timesteps:,} PPO env steps, 20 expert demonstrations for BC, "
             f"curves on {args.eval_episodes} episodes every {args.eval_freq:,} steps. Held-out success: the IQM over "
             "seeds with its stratified-bootstrap 95 % interval (the expert's seeds differ only in their curve "
             "episodes' torch seed, so its per-seed figures are equal).", "",
             "| configuration | " + " | ".join(f"{x}, held-out" for x in labels)
             + " | steps to 90 %: scratch / BC→PPO / residual over the expert / over BC "
               "| P(residual over the expert > expert) | P(residual over the expert > scratch) | target |",
             "|---|" + "---:|" * (len(labels) + 3) + "---|"]
    commands, first = [], None
    for name in args.configs:
        cmd = compare_args(name, args)
        if name in REUSES:
            reuse_runs(name, args)
        res = run_compare(cmd, args)
        m, p = res["methods"], res["probability_of_improvement"]
        mode = m["ppo"]["heldout"]["mode"]
        first = first or m["ppo"]["heldout"]
        cells = [heldout_iqm(res, k, mode) for k in METHODS]
        speed = " / ".join(steps(m[k]["steps_to_90"]) for k in ("ppo", "bc_ppo", "residual_expert", "residual_bc"))
        lines.append(f"| {CONFIGS[name][2]} | {' | '.join(cells)} | {speed} "
                     f"| {p['residual_expert>expert']['probability']:.2f} | {p['residual_expert>ppo']['probability']:.2f} "
                     f"| {target(m)} |")
        curves = REPO / "docs" / "residual" / f"{name}.png"
        curves.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(args.out / name / "curves.png", curves)
        commands.append(f"- {name}: `python cli.py {shlex.join(cmd)}`; curves: [{curves.name}]({doc_link(curves, DOC)})")
    reused = [f"{n} (from {REUSES[n]})" for n in args.configs if n in REUSES]
    lines += ["", f"Held-out: {first['episodes_per_seed']} {first['mode']} episodes per seed from seed "
              f"{first['first_seed']:,}."
              + (f" The expert, PPO from scratch, BC and BC→PPO runs of {', '.join(reused)} are copies: they do not "
                 "depend on the residual options." if reused else "") + " Each row's command:", "", *commands, ""]
    write_section("residual", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
