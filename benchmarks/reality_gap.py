"""The reality gap: the README's recipes, trained in the nominal simulator, on arms that behave like a
real OpenManipulator-X's servos (docs/REAL.md, "The actuator model").

    python benchmarks/reality_gap.py --tasks reach-valve push-valve turn-valve reach-turn-valve

For each task (its random variant) it trains, with every command at its defaults:

- ``bc``: 20 expert demonstrations (``record --source expert``), then ``bc``;
- ``bc_ppo``: ``finetune --init BC`` on the shaped reward (BC→PPO);
- ``sparse``: ``finetune --init BC --env-kwargs '{"reward_mode": "sparse"}'``, finetune's sparse default;

and evaluates each on held-out seeds in the simulator, on the ``omx`` arm drawn with each of
``--reality-seeds`` and on the ``worn`` arm, the last two in the simulator with the reality's env
options (the simulator and the emulated arm share one actuator model). ``--emulated-episodes`` then
runs a subset through the full emulated bus (dynamixel-sdk, the pty, the emulator, in real time) on
the ``ideal`` and the nominal ``omx`` arm, beside the simulator with the same options on the same
seeds, so the table shows whether the two agree. ``--replay-episodes`` records that many expert
episodes on the emulated ``omx`` arm and replays each in the nominal simulator: the per-step joint
deviation a user's ``datasets replay`` would report.

Resumable: every run and every evaluation is kept under ``--out`` and skipped when rerun. The table
goes into docs/results/reality-gap.md between this script's markers, with the command that made it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from report import REPO, machine, rerun_command, write_section

from bc2rl.envs import get_task
from bc2rl.hardware import ARM_DEFAULT_KINDS, ARM_ENV_DEFAULTS, SIM_ENV_SETTINGS

DOC = REPO / "docs" / "results" / "reality-gap.md"
RECIPES = ("bc", "bc_ppo", "sparse")
LABELS = {"bc": "BC", "bc_ppo": "BC→PPO (shaped)", "sparse": "finetune's sparse default"}
SPARSE = {"reward_mode": "sparse"}
#: What a deployment can change without retraining, and what the real arm's env does by default: observed
#: target lags within 0.04 rad read as at rest (the documented holding errors, a P-only servo's 1-2°, stay
#: inside it), and each step waits for the arm to be still (docs/REAL.md, "The actuator model").
DEPLOY = ARM_ENV_DEFAULTS
#: The same options at the simulator's defaults: the plain cells, on the emulated bus too.
PLAIN = SIM_ENV_SETTINGS
#: The robust-by-default probe (reach-valve): the nominal omx arm, its servos settling 1° off their goals.
HOLD_ERROR = 0.0174533
HOLD_SIGNS = ((1, 1), (-1, -1), (1, -1), (-1, 1))


def cli(*args: str) -> None:
    subprocess.run([sys.executable, str(REPO / "cli.py"), *args], check=True, cwd=REPO)


def train(task: str, out: Path, recipes: tuple[str, ...], timesteps: int | None, train_kwargs: dict) -> dict[str, Path]:
    """The recipes' runs for ``task`` (trained where missing), every command given ``train_kwargs`` as its
    env options (none: the nominal simulator); {recipe: policy path}."""
    demos, bc = out / "demos", out / "bc"
    given = ["--env-kwargs", json.dumps(train_kwargs)] if train_kwargs else []
    if not (demos / "meta" / "info.json").exists():
        cli("record", "--task", task, "--variant", "random", "--dataset", str(demos), "--episodes", "20",
            "--source", "expert", "--no-display", *given)
    if not (bc / "bc_meta.json").exists():
        cli("bc", "--dataset", str(demos), "--task", task, "--out", str(bc))
    runs = {"bc": bc}
    budget = [] if timesteps is None else ["--timesteps", str(timesteps)]
    for recipe, extra in (("bc_ppo", given), ("sparse", ["--env-kwargs", json.dumps({**train_kwargs, **SPARSE})])):
        if recipe not in recipes:
            continue
        folder = out / recipe
        if not any((folder / f).exists() for f in ("ppo.zip", "dqn.zip", "sac.zip")):
            cli("finetune", "--task", task, "--init", str(bc), *extra, *budget, "--out", str(folder))
        runs[recipe] = folder
    return runs


def evaluate_cell(path: Path, task: str, arm: dict | None, episodes: int, seed: int, cache: Path,
                  fixed_valve: bool = False) -> dict:
    """Held-out success of the policy at ``path`` in the simulator with the arm's env options (None:
    the nominal simulator); ``fixed_valve``: the valve where a setup puts it (the emulated arm's)."""
    if cache.exists():
        return json.loads(cache.read_text())
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    from bc2rl.hardware import SETUP_FIXED_OPTIONS

    m = load_model(path, task)
    kwargs = {**m.env_kwargs, **(arm or {})}
    if fixed_valve:  # as the real arm's env: the setup's valve (the servos stay the simulated arm's)
        for fixed in SETUP_FIXED_OPTIONS[:4]:
            kwargs.pop(fixed, None)
    t0 = time.perf_counter()
    r = evaluate(m.policy, m.task, kwargs, episodes, modes=("deterministic",), seed=seed)["deterministic"]
    return _keep(r, episodes, time.perf_counter() - t0, cache)


def _keep(r: dict, episodes: int, seconds: float, cache: Path) -> dict:
    """An evaluation's cell, written to ``cache``."""
    result = {"success_rate": r["success_rate"], "ci95": r["success_ci95"], "episodes": episodes,
              "successes": round(r["success_rate"] * episodes), "mean_length": r["mean_length"], "seconds": seconds}
    cache.parent.mkdir(parents=True, exist_ok=True)
    cache.write_text(json.dumps(result, indent=1))
    return result


def emulated_setup(task: str, root: Path):
    """The setup of an emulated arm for ``task`` (a valve encoder on its bus where the task turns the valve),
    written to ``root/omx.yaml`` (its ``path``) for the commands that take a setup file."""
    import yaml

    from bc2rl.hardware.setup import load_setup

    valve = {"valve": {"sensor": {"type": "dynamixel", "id": 21}}} if not task.startswith("reach-valve") else {}
    (root / "omx.yaml").write_text(yaml.safe_dump({"arm": {"port": str(root / "omx"), "calibration_dir": str(root / "cal"),
                                                           "latency_timer_ms": 16}, **valve}))
    return load_setup(root / "omx.yaml")


def evaluate_emulated(path: Path, task: str, arm: dict | None, episodes: int, seed: int, cache: Path) -> dict:
    """Held-out success on the emulated arm (the whole bus, in real time) of the ``arm`` reality."""
    if cache.exists():
        return json.loads(cache.read_text())
    import builtins

    from bc2rl.hardware import make_real_env
    from bc2rl.hardware.emulated_arm import EmulatedSetup, EmulatorHands
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    m = load_model(path, task)
    with tempfile.TemporaryDirectory() as tmp:
        setup = emulated_setup(task, Path(tmp))
        with EmulatedSetup(setup, task=task, link=str(Path(tmp) / "omx"), reality=arm) as emu:
            answer, builtins.input = builtins.input, lambda *a: "y"
            try:
                # the plain cells: the simulator's defaults, not the real arm's (DEPLOY)
                env = make_real_env(task, setup, EmulatorHands(emu), env_kwargs={**PLAIN, **m.env_kwargs}, calibrate=True)
            finally:
                builtins.input = answer
            t0 = time.perf_counter()
            try:
                r = evaluate(m.policy, m.task, m.env_kwargs, episodes, modes=("deterministic",), env=env,
                             seed=seed)["deterministic"]
            finally:
                env.close()
    return _keep(r, episodes, time.perf_counter() - t0, cache)


def replay_deviation(task: str, episodes: int, out: Path) -> dict:
    """Record ``episodes`` expert episodes on the emulated omx arm (as ``record --robot --source expert``
    does, the operator's hands setting the emulated valve before each), then replay each in the nominal
    simulator: the per-step joint deviation (rad)."""
    cache = out / "replay.json"
    if cache.exists():
        return json.loads(cache.read_text())
    import numpy as np

    from bc2rl.datasets.lerobot_io import DatasetWriter
    from bc2rl.datasets.replay import replay_episode
    from bc2rl.envs.actuator import reality_options
    from bc2rl.hardware import make_real_env
    from bc2rl.hardware.emulated_arm import EmulatedSetup, EmulatorHands
    from bc2rl.teleop.recorder import ExpertCommands, expert_source, record

    dataset = out / "emulated_omx"
    with tempfile.TemporaryDirectory() as tmp:
        setup = emulated_setup(task, Path(tmp))
        with EmulatedSetup(setup, task=task, link=setup.arm.port, reality=reality_options("omx")) as emu:
            emu.calibrate(setup)
            env = make_real_env(task, setup, EmulatorHands(emu), "random", env_kwargs=PLAIN)
            try:
                kwargs = {k: v for k, v in env.unwrapped.spec.kwargs.items() if k != "world"}
                writer = DatasetWriter(dataset, task, env, kwargs, overwrite=True, source=expert_source(0.0, "precise", 0))
                record(env, ExpertCommands(env), writer, episodes)
            finally:
                env.close()
    deviations = [replay_episode(dataset, e).joint_deviation for e in range(episodes)]
    steps = np.concatenate([np.asarray(d) for d in deviations])
    result = {"episodes": episodes, "frames": int(steps.size), "mean": float(steps.mean()),
              "p95": float(np.quantile(steps, 0.95)), "max": float(steps.max())}
    cache.write_text(json.dumps(result, indent=1))
    return result


def hold_probe(path: Path, task: str, n: int, seed: int, cache: Path, deploy: dict) -> dict:
    """The worst of the four signs of a 1° holding error on joints 2 and 3 (the nominal omx arm)."""
    held = []
    for s2, s3 in HOLD_SIGNS:
        arm = {"actuator": {"hold_offset": [0.0, s2 * HOLD_ERROR, s3 * HOLD_ERROR, 0.0]}, "actuator_ranges": None, **deploy}
        name = f"{'deploy_' if deploy else ''}hold_{s2:+d}{s3:+d}.json"
        held.append(evaluate_cell(path, task, arm, n, seed, cache / name))
    return min(held, key=lambda r: r["success_rate"])


def _pct(r: dict) -> str:
    return f"{100 * r['success_rate']:.1f} % [{100 * r['ci95'][0]:.1f}, {100 * r['ci95'][1]:.1f}] ({r['episodes']})"


def _iqm(cells: list[dict]) -> str:
    from bc2rl.experiments.stats import iqm_interval

    i = iqm_interval([c["success_rate"] for c in cells])
    lowest = min(c["success_rate"] for c in cells)
    return (f"{100 * i['iqm']:.1f} % [{100 * i['ci95'][0]:.1f}, {100 * i['ci95'][1]:.1f}] "
            f"({len(cells)} arms × {cells[0]['episodes']}; lowest {100 * lowest:.1f} %)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=["reach-valve", "push-valve", "turn-valve", "reach-turn-valve"])
    ap.add_argument("--recipes", nargs="+", default=list(RECIPES), choices=RECIPES)
    ap.add_argument("--episodes", type=int, default=200, help="Held-out episodes per cell.")
    ap.add_argument("--reality-seeds", type=int, default=5, help="omx arms, drawn with seeds 0..N-1.")
    ap.add_argument("--emulated-episodes", type=int, default=30, help="Episodes per cell on the emulated bus (0: none).")
    ap.add_argument("--replay-episodes", type=int, default=5, help="Expert episodes recorded on the emulated omx arm.")
    ap.add_argument("--timesteps", type=int, default=None, help="finetune's budget (default: finetune's own).")
    ap.add_argument("--train", choices=("nominal", "randomised"), default="nominal",
                    help="Train in the nominal simulator, or with the servo model randomised over the omx arm's "
                         "documented ranges (every command gets those env options).")
    ap.add_argument("--out", default="runs/reality_gap")
    args = ap.parse_args()
    from bc2rl.envs.actuator import reality_options
    from bc2rl.policy.evaluation import HELDOUT_SEED_BASE

    from bc2rl.envs.actuator import OMX_RANDOMISATION

    out = Path(args.out)
    seed, n = HELDOUT_SEED_BASE, args.episodes
    train_kwargs = ({} if args.train == "nominal" else
                    {"actuator": "omx", "actuator_ranges": {k: list(v) for k, v in OMX_RANDOMISATION.items()}})
    for task in args.tasks:
        lines = []
        folder = out / task
        runs = train(task, folder, tuple(args.recipes), args.timesteps, train_kwargs)
        rows = []
        for recipe in args.recipes:
            path, cache = runs[recipe], folder / "eval" / recipe
            nominal = {"actuator": None, "actuator_ranges": None} if train_kwargs else None  # the nominal simulator
            sim = evaluate_cell(path, task, nominal, n, seed, cache / "sim.json")
            arms = lambda arm: {**arm, "actuator_ranges": None}  # noqa: E731  (each arm as it is, not randomised)
            omx = [evaluate_cell(path, task, arms(reality_options("omx", k)), n, seed, cache / f"omx_{k}.json")
                   for k in range(args.reality_seeds)]
            worn = evaluate_cell(path, task, arms(reality_options("worn", 0)), n, seed, cache / "worn.json")
            row = [LABELS[recipe], _pct(sim), _iqm(omx), _pct(worn)]
            if task == "reach-valve":
                row.append(_pct(hold_probe(path, task, n, seed, cache, {})))
            deployed = [evaluate_cell(path, task, {**arms(reality_options("omx", k)), **DEPLOY}, n, seed,
                                      cache / f"deploy_omx_{k}.json") for k in range(args.reality_seeds)]
            row += [_iqm(deployed), _pct(evaluate_cell(path, task, {**(nominal or {}), **DEPLOY}, n, seed,
                                                        cache / "deploy_sim.json"))]
            if task == "reach-valve":
                row.append(_pct(hold_probe(path, task, n, seed, cache, DEPLOY)))
            if args.emulated_episodes:
                k = args.emulated_episodes
                for arm_name, arm in (("ideal", None), ("omx", reality_options("omx"))):
                    emulated = evaluate_emulated(path, task, arm, k, seed, cache / f"emulated_{arm_name}.json")
                    beside = evaluate_cell(path, task, nominal if arm is None else arms(arm), k, seed,
                                           cache / f"sim_fixed_{arm_name}.json", fixed_valve=True)
                    row.append(f"{_pct(emulated)} vs {_pct(beside)}")
            rows.append(row)
        head = ["recipe", "simulator", "omx arms (IQM [95 % CI])", "worn arm"]
        if task == "reach-valve":
            head.append("omx, holding error 1° on joints 2–3 (worst of 4 signs)")
        # the real arm applies DEPLOY to a policy trained without the servo model on reach and push, to no other
        applies = not train_kwargs and get_task(task).kind in ARM_DEFAULT_KINDS
        head += [("omx arms, deployed at the real arm's defaults (a 0.04 rad lag deadband, settle still)" if applies
                  else "omx arms, deployed with a 0.04 rad lag deadband and settle still"), "simulator, so deployed"]
        if task == "reach-valve":
            head.append("holding error 1°, so deployed")
        if args.emulated_episodes:
            head += ["emulated bus, ideal vs simulator", "emulated bus, omx nominal vs simulator with omx"]
        lines += [f"**{task}** (random variant, held-out seeds from {seed:,}; cells: success [95 % CI] (episodes))", "",
                  "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        if args.replay_episodes:
            r = replay_deviation(task, args.replay_episodes, folder)
            lines += ["", f"Expert episodes recorded on the emulated omx arm ({r['episodes']} episodes, {r['frames']} frames), "
                          f"replayed in the nominal simulator: joint deviation per step mean {r['mean']:.4f} rad, "
                          f"p95 {r['p95']:.4f} rad, max {r['max']:.4f} rad."]
        name = "reality_gap" if args.train == "nominal" else "reality_gap randomised"
        body = "\n".join([
            f"### {task}: " + ("trained in the nominal simulator" if args.train == "nominal" else
                               "trained with the servo model randomised"), "",
            f"Command: `{rerun_command('reality_gap.py', argparse.Namespace(**{**vars(args), 'tasks': [task]}))}`. "
            f"Machine: {machine()}.", "",
            ("Each recipe trained in the nominal simulator" if args.train == "nominal" else
             "Each recipe trained with every command given the env options "
             f"`{json.dumps(train_kwargs)}` (the omx arm's documented ranges, drawn per episode)")
            + " at its commands' defaults, then evaluated greedy on the same held-out seeds: in the simulator; on the "
            "omx arm drawn with each reality seed and on the worn arm, in the simulator with the reality's env options "
            "(docs/REAL.md, \"The actuator model\"); deployed with `" + json.dumps(DEPLOY) + "` ("
            + ("the real arm's env defaults" if applies else "which the real arm's env does not apply to a policy "
               "trained with the servo model" if train_kwargs else "the real arm's env defaults on reach and push, "
               "not on this task, where they measured worse") + "); and a subset through "
            "the emulated bus in real time, each beside the simulator with the same options and the valve where the setup "
            "puts it. These are the emulator's figures, not a real arm's.", "", *lines])
        write_section(f"{name} {task}", body, DOC)
        print(body)


if __name__ == "__main__":
    main()
