"""LeRobot's own imitation policies beside BC and BC→PPO, from the same 20 demonstrations.

    python benchmarks/lerobot_baselines.py --tasks reach-valve push-valve --seeds 5

Each task is one ``cli.py compare`` folder (``runs/lerobot/<task>``) running BC, BC→PPO and
LeRobot's Diffusion policy (``lerobot-train`` with bc2rl.lerobot_env.train.CPU_SETTINGS) — and ACT
with ``--methods bc bc_ppo lerobot_diffusion lerobot_act`` — on the random variant, with the settings
of docs/results/demo-quality.md's demonstration-quality compare (``runs/quality/<task>/20_expert``). That
compare's dataset and its BC and BC→PPO runs are copied when they exist (a compare is
deterministic per seed, so rerunning them gives the same runs); rerun the same command and
finished runs are kept. Every method's policy time per step is then measured on the same 20
held-out episodes of seed 0's policy. The table goes into docs/results/lerobot-policies.md between this script's
markers.
"""

from __future__ import annotations

import argparse
import shlex
from pathlib import Path

from report import (REPO, add_backend_options, copy_finished_runs, heldout_iqm, machine, rerun_command, run_compare,
                    write_section)

DOC = REPO / "docs" / "results" / "lerobot-policies.md"
#: task → (PPO env steps, the compare whose BC and BC→PPO runs are reused).
TASK_SETTINGS = {"reach-valve": (80_000, "runs/quality/reach-valve/20_expert"),
                 "push-valve": (20_000, "runs/quality/push-valve/20_expert")}
REUSED = ("bc", "bc_ppo")
TIMING_EPISODES = 20


def compare_args(task: str, args) -> list[str]:
    return ["compare", "--task", task, "--variant", "random", "--seeds", str(args.seeds),
            "--timesteps", str(TASK_SETTINGS[task][0]), "--methods", ",".join(args.methods), "--demos", "20",
            "--eval-freq", "2000", "--eval-episodes", "50", "--out", str(args.out / task)]


def reuse_runs(task: str, args) -> str | None:
    """Copy the dataset and the finished BC and BC→PPO runs of the quality compare (once); its folder, or None."""
    source = REPO / TASK_SETTINGS[task][1]
    if not (source / "results.json").exists():
        return None
    copy_finished_runs(source, args.out / task, args.seeds, REUSED)
    return str(source.relative_to(REPO))


def policy_ms(task: str, method: str, args) -> float:
    """Seed 0's ``method`` policy: mean time of one action on the first held-out episodes, ms, on one
    torch thread (as a compare job acts: more threads than free cores slow torch down many times)."""
    import torch

    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    torch.set_num_threads(1)

    run = args.out / task / "seed_0" / method
    loaded = load_model(run / "train" if (run / "train").exists() else run, task)  # a LeRobot run's policy is in train/
    mode = loaded.modes[0]
    metrics = evaluate(loaded.policy, task, loaded.env_kwargs, TIMING_EPISODES, modes=(mode,), wrap=loaded.wrap)
    return metrics[mode]["policy_ms_per_step"]


def main() -> None:
    from bc2rl.experiments.compare import LABELS, fmt_interval
    from bc2rl.lerobot_env.train import CPU_SETTINGS, train_command

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=list(TASK_SETTINGS), choices=list(TASK_SETTINGS))
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--methods", nargs="+", default=["bc", "bc_ppo", "lerobot_diffusion"])
    ap.add_argument("--out", type=Path, default=Path("runs/lerobot"))
    add_backend_options(ap)
    args = ap.parse_args()
    command = rerun_command("lerobot_baselines.py", args)
    lines = [f"Command: `{command}`. Machine: {machine()}.", "",
             f"{args.seeds} seeds per method, 20 expert demonstrations per task (the same dataset for every method), "
             "the random variant. Held-out success: IQM over seeds with its stratified-bootstrap 95 % interval, "
             "200 episodes per seed from seed 1,000,000. Training time: wall time of one seed's training on this "
             "machine (BC→PPO: its PPO run; its BC is BC's row), with the other seed jobs running beside it. "
             f"Policy time per step: mean time of one action of seed 0's policy over {TIMING_EPISODES} held-out "
             "episodes, on one torch thread (LeRobot policies act in chunks: most steps pop a queued action, one in "
             "`n_action_steps` runs the network).", "",
             "| task | method | held-out success, IQM [95 % CI] | held-out, all episodes [95 % CI] "
             "| training time, s | policy time per step, ms |", "|---|---|---:|---:|---:|---:|"]
    commands = []
    for task in args.tasks:
        reused = reuse_runs(task, args)
        cmd = compare_args(task, args)
        res = run_compare(cmd, args)
        for method in args.methods:
            e = res["methods"][method]
            h = e["heldout"]
            lines.append(f"| {task} | {LABELS[method]} | {heldout_iqm(res, method, h['mode'])} "
                         f"| {fmt_interval(h['pooled']['rate'], h['pooled']['ci95'])} ({h['pooled']['episodes']:,}) "
                         f"| {e['wall_time']['mean']:,.0f} | {policy_ms(task, method, args):.2f} |")
        commands.append(f"- {task}: `python cli.py {shlex.join(cmd)}`"
                        + (f" (BC and BC→PPO runs and the dataset copied from `{reused}`)" if reused else ""))
    lerobot = [m.removeprefix("lerobot_") for m in args.methods if m.startswith("lerobot_")]
    settings = [f"- {p}: `lerobot-train {shlex.join(train_command('DATASET', 'OUT', p, settings=None))}` "
                f"(bc2rl.lerobot_env.train.CPU_SETTINGS: {CPU_SETTINGS[p]}; every other setting LeRobot 0.4.4's default)"
                for p in lerobot]
    lines += ["", "Each task's command:", "", *commands, "", "LeRobot settings (one seed's training):", "", *settings, ""]
    write_section("lerobot", "\n".join(lines), doc=DOC)
    print("wrote", DOC)


if __name__ == "__main__":
    main()
