"""How fast residual PPO over the expert reaches 90 %, against PPO from scratch, on curves fine enough
to tell (an evaluation every 1,000 env steps), where the expert is imperfect.

    python benchmarks/residual_speed.py --configs push-heavy push-wide --seeds 5 --timesteps 50000 \
        --residual-temperatures 3 6

``benchmarks/residual.py``'s configurations (the same env options), with the scripted expert, PPO
from scratch and residual PPO over the expert only, the residual at each of ``--residual-temperatures``
with ``--value-warmup`` env steps of the critic alone. Each configuration and temperature is one
``cli.py compare`` folder (``runs/residual_speed/<config>`` for the first temperature,
``<config>-t<T>`` for the others, resumable). The table goes into
docs/results/residual.md between this script's markers, with the issue's target: residual PPO over the
expert ends above both the expert and PPO from scratch and reaches 90 % in ≤ 1/5 of scratch's
steps.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from report import (REPO, add_backend_options, copy_finished_runs, heldout_iqm, machine, rerun_command, run_compare, steps,
                    write_section)
from residual import CONFIGS, compare_args, target

DOC = REPO / "docs" / "results" / "residual.md"
METHODS = ("expert", "ppo", "residual_expert")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", nargs="+", default=["push-heavy", "push-wide"], choices=list(CONFIGS))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=50_000)
    ap.add_argument("--eval-freq", type=int, default=1_000)
    ap.add_argument("--eval-episodes", type=int, default=30)
    ap.add_argument("--residual-temperatures", type=float, nargs="+", default=[3.0],
                    help="One row per temperature; the first's folder is runs/residual_speed/<config>, the "
                         "others' <config>-t<T>, with the expert's and scratch's runs copied from the first")
    ap.add_argument("--value-warmup", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/residual_speed"))
    add_backend_options(ap)
    args = ap.parse_args()
    temps = ", ".join(f"{t:g}" for t in args.residual_temperatures)
    lines = [f"Command: `{rerun_command('residual_speed.py', args)}`. Machine: {machine()}.", "",
             f"{args.seeds} seeds per method, {args.timesteps:,} PPO env steps, curves on {args.eval_episodes} episodes "
             f"every {args.eval_freq:,} steps; the residual's temperature {temps}, "
             f"{args.value_warmup:,} steps of the critic alone. Held-out success: 200 greedy episodes per seed from seed "
             "1,000,000, IQM over seeds with its stratified-bootstrap 95 % interval.", "",
             "| configuration | residual temperature | scripted expert, held-out | PPO from scratch, held-out "
             "| residual over the expert, held-out | steps to 90 %: scratch / residual | P(residual > expert) "
             "| P(residual > scratch) | target |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---|"]
    commands = []
    for name in args.configs:
        words = CONFIGS[name][2]
        first = args.out / name
        for i, temp in enumerate(args.residual_temperatures):
            folder = first if i == 0 else args.out / f"{name}-t{temp:g}"
            cmd = compare_args(name, args, METHODS, ["--residual-temperature", f"{temp:g}",
                                                     "--value-warmup", str(args.value_warmup)], out=folder)
            if i:  # the expert and PPO from scratch (run with the first) do not depend on the residual's options
                copy_finished_runs(first, folder, args.seeds, METHODS[:2])
            res = run_compare(cmd, args)
            m, p = res["methods"], res["probability_of_improvement"]
            mode = m["ppo"]["heldout"]["mode"]
            cells = [heldout_iqm(res, k, mode) for k in METHODS]
            speed = " / ".join(steps(m[k]["steps_to_90"]) for k in ("ppo", "residual_expert"))
            lines.append(f"| {words} | {temp:g} | {' | '.join(cells)} | {speed} | {p['residual_expert>expert']['probability']:.2f} "
                         f"| {p['residual_expert>ppo']['probability']:.2f} | {target(m)} |")
            commands.append(f"- {name}, temperature {temp:g}: `python cli.py {shlex.join(cmd)}`"
                            + ("" if i == 0 else f" (the expert's and scratch's runs copied from {first})"))
    lines += ["", "Each row's command:", "", *commands, ""]
    write_section("residual_speed", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
