"""The push-valve reward, literal (thesis) vs corrected: what PPO does with each.

    python benchmarks/push_reward.py [--timesteps 30000] [--seed 0]

Records 20 expert demonstrations of push-valve (random variant), trains BC on them, then runs
BC→PPO (weights only) and PPO from scratch with ``push_min_improvement`` 0 (the thesis's
+1 + 10·improvement on every new best, taken literally) and 0.05 (the default), in parallel
processes. Reports, per run, the stochastic success on the fixed evaluation episodes and SB3's
training-episode success and return at the start and the end. Writes a table into docs/results/warm-start.md.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor
from multiprocessing import get_context
from pathlib import Path

from report import machine, write_section

DOC = Path(__file__).resolve().parent.parent / "docs" / "results" / "warm-start.md"


def one(tmp: str, min_improvement: float, method: str, timesteps: int, seed: int) -> dict:
    import torch

    from bc2rl.bc.trainer import BCConfig, run_bc
    from bc2rl.envs import get_task
    from bc2rl.experiments.demos import record_demos
    from bc2rl.rl.training import NO_STABILISERS, RunConfig, run_training

    torch.set_num_threads(1)
    kwargs = {**get_task("push-valve").env_kwargs("random"), "push_min_improvement": min_improvement}
    root = Path(tmp) / f"m{min_improvement}"
    init = None
    if method == "bc_ppo":
        dataset = record_demos("push-valve", kwargs, root / "dataset", 20, seed=seed)
        run_bc(dataset, "push-valve", root / "bc", BCConfig(seed=seed, eval_episodes=0), tensorboard=False)
        init = str(root / "bc")
    cfg = RunConfig(task="push-valve", timesteps=timesteps, env_kwargs=kwargs, stabilisers=dict(NO_STABILISERS),
                    init=init, n_envs=1, seed=seed, checkpoint_freq=10 ** 9)
    curve = run_training(cfg, root / method, progress_bar=False)["curve"]
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(next((root / method / "tensorboard").rglob("events.out.tfevents.*"))))
    events.Reload()
    ret = [e.value for e in events.Scalars("rollout/ep_rew_mean")]
    return {"min_improvement": min_improvement, "method": method, "start": curve[0]["success_rate"],
            "lowest": min(r["success_rate"] for r in curve), "final": curve[-1]["success_rate"],
            "rollout_first": curve[1]["rollout_success_rate"], "rollout_final": curve[-1]["rollout_success_rate"],
            "return_first": ret[0], "return_final": ret[-1]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--timesteps", type=int, default=30000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="push_reward_")
    try:
        jobs = [(m, meth) for m in (0.0, 0.05) for meth in ("bc_ppo", "ppo")]
        with ProcessPoolExecutor(2, mp_context=get_context("spawn")) as pool:
            results = list(pool.map(one, [tmp] * 4, *zip(*jobs), [args.timesteps] * 4, [args.seed] * 4))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    label = {"bc_ppo": "BC→PPO (weights only)", "ppo": "PPO from scratch"}
    lines = ["## The push-valve reward (`benchmarks/push_reward.py`)", "",
             f"Command: `python benchmarks/push_reward.py --timesteps {args.timesteps} --seed {args.seed}`. "
             f"Machine: {machine()}.",
             "Push-valve, random variant, seed as given, one env, the `default` preset. *Evaluation*: stochastic success on",
             "the 30 fixed evaluation episodes; *training*: SB3's success and mean return over the last 100 training episodes,",
             "at the first evaluation after step 0 and at the end.", "",
             "| `push_min_improvement` | method | evaluation: start → lowest → final | training success: first → final "
             "| training return: first → final |",
             "|---:|---|---|---|---|"]
    for r in results:
        lines.append(f"| {r['min_improvement']:g} | {label[r['method']]} | {r['start']:.0%} → {r['lowest']:.0%} → "
                     f"{r['final']:.0%} | {r['rollout_first']:.0%} → {r['rollout_final']:.0%} "
                     f"| {r['return_first']:.1f} → {r['return_final']:.1f} |")
        print(lines[-1])
    print("wrote", write_section("push_reward", "\n".join(lines), doc=DOC, header="# Results\n"))


if __name__ == "__main__":
    main()
