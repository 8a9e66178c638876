"""Few demonstrations: reach-turn-valve random with the sparse reward, from 20 and 5 expert
demonstrations and from 20 human-like ones, every demonstration-augmented method beside today's.

    python benchmarks/few_demos.py --settings 20-expert 5-expert 20-human --seeds 5 --timesteps 100000

Each (setting, group) pair is one ``cli.py compare`` folder (``runs/few/<setting>/<group>``): a
group is the methods that share one BC configuration (today's MSE as recorded, the class-weighted
BC of ``--bc-class-weighting inverse``, or the negative log-likelihood on every demonstration of
``--bc-loss nll --bc-val-fraction 0``) and any options of their own. PPO from scratch uses no
demonstrations and runs once, with the ``today`` group (``runs/few/scratch``). Resumable: rerun
the same command and finished runs are kept. The whole table (every setting and group, with
``--reach``) goes into docs/results/few-demos.md between this script's markers; a part of it into
``<out>/few_demos.md``, or with ``--section NAME`` into docs/results/few-demos.md under markers of its own; each
with every row's command, and the issue's targets checked: from 20 demonstrations ≥ 95 %
held-out (IQM) with every seed ≥ 90 % within the budget; from 5, ≥ 90 %; the final model within
3 points of its best checkpoint; PPO from scratch ≤ 20 %.
"""

from __future__ import annotations

import argparse
import json
import shlex
from pathlib import Path

from report import NLL_BC, REPO, add_backend_options, heldout_iqm, machine, rerun_command, run_compare, steps, write_section

DOC = REPO / "docs" / "results" / "few-demos.md"
TASK = "reach-turn-valve"
ENV_KWARGS = {"reward_mode": "sparse"}
#: The demonstrations of each setting (compare options).
SETTINGS: dict[str, dict] = {
    "20-expert": {"demos": 20},
    "5-expert": {"demos": 5},
    "20-human": {"demos": 20, "demo_style": "human"},
}
#: Compare's options for the NLL BC (``--bc-loss nll --bc-val-fraction 0``).
NLL_OPTIONS = {f"bc_{k}": v for k, v in NLL_BC.items()}
#: RLPD's SAC: its LayerNorm critics of 256, 256 ReLU, 4 of them, the target's minimum over 2.
RLPD_SAC = {"critic_hidden": [256, 256], "critic_activation": "relu", "n_critics": 4, "target_subset": 2}
#: The groups of methods: compare options beyond the demonstrations, and the methods they run.
GROUPS: dict[str, dict] = {
    "today": {"options": {}, "methods": ["bc", "bc_ppo", "residual_bc"]},
    # the demonstrated key's log-likelihood, every demonstration trained on: what the peers' BC does
    "nll": {"options": NLL_OPTIONS, "methods": ["bc", "bc_ppo"]},
    # the same BC→PPO, PPO's learning rate decaying linearly to 0 by the last env step and its final
    # policy the average of its weights over the run's second half (what held DQN's final model near its best)
    "nll-average": {"options": {**NLL_OPTIONS,
                                "ppo_kwargs": {"learning_rate_end": 0.0, "average_last": 0.5}}, "methods": ["bc", "bc_ppo"]},
    # residual PPO over the NLL BC (docs/results/few-demos.md, "Residual PPO over the NLL BC")
    "nll-residual": {"options": NLL_OPTIONS, "methods": ["bc", "residual_bc"]},
    "weighted": {"options": {"bc_class_weighting": "inverse"},
                 "methods": ["bc", "bc_ppo", "bc_ppo_resets", "bc_ppo_jsrl"]},
    # BC's loss on the demonstrations kept in PPO's (DAPG's demo term), decaying over the whole budget
    "weighted-term": {"options": {"bc_class_weighting": "inverse", "bc_reg_when": "always",
                                  "bc_reg_weight": 1.0, "bc_reg_steps": 100_000}, "methods": ["bc", "bc_ppo"]},
    # DQN with the demonstrations in every batch (RLPD's share, DQfD's margin, pre-training): one
    # gradient step per env step costs more than PPO's updates, so half the env steps, batch 128
    # at a constant learning rate (DQN's default until the decay below measured better)
    "offpolicy": {"options": {"timesteps": 50_000,
                              "offpolicy_kwargs": {"dqn": {"batch_size": 128, "learning_rate_end": 3e-4}}},  # = its rate
                  "methods": ["dqn_demo"]},
    # the same, its learning rate decaying linearly to 0 by the last env step (DQN's default where the
    # reward is sparse), without the weight averaging that is DQN's default beside the decay now
    "offpolicy-decay": {"options": {"timesteps": 50_000, "offpolicy_kwargs": {
        "dqn": {"batch_size": 128, "learning_rate_end": 0.0, "average_last": 0.0}}},
                        "methods": ["dqn_demo"]},
    # the same, its final Q network the average of its weights over the run's second half (SWA; DQN's
    # default beside the decay)
    "offpolicy-average": {"options": {"timesteps": 50_000, "offpolicy_kwargs": {
        "dqn": {"batch_size": 128, "learning_rate_end": 0.0, "average_last": 0.5}}}, "methods": ["dqn_demo"]},
    # SAC on the Box actions with the demonstrations in every batch (RLPD: its LayerNorm critics of
    # 256, 256 ReLU, 4 of them, the target's minimum over 2; no pre-training), the off-policy budget
    "sac": {"options": {"timesteps": 50_000, "env_kwargs": {**ENV_KWARGS, "continuous": True},
                        "offpolicy_kwargs": {"sac": RLPD_SAC}}, "methods": ["sac_demo"]},
    # the same SAC, its actor started from a BC run on the Box actions (what it lacks: its curves stay at
    # 0 % for 30,000 env steps), its entropy coefficient starting at 0.01 instead of SB3's 1, which would
    # otherwise outweigh the 0/1 reward and widen the BC actor for thousands of updates
    "sac-bc": {"options": {"timesteps": 50_000, "env_kwargs": {**ENV_KWARGS, "continuous": True}, "offpolicy_kwargs": {
        "sac": {**RLPD_SAC, "actor_from_bc": True, "ent_coef": "auto_0.01"}}}, "methods": ["bc", "sac_demo"]},
}
SCRATCH = {"options": {}, "methods": ["ppo"]}
#: The issue's other target: reach random from 3 demonstrations (BC→PPO stopped at 87 %: "Demonstration
#: quality"), with the off-policy learner (its default reward, shaped: reach's sparse and shaped agree on success),
#: at a constant rate and with the decaying one.
REACH3 = {"options": {"task": "reach-valve", "env_kwargs": {}, "demos": 3, "timesteps": 50_000,
                      "offpolicy_kwargs": GROUPS["offpolicy"]["options"]["offpolicy_kwargs"]}, "methods": ["dqn_demo"]}
