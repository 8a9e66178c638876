"""Peer: the imitation library's DAgger against bc2rl's HG-DAgger, from the same 20 expert
demonstrations, 5 episodes a round. Needs imitation: run it with .venv-peers/bin/python after
`make peers`.

    .venv-peers/bin/python benchmarks/peers_dagger.py [--tasks reach-valve reach-turn-valve] [--seeds 5] [--rounds 4]

On each task's random variant and seeds 0 … S−1: imitation's BC (its own loss: the negative
log-likelihood of the expert's action, with an entropy bonus) trains bc2rl's policy network
(:func:`bc2rl.policy.network.build_policy`) on the 20 demonstrations ``benchmarks/corrections.py``
starts from (recorded as it records them); then each round imitation's ``DAggerTrainer`` rolls the
learner out for 5 episodes (the same episode starts as ``cli.py dagger``'s rounds) through its
``InteractiveTrajectoryCollector`` with beta 0 (the learner acts in every step), the scripted expert
labels every visited state, and BC goes on training on everything labelled so far. BC's epochs per
round are bc2rl's default budget for that many frames (:func:`bc2rl.bc.budget.epoch_budget`). After
every round the policy is evaluated greedily on the held-out episodes (bc2rl's ``evaluate``).
The table gives the IQM over seeds with its 95 % interval and the expert-labelled frames, beside
bc2rl's HG-DAgger from ``benchmarks/corrections.py``'s runs when they are there. Resumable: a
seed's finished run under ``runs/peers_dagger`` is kept (an unfinished one is run again: imitation's
own checkpoints do not load on torch >= 2.6, whose torch.load loads weights only). The table goes into
docs/results/corrections.md between this script's markers, the raw numbers into ``<out>/results.json``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from peers import ExpertPolicy, LastObservation, demo_trajectories, expert_frames, require_imitation
from report import REPO, bc_text, machine, rerun_command, write_section

DOC = REPO / "docs" / "results" / "corrections.md"
DEMOS = 20
EPISODES_PER_ROUND = 5  # as benchmarks/corrections.py


def run_seed(task: str, env_kwargs: dict, dataset: Path, folder: Path, seed: int, rounds: int,
             eval_episodes: int) -> list[dict]:
    """One seed of imitation's DAgger from the demonstrations at ``dataset``; a row per round (0: BC alone)."""
    import torch as th
    from imitation.algorithms import bc, dagger
    from imitation.data import rollout
    from imitation.util import logger as imit_logger
    from stable_baselines3.common.vec_env import DummyVecEnv

    from bc2rl.bc.budget import epoch_budget
    from bc2rl.bc.trainer import BCConfig
    from bc2rl.envs import make_env
    from bc2rl.experiments.dagger import CORRECTION_SEED_BASE
    from bc2rl.policy.evaluation import SeedCycle, evaluate
    from bc2rl.policy.network import build_policy

    th.manual_seed(seed)
    rng = np.random.default_rng(seed)
    demos = demo_trajectories(dataset, task, env_kwargs)
    bc_cfg = BCConfig(seed=seed)

    def round_seeds(r: int) -> list[int]:  # round r's episode starts, as bc2rl.experiments.dagger's
        first = CORRECTION_SEED_BASE + (r - 1) * EPISODES_PER_ROUND
        return list(range(first, first + EPISODES_PER_ROUND))

    cycle = SeedCycle(make_env(task, **env_kwargs), round_seeds(1))
    env = LastObservation(cycle)
    venv = DummyVecEnv([lambda: env])
    try:
        expert = ExpertPolicy(env)
        log = imit_logger.configure(str(folder / "log"), format_strs=["csv"])
        learner = bc.BC(observation_space=env.observation_space, action_space=env.action_space, rng=rng,
                        policy=build_policy(env.observation_space, env.action_space, bc_cfg.arch),
                        batch_size=bc_cfg.batch_size, custom_logger=log)
        trainer = dagger.SimpleDAggerTrainer(venv=venv, scratch_dir=folder / "scratch", expert_policy=expert, rng=rng,
                                             expert_trajs=demos, bc_trainer=learner, custom_logger=log,
                                             beta_schedule=lambda _: 0.0)
        labelled, steps, rows = expert_frames(demos), 0, []
        for r in range(rounds + 1):
            start = time.perf_counter()
            collected, disagreement = 0, 0.0
            if r > 0:
                cycle.seeds = round_seeds(r)
                cycle.restart()
                collector = trainer.create_trajectory_collector()
                trajs = rollout.generate_trajectories(
                    expert, collector, rollout.make_sample_until(min_episodes=EPISODES_PER_ROUND),
                    rng=collector.rng, deterministic_policy=True)
                obs = np.concatenate([t.obs[:-1] for t in trajs])
                acts = np.concatenate([t.acts for t in trajs])
                # how often the learner's greedy action is not the expert's label, before it learns them
                disagreement = float(np.mean(trainer.policy.predict(obs, deterministic=True)[0] != acts))
                collected = len(acts)
                labelled += collected
            epochs = epoch_budget(bc_cfg, labelled)
            trainer.extend_and_update({"n_epochs": epochs, "log_rollouts_venv": None, "progress_bar": False})
            steps += epochs * (labelled // bc_cfg.batch_size)  # imitation's loader drops the last partial batch
            m = evaluate(trainer.policy, task, env_kwargs, eval_episodes, modes=("deterministic",))["deterministic"]
            rows.append({"round": r, "episodes": EPISODES_PER_ROUND if r else 0, "collected_frames": collected,
                         "labelled_frames": labelled, "disagreement": disagreement, "bc_epochs": epochs,
                         "gradient_steps": steps, "success_rate": m["success_rate"],
                         "success_ci95": list(m["success_ci95"]), "eval_episodes": eval_episodes,
                         "expert_calls": expert.calls, "seconds": time.perf_counter() - start})
            print(task, "seed", seed, "round", r, f"{m['success_rate']:.3f}", labelled, flush=True)
        return rows
    finally:
        venv.close()


def _bc2rl_bc(corrections: Path, tasks: list[str]) -> str:
    """How ``corrections``' BC runs trained: their loss, and whether episodes were held out."""
    for task in tasks:
        meta = corrections / task / f"{DEMOS}_expert" / "bc_seed_0" / "bc_meta.json"
        if meta.exists():
            return bc_text(json.loads(meta.read_text())["config"])
    return "not run yet"


def _bc2rl_rounds(corrections: Path, task: str, seeds: int, rounds: int) -> list[list[dict]] | None:
    """benchmarks/corrections.py's HG-DAgger rounds of ``task`` (a list per seed), if all are there."""
    runs = [corrections / task / f"dagger_seed_{s}" / "rounds.json" for s in range(seeds)]
    if not all(p.exists() for p in runs):
        return None
    per_seed = [json.loads(p.read_text()) for p in runs]
    return per_seed if all(len(rs) > rounds for rs in per_seed) else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["reach-valve", "reach-turn-valve"])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--eval-episodes", type=int, default=None, help="held-out episodes per evaluation (default 200)")
    ap.add_argument("--out", type=Path, default=Path("runs/peers_dagger"))
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch threads (1: the networks are small, and a second thread on a busy core costs more than it gains)")
    ap.add_argument("--corrections", type=Path, default=Path("runs/corrections"),
                    help="benchmarks/corrections.py's runs, for bc2rl's HG-DAgger beside it")
    args = ap.parse_args()
    require_imitation("benchmarks/peers_dagger.py")

    import torch

    torch.set_num_threads(args.torch_threads)

    from bc2rl.envs import get_task
    from bc2rl.experiments.compare import fmt_interval
    from bc2rl.experiments.demos import record_demos
    from bc2rl.experiments.stats import iqm_interval
    from bc2rl.policy.evaluation import HELDOUT_EPISODES

    for task in args.tasks:
        get_task(task)  # an unknown task is refused before anything is written
    if args.seeds < 1 or args.rounds < 1:
        ap.error("--seeds and --rounds must be at least 1")
    args.eval_episodes = args.eval_episodes or HELDOUT_EPISODES
    cmd = rerun_command("peers_dagger.py", args).replace("python ", ".venv-peers/bin/python ", 1)
    results = {"command": cmd, "machine": machine(), "demos": DEMOS, "episodes_per_round": EPISODES_PER_ROUND,
               "tasks": {}}
    lines = [f"Command: `{cmd}` (after `make peers`). Machine: {machine()}.", "",
             f"imitation 1.0.1's DAgger beside bc2rl's HG-DAgger (`benchmarks/corrections.py`), both from the same "
             f"{DEMOS} expert demonstrations and {EPISODES_PER_ROUND} episodes a round (the same episode starts), greedy "
             f"held-out success ({args.eval_episodes} episodes per seed; IQM over {args.seeds} seeds with 95 % interval) "
             "against the frames the scripted expert labelled. imitation's DAgger labels every state the learner "
             "visits (beta 0: the learner, sampling from its policy, acts in every step) and trains on it all with its "
             "own BC loss (negative log-likelihood plus 10⁻³ × entropy, Adam 10⁻³, batch 32), going on from the "
             "last round's weights for bc2rl's default epoch budget; bc2rl's labels only the takeovers (the expert "
             f"takes over after two consecutive departures) and retrains its BC ({_bc2rl_bc(args.corrections, args.tasks)}) "
             "from scratch each round. Both "
             "train bc2rl's policy network (2 × 400 tanh). Disagreement: the share of a round's visited states where "
             "the learner's greedy action was not the expert's label.", ""]
    for task in args.tasks:
        env_kwargs = get_task(task).env_kwargs("random")
        dataset = record_demos(task, env_kwargs, args.out / task / f"{DEMOS}_expert" / "dataset", DEMOS)
        per_seed = []
        for seed in range(args.seeds):
            folder = args.out / task / f"seed_{seed}"
            done = folder / "rounds.json"
            settings = {"rounds": args.rounds, "eval_episodes": args.eval_episodes}
            if done.exists() and json.loads(done.read_text())["settings"] == settings:
                rows = json.loads(done.read_text())["rounds"]
            else:
                if folder.exists():
                    shutil.rmtree(folder)  # unfinished, or run with other settings: imitation's DAgger resumes no round
                start = time.perf_counter()
                rows = run_seed(task, env_kwargs, dataset, folder, seed, args.rounds, args.eval_episodes)
                done.write_text(json.dumps({"settings": settings, "seconds": time.perf_counter() - start,
                                            "rounds": rows}, indent=1))
            per_seed.append(rows)
        results["tasks"][task] = {"seeds": per_seed}
        ours = _bc2rl_rounds(args.corrections, task, args.seeds, args.rounds)
        lines += [f"**{task}** (random variant)", "",
                  "| round | imitation DAgger: success | labelled frames | disagreement | gradient steps "
                  "| bc2rl HG-DAgger: success | labelled frames |", "|---:|---:|---:|---:|---:|---:|---:|"]
        for r in range(args.rounds + 1):
            rs = [rows[r] for rows in per_seed]
            i = iqm_interval([x["success_rate"] for x in rs])
            disagreement = f"{np.mean([x['disagreement'] for x in rs]):.1%}" if r else "–"
            theirs = (f"{fmt_interval(i['iqm'], i['ci95'])} | {np.mean([x['labelled_frames'] for x in rs]):,.0f} | "
                      f"{disagreement} | {np.mean([x['gradient_steps'] for x in rs]):,.0f}")
            if ours is None:
                mine = "not run | –"
            else:
                j = iqm_interval([s[r]["success_rate"] for s in ours])
                mine = f"{fmt_interval(j['iqm'], j['ci95'])} | {np.mean([s[r]['labelled_frames'] for s in ours]):,.0f}"
            lines.append(f"| {r} | {theirs} | {mine} |")
        lines.append("")
        seconds = [sum(x["seconds"] for x in rows) for rows in per_seed]
        lines += [f"Wall time per seed: {np.mean(seconds):,.0f} s (mean; rounds and evaluations included).", ""]
    if any(_bc2rl_rounds(args.corrections, t, args.seeds, args.rounds) is None for t in args.tasks):
        lines.append(f"bc2rl's columns come from `{args.corrections}`: run `python benchmarks/corrections.py` with the "
                     "same tasks, seeds and rounds to fill them.")
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    write_section("peers_dagger", "\n".join(lines), doc=DOC)
    print("wrote", DOC, "and", args.out / "results.json")


if __name__ == "__main__":
    main()
