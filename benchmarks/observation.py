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
import shlex
from pathlib import Path

from report import REPO, add_backend_options, heldout_iqm, machine, run_compare, write_section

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


#: Failure kinds of :func:`greedy_failures`, in the order the table gives them.
FAILURE_KINDS = ("cycle", "held by the valve", "left the work area", "other time-out")


def greedy_failures(folder: Path, method: str, seeds: int, episodes: int = 200) -> dict[str, int]:
    """How the greedy policies of a compare's runs fail on the held-out episodes: a *cycle* (the
    last commanded joint targets repeat ones from up to 12 steps before: the policy goes round
    the same few keys), *held by the valve* (a joint's target runs more than 1.5 increments ahead
    of the joint: the arm presses on something), leaving the work area, or another time-out."""
    import numpy as np

    from bc2rl.policy.evaluation import HELDOUT_SEED_BASE
    from bc2rl.rl.models import load_model

    kinds = dict.fromkeys(("episodes", *FAILURE_KINDS), 0)
    for seed in range(seeds):
        path = folder / f"seed_{seed}" / method
        loaded = load_model(path / "ppo.zip" if method != "bc" else path)
        policy, env = loaded.policy, loaded.make_env()
        u = env.unwrapped
        for ep in range(HELDOUT_SEED_BASE, HELDOUT_SEED_BASE + episodes):
            obs, info = env.reset(seed=ep)
            targets, done = [], False
            while not done:
                a, _ = policy.predict(obs, deterministic=True)
                obs, _, term, trunc, info = env.step(a)
                targets.append(u.robot.targets[u.active_idx].copy())
                done = term or trunc
            kinds["episodes"] += 1
            if info["is_success"]:
                continue
            lag = np.abs(u.robot.targets - u.robot.joint_positions())[u.active_idx]
            if info.get("out_of_work_area"):
                kinds["left the work area"] += 1
            elif any(np.allclose(targets[-1], t) for t in targets[-13:-2]):
                kinds["cycle"] += 1
            elif lag.max() > 1.5 * u.delta:
                kinds["held by the valve"] += 1
            else:
                kinds["other time-out"] += 1
        env.close()
    return kinds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=list(SETTINGS))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=50_000)
    add_backend_options(ap)
    args = ap.parse_args()
    lines = [f"Command: `python benchmarks/observation.py --tasks {' '.join(args.tasks)} --seeds {args.seeds} "
             f"--timesteps {args.timesteps}`. Machine: {machine()}.", "",
             f"Random variants, {args.seeds} seeds; BC from 20 expert demonstrations recorded with each observation "
             f"(to early stopping); PPO from scratch {args.timesteps:,} env steps; held-out success on 200 episodes per "
             "seed and mode, IQM over seeds [95 % interval].", "",
             "| task | observation | BC greedy | BC stochastic | PPO from scratch greedy | PPO from scratch stochastic |",
             "|---|---|---:|---:|---:|---:|"]
    commands, failures = [], []
    for task in args.tasks:
        for name, options in SETTINGS[task].items():
            base = ["compare", "--task", task, "--variant", "random", "--seeds", str(args.seeds)]
            if options:
                base += ["--env-kwargs", json.dumps(options)]
            bc_cmd = base + ["--methods", "bc", "--out", str(Path("runs/observation") / task / slug(name))]
            bc = run_compare(bc_cmd, args)
            commands.append(f"- {task}, {name}, BC: `python cli.py {shlex.join(bc_cmd)}`")
            ppo_cells = ["–", "–"]
            if name in PPO_ROWS.get(task, ()):
                folder = Path("runs/quality") / task / "scratch" if not options else Path("runs/observation") / task / f"{slug(name)}_ppo"
                ppo_cmd = base + ["--methods", "ppo", "--timesteps", str(args.timesteps), "--eval-freq", "2000",
                                  "--eval-episodes", "50", "--out", str(folder)]
                ppo = run_compare(ppo_cmd, args)
                ppo_cells = [heldout_iqm(ppo, "ppo", "deterministic"), heldout_iqm(ppo, "ppo", "stochastic")]
                commands.append(f"- {task}, {name}, PPO from scratch: `python cli.py {shlex.join(ppo_cmd)}`")
            lines.append(f"| {task} | {name} | {heldout_iqm(bc, 'bc', 'deterministic')} | {heldout_iqm(bc, 'bc', 'stochastic')} "
                         f"| {' | '.join(ppo_cells)} |")
            if task == "reach-valve":
                runs = [("BC", Path(bc_cmd[-1]), "bc")]
                if name in PPO_ROWS.get(task, ()):
                    runs.append(("PPO from scratch", folder, "ppo"))
                for label, where, method in runs:
                    k = greedy_failures(where, method, args.seeds)
                    failed = sum(k[kind] for kind in FAILURE_KINDS)
                    failures.append(f"| {task} | {name} | {label} | {failed} of {k['episodes']:,} | "
                                    + " | ".join(str(k[kind]) for kind in FAILURE_KINDS) + " |")
    if failures:
        lines += ["", "How the greedy policies above fail on reach-valve's held-out episodes (all seeds' runs, 200 "
                  "episodes each; *cycle*: the last commanded joint position repeats one of the 12 before it; *held "
                  "by the valve*: a joint's target runs more than 1.5 increments ahead of the joint):",
                  "", "| task | observation | policy | failures | " + " | ".join(FAILURE_KINDS) + " |",
                  "|---|---|---|---:|" + "---:|" * len(FAILURE_KINDS), *failures]
    lines += ["", "Commands:", "", *commands, ""]
    write_section("observation", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
