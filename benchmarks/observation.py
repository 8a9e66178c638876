"""What the policy must observe: BC (and, on reach-valve, PPO from scratch) with and without the
valve's pose (``observe_valve``) and the joint targets' lag (``observe_targets``).

    python benchmarks/observation.py [--seeds 5] [--timesteps 50000]

Each row is a ``cli.py compare`` folder under ``runs/observation/<task>/`` (resumable); PPO from
scratch with the random variant's own observation shares ``runs/quality/<task>/scratch`` with
``benchmarks/demo_quality.py``. Held-out success, greedy and stochastic, IQM over seeds with
95 % intervals, goes into docs/RESULTS.md between this script's markers.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from report import machine, write_section

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "RESULTS.md"
SETTINGS: dict[str, dict[str, dict]] = {
    "reach-valve": {"valve pose (the random variant's)": {}, "no valve pose": {"observe_valve": False},
                    "valve pose + target lag": {"observe_targets": True}},
    "push-valve": {"valve pose + target lag (the random variant's)": {}, "valve pose, no target lag": {"observe_targets": False},
                   "neither": {"observe_valve": False, "observe_targets": False}},
}
#: Observations PPO from scratch is also trained with (the expensive rows).
PPO_ROWS = {"reach-valve": ("valve pose (the random variant's)", "no valve pose")}


def slug(name: str) -> str:
    return "".join(c if c.isalnum() else "_" for c in name.split(" (")[0]).strip("_")


def run(cmd: list[str]) -> dict:
    subprocess.run([sys.executable, str(REPO / "cli.py"), *cmd], check=True, cwd=REPO)
    return json.loads((Path(cmd[cmd.index("--out") + 1]) / "results.json").read_text())


def iqm(results: dict, method: str, mode: str) -> str:
    from bc2rl.experiments.stats import iqm_interval

    rates = [seed[method]["final"][mode]["success_rate"] for seed in results["curves"].values()]
    i = iqm_interval(rates)
    return f"{i['iqm']:.1%} [{i['ci95'][0]:.1%}, {i['ci95'][1]:.1%}]"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=list(SETTINGS))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=50_000)
    args = ap.parse_args()
    lines = [f"Command: `python benchmarks/observation.py --tasks {' '.join(args.tasks)} --seeds {args.seeds} "
             f"--timesteps {args.timesteps}`. Machine: {machine()}.", "",
             f"Random variants, {args.seeds} seeds; BC from 20 expert demonstrations recorded with each observation "
             f"(to early stopping); PPO from scratch {args.timesteps:,} env steps; held-out success on 200 episodes per "
             "seed and mode, IQM over seeds [95 % interval].", "",
             "| task | observation | BC greedy | BC stochastic | PPO from scratch greedy | PPO from scratch stochastic |",
             "|---|---|---:|---:|---:|---:|"]
    commands = []
    for task in args.tasks:
        for name, options in SETTINGS[task].items():
            base = ["compare", "--task", task, "--variant", "random", "--seeds", str(args.seeds)]
            if options:
                base += ["--env-kwargs", json.dumps(options)]
            bc_cmd = base + ["--methods", "bc", "--out", str(Path("runs/observation") / task / slug(name))]
            bc = run(bc_cmd)
            commands.append(f"- {task}, {name}, BC: `python cli.py {' '.join(bc_cmd)}`")
            ppo_cells = ["–", "–"]
            if name in PPO_ROWS.get(task, ()):
                folder = Path("runs/quality") / task / "scratch" if not options else Path("runs/observation") / task / f"{slug(name)}_ppo"
                ppo_cmd = base + ["--methods", "ppo", "--timesteps", str(args.timesteps), "--eval-freq", "2000",
                                  "--eval-episodes", "50", "--out", str(folder)]
                ppo = run(ppo_cmd)
                ppo_cells = [iqm(ppo, "ppo", "deterministic"), iqm(ppo, "ppo", "stochastic")]
                commands.append(f"- {task}, {name}, PPO from scratch: `python cli.py {' '.join(ppo_cmd)}`")
            lines.append(f"| {task} | {name} | {iqm(bc, 'bc', 'deterministic')} | {iqm(bc, 'bc', 'stochastic')} "
                         f"| {' | '.join(ppo_cells)} |")
    lines += ["", "Commands:", "", *commands, ""]
    write_section("observation", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
