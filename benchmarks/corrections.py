"""Learning from corrections: BC after rounds of the stand-in operator's takeovers (HG-DAgger)
against BC from 20, 50 and 100 full demonstrations, by operator-labelled frames.

    python benchmarks/corrections.py [--tasks reach-valve reach-turn-valve] [--seeds 5] [--rounds 4] [--bc mse|nll-noval]

On each task's random variant and seeds 0 … S−1: BC from 20 expert demonstrations (recorded as
``cli.py compare`` records them), then ``cli.py dagger``'s loop from it (the scripted expert
correcting, 5 episodes a round), and BC from 20, 50 and 100 demonstrations. Every BC is greedy on
the same held-out episodes (200 per seed); the table gives the IQM over seeds with its 95 %
interval, the operator-labelled frames (a demonstration's every frame, a correction's takeovers)
and the takeover rate of each round. ``--bc`` chooses every BC's loss (:data:`BC_VARIANTS`: the
thesis's MSE with BC's validation split, or the negative log-likelihood on every frame); DAgger's
rounds retrain with their first BC's. Resumable: finished runs under ``runs/corrections`` (MSE) or
``runs/corrections-<variant>`` are kept. The table goes into docs/results/corrections.md between this script's
markers (``corrections``, or ``corrections-<variant>``), the takeover-rate plot into
docs/results/corrections_takeovers[-<variant>].png.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict
from pathlib import Path

import numpy as np

from report import NLL_BC, REPO, bc_text, doc_link, machine, write_section

DOC = REPO / "docs" / "results" / "corrections.md"
PLOT = REPO / "docs" / "results" / "corrections_takeovers.png"
DEMOS = (20, 50, 100)
EPISODES_PER_ROUND = 5
#: BC's settings per variant (BCConfig fields).
BC_VARIANTS = {"mse": {}, "nll-noval": NLL_BC}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["reach-valve", "reach-turn-valve"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--bc", default="mse", choices=BC_VARIANTS, help="BC's loss (BC_VARIANTS)")
    ap.add_argument("--out", type=Path, default=None, help="default: runs/corrections[-<variant>]")
    args = ap.parse_args()
    suffix = "" if args.bc == "mse" else f"-{args.bc}"
    args.out = args.out or Path(f"runs/corrections{suffix}")
    plot = PLOT.with_name(f"{PLOT.stem}{suffix}{PLOT.suffix}")

    from bc2rl.bc.trainer import BCConfig, run_bc
    from bc2rl.datasets.lerobot_io import load_arrays, open_dataset
    from bc2rl.envs import get_task
    from bc2rl.experiments.compare import fmt_interval
    from bc2rl.experiments.dagger import run_dagger
    from bc2rl.experiments.demos import record_demos
    from bc2rl.experiments.stats import iqm_interval
    from bc2rl.policy.evaluation import HELDOUT_EPISODES, PROBE_EPISODES

    cmd = (f"python benchmarks/corrections.py --tasks {' '.join(args.tasks)} --seeds {args.seeds} "
           f"--rounds {args.rounds}" + (f" --bc {args.bc}" if suffix else ""))
    lines = [f"Command: `{cmd}`. Machine: {machine()}.", "",
             f"Greedy held-out success of BC ({HELDOUT_EPISODES} episodes per seed, IQM over {args.seeds} seeds with "
             "95 % interval) against the frames an operator labelled: every frame of a full demonstration, only the "
             f"takeovers of a correction. DAgger: from BC on 20 expert demonstrations, {EPISODES_PER_ROUND} episodes "
             "a round corrected by the scripted expert (`cli.py dagger`; it takes over after two consecutive "
             "departures), BC retrained on the demonstrations and every round's takeovers (the policy's own frames "
             "left out, as HG-DAgger). Takeover rate: the round's takeover frames over its frames, in the episodes it "
             "corrected (the previous round's policy; mean over seeds); episodes taken over: the share of those episodes "
             "in which it took over at least once. Probed: the share of steps the same stand-in "
             f"takes over when it watches the row's policy on the first {PROBE_EPISODES} held-out episodes, the same "
             "episodes every round, nothing recorded (mean over seeds, with the lowest and highest seed's). "
             f"Every BC: {bc_text(asdict(BCConfig(**BC_VARIANTS[args.bc])))}.", ""]
    curves = {}
    for task in args.tasks:
        env_kwargs = get_task(task).env_kwargs("random")
        rows: dict[str, tuple[list[float], list[int], str, str, str]] = {}
        for n in DEMOS:
            dataset = record_demos(task, env_kwargs, args.out / task / f"{n}_expert" / "dataset", n)
            rates, frames = [], []
            for seed in range(args.seeds):
                folder = args.out / task / f"{n}_expert" / f"bc_seed_{seed}"
                if not (folder / "bc_report.json").exists():
                    run_bc(dataset, task, folder, BCConfig(seed=seed, **BC_VARIANTS[args.bc]), overwrite=True,
                           tensorboard=False)
                report = json.loads((folder / "bc_report.json").read_text())
                rates.append(report["deterministic"]["success_rate"])
                frames.append(json.loads((folder / "bc_meta.json").read_text())["dataset"]["frames"])
            rows[f"BC, {n} demonstrations"] = (rates, frames, "–", "–", "–")
            print(task, n, np.mean(rates), flush=True)
        per_round = [[] for _ in range(args.rounds + 1)]
        for seed in range(args.seeds):
            init = args.out / task / "20_expert" / f"bc_seed_{seed}"
            for r in run_dagger(init, args.out / task / f"dagger_seed_{seed}", args.rounds, EPISODES_PER_ROUND,
                                seed=seed):
                per_round[r.round].append(r)
            print(task, "dagger seed", seed, [round(r.success_rate, 3) for r in per_round[-1][-1:]], flush=True)

        def taken_over(r: int) -> str:
            """The share of round r's corrected episodes in which the stand-in took over at least once."""
            shares = []
            for seed in range(args.seeds):
                a = load_arrays(open_dataset(args.out / task / f"dagger_seed_{seed}" / f"round_{r}" / "corrections"))
                took = np.asarray(a["is_intervention"], bool).reshape(-1)
                episodes = np.asarray(a["episode_index"]).reshape(-1)
                shares.append(np.mean([took[episodes == e].any() for e in np.unique(episodes)]))
            return f"{np.mean(shares):.0%}"

        def probed(rs) -> str:
            p = [x.probe_takeover_rate for x in rs]
            return f"{np.mean(p):.1%} ({min(p):.1%}–{max(p):.1%})"

        rows["BC, 20 demonstrations"] = (*rows["BC, 20 demonstrations"][:3], "–", probed(per_round[0]))
        for r in range(1, args.rounds + 1):
            rs = per_round[r]
            rows[f"DAgger, round {r}"] = ([x.success_rate for x in rs], [x.labelled_frames for x in rs],
                                          f"{np.mean([x.takeover_rate for x in rs]):.1%}", taken_over(r), probed(rs))
        curves[task] = {"session": [float(np.mean([x.takeover_rate for x in per_round[r]])) for r in range(1, args.rounds + 1)],
                        "probe": [float(np.mean([x.probe_takeover_rate for x in per_round[r]])) for r in range(args.rounds + 1)]}
        lines += [f"**{task}** (random variant)", "",
                  "| method | success | labelled frames | takeover rate | episodes taken over | probed takeover rate |",
                  "|---|---:|---:|---:|---:|---:|"]
        for name, (rates, frames, takeover, episodes, probe) in rows.items():
            i = iqm_interval(rates)
            lines.append(f"| {name} | {fmt_interval(i['iqm'], i['ci95'])} | {np.mean(frames):,.0f} | {takeover} | "
                         f"{episodes} | {probe} |")
        lines.append("")
    _plot(curves, plot)
    lines.append(f"![takeover rate per round]({doc_link(plot, DOC)})")
    write_section(f"corrections{suffix}", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


def _plot(curves: dict[str, dict[str, list[float]]], path: Path) -> None:
    """Each task's takeover rate against the policy watched (round r's: the BC retrained after round r):
    in the next round's corrected episodes, and on the fixed probe episodes."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.6, 3.4))
    for (task, rates), colour in zip(curves.items(), ("tab:blue", "tab:orange")):
        ax.plot(range(len(rates["session"])), [100 * r for r in rates["session"]], marker="o", color=colour,
                label=f"{task}: the next round's corrections")
        ax.plot(range(len(rates["probe"])), [100 * r for r in rates["probe"]], marker="s", ls="--", color=colour,
                label=f"{task}: probed, fixed held-out episodes")
    ax.set_xticks(range(max(len(r["probe"]) for r in curves.values())))
    ax.set_xlabel("policy watched (BC after round r; 0: from the demonstrations)")
    ax.set_ylabel("takeover rate (% of steps)")
    ax.set_title("The stand-in operator's takeovers")
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