REACH3_DECAY = {"options": {**REACH3["options"], "offpolicy_kwargs": GROUPS["offpolicy-decay"]["options"]["offpolicy_kwargs"]},
                "methods": ["dqn_demo"]}
REACH3_NLL = {"options": {"task": "reach-valve", "env_kwargs": {}, "demos": 3, **NLL_OPTIONS},
              "methods": ["bc"]}
#: How a group's BC is named in the table.
BC_TEXT = {"bc_class_weighting": " (class-weighted BC)", "bc_loss": " (NLL BC)"}


def schedule_text(schedule: dict, rate: float) -> str:
    """A learner's learning-rate schedule and weight averaging as a row names them (``rate``: its
    rate unless ``schedule`` sets one)."""
    end = schedule.get("learning_rate_end")
    constant = end == schedule.get("learning_rate", rate)
    decay = "" if end is None else ", constant learning rate" if constant else f", learning rate decayed to {end:g}"
    return decay + (f", weights averaged over the last {schedule['average_last']:.0%}" if schedule.get("average_last") else "")


def bc_text(options: dict, method: str = "bc") -> str:
    """What a group changes, as its ``method`` row names it: its BC, BC's loss kept in PPO's, or its
    learner's rate and weight averaging."""
    from bc2rl.rl.offpolicy import OFFPOLICY_DEFAULTS, resolve_offpolicy
    from bc2rl.rl.training import PRESETS

    dqn = schedule_text(options.get("offpolicy_kwargs", {}).get("dqn", {}), OFFPOLICY_DEFAULTS["dqn"]["learning_rate"])
    ppo = "" if method == "bc" else schedule_text(options.get("ppo_kwargs", {}), PRESETS["default"]["learning_rate"])
    term = " + BC's loss kept in PPO's (DAPG's term)" if method != "bc" and options.get("bc_reg_when") == "always" else ""
    box = ", Box actions" if options.get("env_kwargs", {}).get("continuous") else ""
    sac = resolve_offpolicy("sac", options.get("offpolicy_kwargs", {}).get("sac"))  # its ent_coef as the run resolves it
    from_bc = "" if method == "bc" or not sac["actor_from_bc"] else \
        f", actor from BC, entropy coefficient from {str(sac['ent_coef']).removeprefix('auto_')}"
    return "".join(text for key, text in BC_TEXT.items() if options.get(key)) + term + dqn + ppo + box + from_bc


