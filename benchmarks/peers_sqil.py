"""Peer: the imitation library's SQIL on reach-turn-valve with the sparse reward, from 20 and from 5
expert demonstrations (or human-like ones: ``--expert-style human``). Needs imitation: run it with
.venv-peers/bin/python after `make peers`.

    .venv-peers/bin/python benchmarks/peers_sqil.py [--task reach-turn-valve] [--demos 20 5] [--expert-style precise]
        [--seeds 5] [--steps 100000]

SQIL (Reddy et al. 2019, imitation's ``SQIL``): SB3's DQN whose replay buffer draws half of every
batch from the demonstrations with reward 1 and half from its own transitions with reward 0; the
env's reward is never seen. The demonstrations are recorded as ``cli.py compare`` records them (the
random variant, by the expert or by its human-like operator as ``--expert-style`` says; the first 5
of the 20 are the 5) and replayed into transitions of the trained env
(:func:`peers.demo_trajectories`); that env is the random variant with ``reward_mode: sparse``.
The Q-network has bc2rl's hidden layers (2 × 400 tanh); the rest is SB3's DQN defaults, as
imitation's SQIL leaves them (learning rate 10⁻⁴, batch 32, a gradient update every 4 env steps,
target network every 10,000 steps, epsilon 1 → 0.05 over the first 10 %), the buffer as large as
the run. Curves: greedy success on the curve episodes (bc2rl's ``CurveCallback``, compare's 50
episodes every 2,000 steps); final: greedy on the held-out episodes (bc2rl's ``evaluate``, 200
per seed). Resumable: a finished run under ``runs/peers_sqil`` is kept. The table goes into
docs/results/few-demos.md between this script's markers (``peers_sqil``, or ``peers_sqil human`` for the
human-like demonstrations), the raw numbers into ``<out>/results.json`` (``results_human.json``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np
from bc2rl.envs.experts import EXPERT_STYLES

from peers import demo_trajectories, expert_frames, require_imitation
from report import REPO, machine, rerun_command, write_section

DOC = REPO / "docs" / "results" / "few-demos.md"
SPARSE = {"reward_mode": "sparse"}


def sqil_buffer_class():
    """imitation's ``SQILReplayBuffer`` with its ``sample`` mended for SB3 2.x: SB3's samples gained an
    optional field (``discounts``, n-step returns) that a plain buffer leaves None, and imitation's
    ``sample`` concatenates every field, so it fails on the first update. This one draws the same
    halves and concatenates only the fields that are there."""
    import torch as th
    from imitation.algorithms import sqil
    from imitation.util import util
    from stable_baselines3.common.buffers import ReplayBuffer
    from stable_baselines3.common.type_aliases import ReplayBufferSamples

    class SQILBuffer(sqil.SQILReplayBuffer):
        def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
            new_size, expert_size = util.split_in_half(batch_size)
            new = ReplayBuffer.sample(self, new_size, env)
            expert = self.expert_buffer.sample(expert_size, env)
            return ReplayBufferSamples(*(None if getattr(new, f) is None else th.cat((getattr(new, f), getattr(expert, f)))
                                         for f in new._fields))

    return SQILBuffer


def run_seed(task: str, env_kwargs: dict, dataset: Path, folder: Path, seed: int, steps: int, eval_freq: int,
             eval_episodes: int, heldout_episodes: int) -> dict:
    """One SQIL run; its curve, held-out success, gradient updates and wall time."""
    import torch as th
    from stable_baselines3 import DQN
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import DummyVecEnv

    from bc2rl.envs import make_env
    from bc2rl.policy.evaluation import SeedCycle, curve_seeds, evaluate
    from bc2rl.policy.network import ACTIVATIONS, architecture
    from bc2rl.rl.training import CurveCallback

    SQILBuffer = sqil_buffer_class()
    start = time.perf_counter()
    folder.mkdir(parents=True, exist_ok=True)
    demos = demo_trajectories(dataset, task, env_kwargs)
    arch = architecture()
    th.manual_seed(seed)
    venv = DummyVecEnv([lambda: Monitor(make_env(task, **env_kwargs))])
    venv.seed(seed)
    # the curve's episodes in order, as bc2rl.rl.training's evaluation env plays them
    eval_env = DummyVecEnv([lambda: Monitor(SeedCycle(make_env(task, **env_kwargs), curve_seeds(eval_episodes)))])
    try:
        # the DQN imitation's SQIL builds (sqil.SQIL.__init__), with its buffer as SQILBuffer fixes it
        model = DQN("MlpPolicy", venv, replay_buffer_class=SQILBuffer, replay_buffer_kwargs={"demonstrations": demos},
                    seed=seed, buffer_size=steps, verbose=0,
                    policy_kwargs={"net_arch": list(arch["hidden"]), "activation_fn": ACTIVATIONS[arch["activation"]]})
        curve = CurveCallback(eval_env, folder / "curve.csv", eval_freq=eval_freq, n_eval_episodes=eval_episodes,
                              log_path=str(folder), deterministic=True, verbose=0)
        model.learn(total_timesteps=steps, callback=curve)
        trained = time.perf_counter() - start
        model.save(folder / "model")
        final = evaluate(model.policy, task, env_kwargs, heldout_episodes, modes=("deterministic",))["deterministic"]
    finally:
        venv.close()
        eval_env.close()
    return {"seed": seed, "demo_frames": expert_frames(demos), "env_steps": int(model.num_timesteps),
            "gradient_updates": int(model._n_updates), "curve": curve.rows, "final": final,
            "train_seconds": trained, "wall_time": time.perf_counter() - start}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="reach-turn-valve")
    ap.add_argument("--demos", type=int, nargs="+", default=[20, 5])
    ap.add_argument("--expert-style", default="precise", choices=EXPERT_STYLES,
                    help="who records the demonstrations: the expert, or its human-like operator (cli.py compare's)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=100_000)
    ap.add_argument("--eval-freq", type=int, default=None, help="env steps between curve evaluations (compare's: 2,000)")
    ap.add_argument("--eval-episodes", type=int, default=None, help="curve episodes per evaluation (compare's: 50)")
    ap.add_argument("--heldout-episodes", type=int, default=None, help="final held-out episodes per seed (200)")
    ap.add_argument("--out", type=Path, default=Path("runs/peers_sqil"))
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch threads (1: the networks are small, and a second thread on a busy core costs more than it gains)")
    args = ap.parse_args()
    require_imitation("benchmarks/peers_sqil.py")

    import torch

    torch.set_num_threads(args.torch_threads)

    from bc2rl.envs import get_task
    from bc2rl.experiments.compare import THRESHOLDS, CompareConfig, fmt_interval, steps_to
    from bc2rl.experiments.demos import record_demos
    from bc2rl.experiments.stats import iqm_interval
    from bc2rl.policy.evaluation import HELDOUT_EPISODES

    spec = get_task(args.task)  # an unknown task is refused before anything is written
    if args.seeds < 1 or args.steps < 1 or min(args.demos) < 1:
        ap.error("--seeds, --steps and --demos must be at least 1")
    defaults = CompareConfig(task=spec.name)
    args.eval_freq = args.eval_freq or defaults.eval_freq
    args.eval_episodes = args.eval_episodes or defaults.eval_episodes
    args.heldout_episodes = args.heldout_episodes or HELDOUT_EPISODES
    cmd = rerun_command("peers_sqil.py", args).replace("python ", ".venv-peers/bin/python ", 1)
    recorded = spec.env_kwargs("random")
    env_kwargs = {**recorded, **SPARSE}
    settings = {"steps": args.steps, "eval_freq": args.eval_freq, "eval_episodes": args.eval_episodes,
                "heldout_episodes": args.heldout_episodes}
    human = args.expert_style == "human"
    who = "human-like demonstrations (bc2rl's human-like operator over the expert)" if human else "expert demonstrations"
    results = {"command": cmd, "expert_style": args.expert_style, "machine": machine(), "task": spec.name,
               "env_kwargs": env_kwargs, "settings": settings, "runs": {}}
    lines = [f"Command: `{cmd}` (after `make peers`). Machine: {machine()}.", "",
             f"imitation 1.0.1's SQIL on {spec.name} (random variant, sparse reward) for {args.steps:,} env steps: SB3's "
             "DQN (bc2rl's 2 × 400 tanh hidden layers, SB3's other defaults) with half of every batch drawn from the "
             f"{who} at reward 1 and half from its own transitions at reward 0 (the env's reward "
             "unused; imitation counts a time-limit cut of its own episodes as terminal). Held-out: greedy, "
             f"{args.heldout_episodes} episodes per seed, IQM over {args.seeds} seeds with 95 % interval. Steps to a "
             f"level: first curve evaluation ({args.eval_episodes} greedy curve episodes every {args.eval_freq:,} steps) "
             "at or above it, mean over the seeds that reached it. Wall time: per run, curve and final evaluations "
             "included.", "",
             "| demonstrations | held-out success | steps to 90 % | steps to 95 % | best curve success "
             "| gradient updates | wall time per run |",
             "|---:|---:|---:|---:|---:|---:|---:|"]
    for n in args.demos:
        demos_dir = args.out / spec.name / f"{n}_{'human' if human else 'expert'}"
        dataset = record_demos(spec.name, recorded, demos_dir / "dataset", n, style=args.expert_style)
        runs = []
        for seed in range(args.seeds):
            folder = demos_dir / f"seed_{seed}"
            done = folder / "result.json"
            if done.exists() and json.loads(done.read_text())["settings"] == settings:
                run = json.loads(done.read_text())["run"]
            else:
                if folder.exists():
                    shutil.rmtree(folder)  # unfinished, or run with other settings
                run = run_seed(spec.name, env_kwargs, dataset, folder, seed, args.steps, args.eval_freq,
                               args.eval_episodes, args.heldout_episodes)
                done.write_text(json.dumps({"settings": settings, "run": run}, indent=1))
            print(spec.name, n, "seed", seed, f"{run['final']['success_rate']:.3f}", flush=True)
            runs.append(run)
        results["runs"][str(n)] = runs
        i = iqm_interval([r["final"]["success_rate"] for r in runs])
        reach = []
        for thr in THRESHOLDS:
            hit = [s for s in (steps_to(r["curve"], thr) for r in runs) if s is not None]
            reach.append("not reached" if not hit else
                         f"{np.mean(hit):,.0f}" + ("" if len(hit) == len(runs) else f" ({len(hit)}/{len(runs)} seeds)"))
        best = np.mean([max(row["success_rate"] for row in r["curve"]) for r in runs])
        lines.append(f"| {n}{' human-like' if human else ''} | {fmt_interval(i['iqm'], i['ci95'])} | {reach[0]} | "
                     f"{reach[1]} | {best:.1%} | "
                     f"{np.mean([r['gradient_updates'] for r in runs]):,.0f} | "
                     f"{np.mean([r['wall_time'] for r in runs]):,.0f} s |")
    args.out.mkdir(parents=True, exist_ok=True)
    raw = args.out / ("results_human.json" if human else "results.json")
    raw.write_text(json.dumps(results, indent=1))
    write_section("peers_sqil human" if human else "peers_sqil", "\n".join(lines), doc=DOC)
    print("wrote", DOC, "and", raw)


if __name__ == "__main__":
    main()
