"""What the policy must observe: BC (and, on reach-valve, BC→PPO and PPO from scratch) with and
without the valve's pose (``observe_valve``) and the joint targets' lag (``observe_targets``).

    python benchmarks/observation.py [--seeds 5] [--timesteps 80000]

Each row is a ``cli.py compare`` folder under ``runs/observation/<task>/`` (resumable): BC alone on
push-valve; BC, BC→PPO and PPO from scratch on reach-valve. Held-out success, greedy and
stochastic, IQM over seeds with 95 % intervals, goes into docs/results/observation.md between this script's
markers, with how the greedy reach policies fail.
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from report import REPO, add_backend_options, heldout_iqm, machine, run_compare, steps, write_section

DOC = REPO / "docs" / "results" / "observation.md"
SETTINGS: dict[str, dict[str, dict]] = {
    "reach-valve": {"valve pose + target lag (the random variant's)": {}, "valve pose, no target lag": {"observe_targets": False},
                    "neither": {"observe_valve": False, "observe_targets": False}},
    "push-valve": {"valve pose + target lag (the random variant's)": {}, "valve pose, no target lag": {"observe_targets": False},
                   "neither": {"observe_valve": False, "observe_targets": False}},
}
#: Tasks whose rows also fine-tune BC and train PPO from scratch (the expensive rows).
RL_TASKS = ("reach-valve",)
RL_METHODS = (("BC", "bc"), ("BC→PPO", "bc_ppo"), ("PPO from scratch", "ppo"))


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
    ap.add_argument("--timesteps", type=int, default=80_000)
    add_backend_options(ap)
    args = ap.parse_args()
    lines = [f"Command: `python benchmarks/observation.py --tasks {' '.join(args.tasks)} --seeds {args.seeds} "
             f"--timesteps {args.timesteps}`. Machine: {machine()}.", "",
             f"Random variants, {args.seeds} seeds; BC from 20 expert demonstrations recorded with each observation "
             f"(to early stopping); on reach-valve also BC→PPO (the default warm start) and PPO from scratch, "
             f"{args.timesteps:,} env steps each, curves on 50 greedy episodes every 2,000 steps; held-out success on "
             "200 episodes per seed and mode, IQM over seeds [95 % interval].", "",
             "| task | observation | BC greedy | BC stochastic | BC→PPO greedy | BC→PPO stochastic | BC→PPO steps to 90 % "
             "| PPO from scratch greedy | PPO from scratch stochastic | PPO from scratch steps to 90 % |",
             "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    commands, failures = [], []
    for task in args.tasks:
        for name, options in SETTINGS[task].items():
            cmd = ["compare", "--task", task, "--variant", "random", "--seeds", str(args.seeds)]
            if options:
                cmd += ["--env-kwargs", json.dumps(options)]
            rl = task in RL_TASKS
            if rl:
                cmd += ["--methods", "bc,bc_ppo,ppo", "--timesteps", str(args.timesteps), "--eval-freq", "2000",
                        "--eval-episodes", "50", "--out", str(Path("runs/observation") / task / f"{slug(name)}_ppo")]
            else:
                cmd += ["--methods", "bc", "--out", str(Path("runs/observation") / task / slug(name))]
            res = run_compare(cmd, args)
            commands.append(f"- {task}, {name}: `python cli.py {shlex.join(cmd)}`")
            cells = [heldout_iqm(res, "bc", "deterministic"), heldout_iqm(res, "bc", "stochastic")]
            for method in ("bc_ppo", "ppo"):
                cells += ([heldout_iqm(res, method, "deterministic"), heldout_iqm(res, method, "stochastic"),
                           steps(res["methods"][method]["steps_to_90"])] if rl else ["–"] * 3)
            lines.append(f"| {task} | {name} | {' | '.join(cells)} |")
            if rl:
                for label, method in RL_METHODS:
                    k = greedy_failures(Path(cmd[-1]), method, args.seeds)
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