def compare_args(folder: Path, options: dict, methods: list[str], args) -> list[str]:
    """``cli.py compare``'s arguments: the script's budget and curve, then a group's options (its own
    budget among them) and the setting's demonstrations."""
    given = {"seeds": args.seeds, "timesteps": args.timesteps, "eval_freq": args.eval_freq,
             "eval_episodes": args.eval_episodes, **options}
    task, env_kwargs = given.pop("task", TASK), given.pop("env_kwargs", ENV_KWARGS)
    cmd = ["compare", "--task", task, "--variant", "random", *(["--env-kwargs", json.dumps(env_kwargs)] if env_kwargs else []),
           "--methods", ",".join(methods)]
    for key, value in given.items():
        cmd += [f"--{key.replace('_', '-')}", json.dumps(value) if isinstance(value, dict) else str(value)]
    return [*cmd, "--out", str(folder)]


def finished_seeds(folder: Path, methods: list[str], most: int) -> int:
    """How many of a compare's first seeds have every method's run finished (its done.json)."""
    k = 0
    while k < most and all((folder / f"seed_{k}" / m / "done.json").exists() for m in methods):
        k += 1
    return k


def per_seed(res: dict, method: str) -> list[float]:
    return res["methods"][method]["heldout"]["per_seed"]


def target(setting: str, res: dict, method: str) -> str:
    """The issue's target for a demonstration-using method: the held-out IQM and the worst seed."""
    from bc2rl.experiments.stats import iqm_interval

    rates = per_seed(res, method)
    iqm = iqm_interval(rates)["iqm"]
    if len(rates) < 5:  # the project's rule: claims across seeds need 5 or more
        return f"not judged ({len(rates)} seed{'s' if len(rates) > 1 else ''} of the 5 it needs)"
    if setting == "5-expert":
        return f"{'met' if iqm >= 0.90 - 1e-9 else 'missed'} (≥ 90 %)"
    if setting == "reach-3":
        return f"{'met' if iqm >= 0.95 - 1e-9 else 'missed'} (≥ 95 %)"
    if setting == "20-expert":
        met = iqm >= 0.95 - 1e-9 and min(rates) >= 0.90 - 1e-9
        return f"{'met' if met else 'missed'} (≥ 95 %, every seed ≥ 90 %)"
    return "—"


