"""Which warm-start stabilisers help: BC→PPO with each setting, on a compare folder's BC runs.

    python benchmarks/stabiliser_sweep.py runs/compare_reach_random runs/compare_push_random \
        [--seeds 0 1] [--timesteps 20000]

For each compare folder (its dataset and its per-seed BC policies are reused) and seed, fine-tunes
the BC policy with each stabiliser setting below on the same budget, hyper-parameters and
evaluation episodes, in parallel processes, and writes a table into docs/results/warm-start.md.
"""

from __future__ import annotations

import argparse
import json
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from report import machine, write_section

SETTINGS = {
    "weights only": {"critic_warmup_steps": 0, "actor_lr_ramp_steps": 0, "bc_reg_weight": 0.0, "bc_reg_steps": 0},
    "warm-up 2k": {"critic_warmup_steps": 2000, "actor_lr_ramp_steps": 0, "bc_reg_weight": 0.0, "bc_reg_steps": 0},
    "warm-up 2k + ramp 4k": {"critic_warmup_steps": 2000, "actor_lr_ramp_steps": 4000, "bc_reg_weight": 0.0,
                             "bc_reg_steps": 0},
    "warm-up 2k + ramp 4k + BC 0.1/10k": {"critic_warmup_steps": 2000, "actor_lr_ramp_steps": 4000,
                                          "bc_reg_weight": 0.1, "bc_reg_steps": 10000},
    "warm-up 2k + ramp 4k + BC 1.0/20k": {"critic_warmup_steps": 2000, "actor_lr_ramp_steps": 4000,
                                          "bc_reg_weight": 1.0, "bc_reg_steps": 20000},
    "warm-up 2k + ramp 4k + BC 1.0 constant": {"critic_warmup_steps": 2000, "actor_lr_ramp_steps": 4000,
                                               "bc_reg_weight": 1.0, "bc_reg_steps": 0},
    "warm-up 2k + ramp 4k + BC 0.1 constant": {"critic_warmup_steps": 2000, "actor_lr_ramp_steps": 4000,
                                               "bc_reg_weight": 0.1, "bc_reg_steps": 0},
}
DOC = Path(__file__).resolve().parent.parent / "docs" / "results" / "warm-start.md"


def one(folder: str, seed: int, name: str, timesteps: int) -> dict:
    import torch

    from bc2rl.envs import get_task
    from bc2rl.experiments.compare import CompareConfig, ppo_run_config, steps_to
    from bc2rl.rl.training import run_training

    torch.set_num_threads(1)
    # compares from before per-seed draws did not record theirs: every seed shared one set
    cfg = CompareConfig(**{"demo_draw": "fixed", **json.loads((Path(folder) / "compare.json").read_text())})
    out = Path(folder) / "sweep" / f"seed_{seed}" / name.replace(" ", "_").replace("/", "-")
    done = out / "done.json"
    if done.exists():
        return json.loads(done.read_text())
    run = ppo_run_config(cfg, seed, get_task(cfg.task).env_kwargs(cfg.variant), str(Path(folder) / f"seed_{seed}" / "bc"),
                         SETTINGS[name], timesteps)
    curve = run_training(run, out, overwrite=True, progress_bar=False)["curve"]
    result = {"folder": folder, "task": cfg.task, "variant": cfg.variant, "seed": seed, "setting": name,
              "start": curve[0]["success_rate"], "steps_to_95": steps_to(curve, 0.95),
              "lowest": min(r["success_rate"] for r in curve), "final": curve[-1]["success_rate"],
              "mean": sum(r["success_rate"] for r in curve) / len(curve)}
    done.write_text(json.dumps(result))
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folders", nargs="+")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--timesteps", type=int, default=20000)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    jobs = [(f, s, n) for f in args.folders for s in args.seeds for n in SETTINGS]
    with ProcessPoolExecutor(args.workers, mp_context=get_context("spawn")) as pool:
        results = list(pool.map(one, *zip(*jobs), [args.timesteps] * len(jobs)))
    # what one evaluation episode moves a task's mean by: evaluations at step 0 and every eval_freq
    configs = [json.loads((Path(f) / "compare.json").read_text()) for f in args.folders]
    one_episode = max(1 / (len(args.seeds) * (args.timesteps // c["eval_freq"] + 1) * c["eval_episodes"])
                      for c in configs)
    lines = ["## Stabiliser sweep (`benchmarks/stabiliser_sweep.py`)", "",
             f"Command: `python benchmarks/stabiliser_sweep.py {' '.join(args.folders)} --seeds "
             f"{' '.join(map(str, args.seeds))} --timesteps {args.timesteps}`. Machine: {machine()}.",
             "BC→PPO from each compare folder's BC policies (one per seed), with the compare's hyper-parameters and",
             "evaluation episodes. Per seed: steps to 95 % success, and the lowest and final success; *mean* is the",
             "success rate averaged over every evaluation of every seed (the area under the curve). One evaluation",
             f"episode moves a task's mean by {one_episode * 100:.2f} points: gaps under a point are within what "
             f"{len(args.seeds)} seed{'s' if len(args.seeds) > 1 else ''} of {configs[0]['eval_episodes']}-episode",
             "evaluations can separate.", "",
             "| task | setting | start | steps to 95 % (per seed) | lowest (per seed) | final (per seed) | mean |",
             "|---|---|---:|---|---|---|---:|"]
    by_setting: dict[str, list[float]] = {}
    for folder in args.folders:
        for name in SETTINGS:
            rs = [r for r in results if r["folder"] == folder and r["setting"] == name]
            steps = ", ".join("not reached" if r["steps_to_95"] is None else f"{r['steps_to_95']:,.0f}" for r in rs)
            mean = sum(r["mean"] for r in rs) / len(rs)
            by_setting.setdefault(name, []).append(mean)
            start = sum(r["start"] for r in rs) / len(rs)
            lowest = ", ".join(f"{r['lowest']:.0%}" for r in rs)
            final = ", ".join(f"{r['final']:.0%}" for r in rs)
            lines.append(f"| {rs[0]['task']} ({rs[0]['variant']}) | {name} | {start:.0%} | {steps} | {lowest} "
                         f"| {final} | {mean:.1%} |")
            print(lines[-1])
    lines += ["", "| setting | mean over the tasks |", "|---|---:|"]
    for name, means in sorted(by_setting.items(), key=lambda kv: -sum(kv[1])):
        lines.append(f"| {name} | {sum(means) / len(means):.1%} |")
        print(lines[-1])
    print("wrote", write_section("stabiliser_sweep", "\n".join(lines), doc=DOC, header="# Results\n"))


if __name__ == "__main__":
    main()