def row(label: str, name: str, res: dict, method: str, check: str) -> str:
    """A method's row: held-out success, its best checkpoint's, the curve's steps, compute and target."""
    from bc2rl.experiments.compare import fmt_interval

    m = res["methods"][method]
    best, trained = m.get("best_checkpoint"), method != "bc"  # BC alone has no curve, checkpoints or RL steps
    grads = f"{m['gradient_steps']['mean']:,.0f}" if "gradient_steps" in m else "not recorded"
    budget = f"{res['config']['seeds']} × {res['config']['timesteps']:,}" if trained else str(res["config"]["seeds"])
    cells = [label, name, budget, heldout_iqm(res, method, m["heldout"]["mode"]),
             ", ".join(f"{r:.1%}" for r in per_seed(res, method))]
    if best:
        gap = min(best["final_minus_best"])
        check += f"; final {'within' if gap >= -0.03 - 1e-9 else 'more than'} 3 points of its best"
        cells += [fmt_interval(best["iqm"]["iqm"], best["iqm"]["ci95"]), f"{100 * gap:+.1f} points"]
    else:
        cells += ["—", "—"]
    cells += [steps(m["steps_to_90"]) if trained else "—", steps(m["steps_to_95"]) if trained else "—",
              grads if trained else "—", f"{m['wall_time']['mean']:.0f}", check]
    return "| " + " | ".join(cells) + " |"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settings", nargs="+", default=list(SETTINGS), choices=SETTINGS)
    ap.add_argument("--groups", nargs="+", default=list(GROUPS), choices=GROUPS)
    ap.add_argument("--methods", nargs="+", default=None,
                    help="only these of each group's methods (BC always: the others start from it)")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--timesteps", type=int, default=100_000)
    ap.add_argument("--eval-freq", type=int, default=5_000)
    ap.add_argument("--eval-episodes", type=int, default=30)
    ap.add_argument("--reach", action="store_true", help="also reach-valve random from 3 demonstrations (dqn_demo)")
    ap.add_argument("--finished-only", action="store_true",
                    help="report the seeds each compare has finished, run nothing (groups with none are left out)")
    ap.add_argument("--out", type=Path, default=Path("runs/few"))
    ap.add_argument("--section", default=None,
                    help="write a part of the table into docs/results/few-demos.md under its own markers, 'few_demos SECTION' "
                         "(without it a part goes to <out>/few_demos.md; the whole table always replaces 'few_demos')")
    add_backend_options(ap)
    args = ap.parse_args()
    # only the whole table replaces the page's: a run of some settings or groups would shrink it
    whole = (set(args.settings) == set(SETTINGS) and set(args.groups) == set(GROUPS) and args.reach
             and not args.methods)
    if whole and args.section:
        ap.error("--section names a part of the table, and this is the whole: leave --section out")
    lines = [f"Command: `{rerun_command('few_demos.py', args)}`. Machine: {machine()}.", "",
             f"{TASK}, random variant, sparse reward{' (the reach-valve rows: its default reward)' if args.reach else ''}; "
             "seeds and env steps per method as the table "
             f"says, curves on {args.eval_episodes} episodes every {args.eval_freq:,} steps; held-out success is the IQM over "
             "seeds with its stratified-bootstrap 95 % interval (200 episodes per seed from seed 1,000,000, greedy).", "",
             "| demonstrations | method | seeds × env steps | held-out | per seed | best checkpoint, held-out "
             "| final − best, worst seed | steps to 90 % | steps to 95 % | gradient steps per run | wall time per run, s "
             "| target |", "|---|---|---:|---:|---|---:|---:|---:|---:|---:|---:|---|"]
    commands = []
    jobs = [(setting, args.out / setting / group, GROUPS[group], setting)
            for setting in args.settings for group in args.groups]
    if "today" in args.groups:  # PPO from scratch is one of today's methods; it needs no demonstrations
        jobs.append(("none (PPO from scratch)", args.out / "scratch", SCRATCH, None))
    if args.reach:
        jobs.append(("reach-valve random, 3 expert", args.out / "reach-3", REACH3, "reach-3"))
        jobs.append(("reach-valve random, 3 expert", args.out / "reach-3-decay", REACH3_DECAY, "reach-3"))
        jobs.append(("reach-valve random, 3 expert", args.out / "reach-3-nll", REACH3_NLL, "reach-3"))
    for label, folder, group, setting in jobs:
        if args.methods:
            group = {**group, "methods": [m for m in group["methods"] if m in args.methods or m == "bc"]}
            if not group["methods"] or (group["methods"] == ["bc"] and "bc" not in args.methods):
                continue
        options = {**SETTINGS.get(setting, {}), **group["options"]}
        # each method with the seeds it finished (BC with the warm starts': they start from it), or all at once
        parts = [group["methods"]] if not args.finished_only else [
            [m] if m == "bc" or "bc" not in group["methods"] else ["bc", m] for m in group["methods"]]
        for methods in parts:
            given = options  # each part its own seeds: one part's count must not cap the next's
            if args.finished_only:
                done = finished_seeds(folder, methods, options.get("seeds", args.seeds))
                if not done:
                    continue
                given = {**options, "seeds": done}
            cmd = compare_args(folder, given, methods, args)
            res = run_compare(cmd, args)
            for method in methods if not args.finished_only else methods[-1:]:
                m = res["methods"][method]
                name = m["label"] + bc_text(group["options"], method)
                check = "met (≤ 20 %)" if method == "ppo" and m["heldout"]["iqm"]["iqm"] <= 0.20 + 1e-9 else (
                    "missed (≤ 20 %)" if method == "ppo" else target(setting, res, method))
                lines.append(row(label, name, res, method, check))
            commands.append(f"- {label}, {', '.join(methods)}: `python cli.py {shlex.join(cmd)}`")
    lines += ["", "Each compare's command:", "", *commands, ""]
    name = f"few_demos {args.section}" if args.section else "few_demos"  # never both: refused above
    doc = DOC if whole or args.section else args.out / "few_demos.md"
    write_section(name, "\n".join(lines), doc=doc)
    print("wrote", doc, "" if whole or args.section else "(a part of the table: docs/results/few-demos.md takes the whole, every "
          "setting and group with --reach, e.g. with --finished-only, or a part with --section)")


if __name__ == "__main__":
    main()
