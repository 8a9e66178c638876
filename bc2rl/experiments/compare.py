"""Comparisons: PPO from scratch, BC alone and BC→PPO (and, as options, BC→PPO with the
stabilisers) over several seeds, on the same budget, architecture, hyper-parameters and
evaluation episodes.

Every run is measured twice: its learning curve (``eval_episodes`` fixed curve episodes every
``eval_freq`` env steps) and its final policy on ``heldout_episodes`` held-out episodes (seeds no
demonstration, curve or expert development uses: :mod:`bc2rl.policy.evaluation`). Across seeds,
the held-out figures are aggregated with rliable (IQM, stratified-bootstrap 95 % intervals, the
probability of improvement of BC→PPO over PPO from scratch).

Layout of ``out``: ``seed_<k>/dataset/`` (seed k's own expert demonstrations, from its own draw of
seeds; with ``demo_draw="fixed"`` one ``dataset/`` that every seed shares; none when only PPO from
scratch runs), ``seed_<k>/<method>/`` (one BC or PPO run each, with ``done.json`` once finished,
so an interrupted compare resumes where it stopped), ``results.json``, ``results.md`` and
``curves.png``. Each seed is one job (:mod:`bc2rl.experiments.backends`: local processes or Ray);
a seed whose runs are all done is read back, not submitted again.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from bc2rl.envs.options import check_env_options
from bc2rl.envs.rollout import wilson_interval
from bc2rl.experiments.backends import BackendError, check_backend, run_jobs

METHODS = ("expert", "ppo", "bc", "bc_ppo", "bc_ppo_stab", "bc_ppo_resets", "bc_ppo_jsrl", "residual_expert",
           "residual_bc", "dqn_demo", "sac_demo", "lerobot_diffusion", "lerobot_act")
LABELS = {"expert": "scripted expert", "ppo": "PPO from scratch", "bc": "BC alone", "bc_ppo": "BC→PPO",
          "bc_ppo_stab": "BC→PPO + stabilisers", "bc_ppo_resets": "BC→PPO + resets to demonstration states",
          "bc_ppo_jsrl": "BC→PPO + BC roll-in (JSRL)", "residual_expert": "residual PPO over the expert",
          "residual_bc": "residual PPO over BC",
          "dqn_demo": "DQN with demonstrations (RLPD sampling, DQfD margin)",
          "sac_demo": "SAC with demonstrations (RLPD)", "lerobot_diffusion": "LeRobot Diffusion", "lerobot_act": "LeRobot ACT"}
#: What ``compare`` runs unless told otherwise.
DEFAULT_METHODS = ("ppo", "bc", "bc_ppo")
WARM_METHODS = ("bc_ppo", "bc_ppo_stab", "bc_ppo_resets", "bc_ppo_jsrl")
#: BC→PPO with an exploration curriculum (bc2rl.rl.exploration): the RunConfig field each sets. Their
#: stabilisers and warm start are BC→PPO's; the curriculum is the defaults updated by ``curriculum``.
EXPLORATION_METHODS = {"bc_ppo_resets": "demo_resets", "bc_ppo_jsrl": "jsrl"}
RESIDUAL_METHODS = ("residual_expert", "residual_bc")
#: The off-policy learners that keep the demonstrations in every batch (bc2rl.rl.offpolicy), by algorithm;
#: sac_demo needs Box actions (--env-kwargs '{"continuous": true}'), dqn_demo the default Discrete ones.
OFFPOLICY_METHODS = {"dqn_demo": "dqn", "sac_demo": "sac"}
#: LeRobot's policies trained on the same demonstrations with ``lerobot-train`` (slow on a CPU: opt in).
LEROBOT_METHODS = {"lerobot_diffusion": "diffusion", "lerobot_act": "act"}
#: Methods that start from the seed's BC run (as warm start or as residual base).
BC_METHODS = (*WARM_METHODS, "residual_bc")
#: Residual runs' critic warm-up (env steps with the actor frozen) unless ``value_warmup`` says otherwise.
RESIDUAL_VALUE_WARMUP = 5_000
#: What each method starts from: its curve's drops are measured below that method's first point,
#: and its held-out success is compared with it (and with PPO from scratch).
BASE_OF = {"bc_ppo": "bc", "bc_ppo_stab": "bc", "bc_ppo_resets": "bc", "bc_ppo_jsrl": "bc", "residual_expert": "expert",
           "residual_bc": "bc"}
THRESHOLDS = (0.90, 0.95)
#: How a compare's seeds get their demonstrations (CompareConfig.demo_draw).
DEMO_DRAWS = ("per-seed", "fixed")
#: Settings that may differ when a compare is resumed (each seed's and method's runs do not depend on them).
RESUMABLE_CHANGES = ("seeds", "methods", "workers", "backend", "ray_address")


def _default_warm_start() -> dict:
    from bc2rl.rl.training import WARM_START_DEFAULTS

    return dict(WARM_START_DEFAULTS)


def _default_stabilisers() -> dict:
    from bc2rl.rl.training import STABILISER_DEFAULTS

    return dict(STABILISER_DEFAULTS)


@dataclass
class CompareConfig:
    task: str
    variant: str = "random"
    env_kwargs: dict = field(default_factory=dict)  # env options on top of the variant's
    seeds: int = 5
    timesteps: int = 50_000
    demos: int = 20
    demo_noise: float = 0.0  # the expert's probability of a random action
    demo_style: str = "precise"  # precise | human (bc2rl.envs.experts.HumanLikeOperator)
    #: per-seed: each seed records its own demonstrations (bc2rl.policy.evaluation.demo_draw_seed), so the
    #: intervals cover the draw; fixed: every seed learns from one set, seeds 0.. (compares before it)
    demo_draw: str = "per-seed"
    bc_epochs: int | None = None  # None: BC's default budget (bc2rl.bc.budget)
    bc_class_weighting: str = "none"  # BC's weighing of rare demonstrated actions (bc2rl.bc.trainer.CLASS_WEIGHTINGS)
    bc_loss: str | None = None  # BC's loss (bc2rl.bc.trainer.LOSSES); None: BCConfig's
    bc_val_fraction: float | None = None  # BC's validation share of the episodes (0: none); None: BCConfig's
    preset: str = "default"
    eval_freq: int = 2_000
    eval_episodes: int = 50  # curve episodes per evaluation
    eval_deterministic: bool | None = None  # None: the task's choice (TaskSpec.evaluates_greedily)
    heldout_episodes: int = 200  # final held-out episodes per run and mode
    methods: tuple[str, ...] = DEFAULT_METHODS
    warm_start: dict = field(default_factory=_default_warm_start)  # BC→PPO's preparations (rl.training)
    stabilisers: dict = field(default_factory=_default_stabilisers)  # BC→PPO's (bc2rl.rl.ppo.Stabilisers)
    residual: dict = field(default_factory=lambda: {"temperature": 1.0, "std": 0.1,
                                                    "value_warmup": RESIDUAL_VALUE_WARMUP})  # the residual methods'
    lerobot: dict = field(default_factory=dict)  # lerobot-train settings over bc2rl.lerobot_env.train.CPU_SETTINGS
    #: the exploration methods' curriculum over bc2rl.rl.training.DEMO_RESETS_DEFAULTS / JSRL_DEFAULTS
    #: (``horizon``: the JSRL method's only)
    curriculum: dict = field(default_factory=dict)
    offpolicy: dict = field(default_factory=dict)  # per algorithm ("dqn", "sac"): overrides of OFFPOLICY_DEFAULTS
    ppo: dict = field(default_factory=dict)  # every PPO method's overrides of the preset (bc2rl.rl.training.PRESETS)
    workers: int = 0  # 0: one per core, at most one per seed
    backend: str = "local"  # local | ray (bc2rl.experiments.backends)
    ray_address: str | None = None  # a Ray cluster to join (None: RAY_ADDRESS, or an embedded Ray)

    def __post_init__(self) -> None:
        self.methods = tuple(self.methods)
        if not self.methods:
            raise ValueError(f"--methods names no method: choose from {', '.join(METHODS)}")
        unknown = sorted(set(self.methods) - set(METHODS))
        if unknown:
            raise ValueError(f"unknown methods {unknown}: choose from {', '.join(METHODS)}")
        if set(self.methods) & set(BC_METHODS) and "bc" not in self.methods:
            raise ValueError("the BC→PPO and residual-over-BC methods start from BC's runs: add bc to --methods")
        if self.demo_draw not in DEMO_DRAWS:
            raise ValueError(f"unknown --demo-draw {self.demo_draw!r}: choose {' or '.join(DEMO_DRAWS)}")
        if self.demo_draw == "per-seed" and self.uses_demos:
            from bc2rl.policy.evaluation import DEMO_DRAW_STRIDE, demo_draw_seed

            if self.demos > DEMO_DRAW_STRIDE:
                raise ValueError(f"--demos {self.demos}: a seed's own draw holds at most {DEMO_DRAW_STRIDE} episodes; "
                                 "pass --demo-draw fixed for more")
            demo_draw_seed(self.seeds - 1)
        if self.heldout_episodes < 1 or self.eval_episodes < 1:
            raise ValueError("--heldout-episodes and --eval-episodes must be positive")
        from bc2rl.bc.trainer import CLASS_WEIGHTINGS, LOSSES

        if self.bc_class_weighting not in CLASS_WEIGHTINGS:
            raise ValueError(f"unknown --bc-class-weighting {self.bc_class_weighting!r}: choose {', '.join(CLASS_WEIGHTINGS)}")
        if self.bc_loss is not None and self.bc_loss not in LOSSES:
            raise ValueError(f"unknown --bc-loss {self.bc_loss!r}: choose {' or '.join(LOSSES)}")
        if self.bc_val_fraction is not None and not 0 <= self.bc_val_fraction <= 0.9:
            raise ValueError(f"--bc-val-fraction {self.bc_val_fraction} is outside [0, 0.9]")
        check_env_options(self.task, self.env_options())  # before compare.json, the dataset or any run
        try:
            check_backend(self.backend, self.ray_address)
        except BackendError as e:
            raise ValueError(str(e)) from None
        from bc2rl.rl.exploration import ExplorationError, curriculum_of
        from bc2rl.rl.offpolicy import FROM_BC, OffPolicyError, resolve_offpolicy, starts_from_bc
        from bc2rl.rl.ppo import Stabilisers
        from bc2rl.rl.training import JSRL_DEFAULTS

        unknown = sorted(set(self.curriculum) - set(JSRL_DEFAULTS))
        if unknown:
            raise ValueError(f"unknown curriculum settings {unknown}: choose from {', '.join(JSRL_DEFAULTS)}")
        try:
            curriculum_of(self.curriculum)
        except ExplorationError as e:
            raise ValueError(str(e)) from None
        unknown = sorted(set(self.offpolicy) - set(OFFPOLICY_METHODS.values()))
        if unknown:
            raise ValueError(f"--offpolicy-kwargs: {', '.join(unknown)} is no off-policy algorithm: give "
                             f"{' or '.join(OFFPOLICY_METHODS.values())} as keys")
        try:
            for algo, overrides in self.offpolicy.items():
                resolved = resolve_offpolicy(algo, overrides, self.env_kwargs)
                method = next(m for m, a in OFFPOLICY_METHODS.items() if a == algo)
                if method in self.methods and starts_from_bc(algo, resolved) and "bc" not in self.methods:
                    raise ValueError(f"--offpolicy-kwargs: {FROM_BC[algo]} starts {method} from BC's runs: add bc "
                                     "to --methods")
        except OffPolicyError as e:
            raise ValueError(f"--offpolicy-kwargs: {e}") from None
        from bc2rl.rl.training import RunError, resolve_ppo

        try:
            resolve_ppo(self.preset, self.ppo)
        except RunError as e:
            raise ValueError(f"--ppo-kwargs: {e}") from None
        try:
            Stabilisers(**self.stabilisers)
        except TypeError as e:
            raise ValueError(f"unknown stabiliser ({e})") from None
        # only the stabilisers that differ from none are kept (and no BC term's settings without the
        # term): compare.json records them, and a resume given a default explicitly is the same compare
        unchanged = {f.name: f.default for f in fields(Stabilisers)}
        self.stabilisers = {k: v for k, v in self.stabilisers.items() if v != unchanged[k] and not (
            k.startswith("bc_reg_") and not self.stabilisers.get("bc_reg_weight", 0))}

    def env_options(self) -> dict:
        """The env kwargs every run of this compare uses: the variant's, updated by ``env_kwargs``."""
        from bc2rl.envs import get_task

        return {**get_task(self.task).env_kwargs(self.variant), **self.env_kwargs}

    @property
    def mode(self) -> str:
        return "deterministic" if self.eval_deterministic else "stochastic"

    @property
    def uses_demos(self) -> bool:
        return "bc" in self.methods or bool(set(self.methods) & (set(LEROBOT_METHODS) | set(OFFPOLICY_METHODS)))

    def dataset(self, out: Path, seed: int) -> Path:
        """Where seed ``seed``'s demonstrations are: its own draw's, or the one set every seed shares."""
        return out / f"seed_{seed}" / "dataset" if self.demo_draw == "per-seed" else out / "dataset"

    def record_demos(self, out: Path, seed: int) -> Path:
        """Record (or reuse) seed ``seed``'s demonstrations: ``demos`` expert episodes from its draw's first
        seed (bc2rl.policy.evaluation.demo_draw_seed), or from seed 0 for the fixed draw."""
        from bc2rl.experiments.demos import record_demos
        from bc2rl.policy.evaluation import demo_draw_seed

        first = demo_draw_seed(seed) if self.demo_draw == "per-seed" else 0
        return record_demos(self.task, self.env_options(), self.dataset(out, seed), self.demos, seed=first,
                            noise=self.demo_noise, style=self.demo_style)


def _done(folder: Path) -> dict | None:
    path = folder / "done.json"
    return json.loads(path.read_text()) if path.exists() else None


def _trained(method: str) -> bool:
    """Whether a method trains with RL (a run folder with curve, checkpoints and models)."""
    return method not in ("bc", "expert", *LEROBOT_METHODS)


def _complete(done: dict | None, method: str) -> bool:
    """Whether a run's done.json holds everything this version measures (a trained run's best checkpoint)."""
    return done is not None and (not _trained(method) or "best_checkpoint" in done)


def _mark_done(folder: Path, result: dict) -> None:
    tmp = folder / "done.json.tmp"
    tmp.write_text(json.dumps(result, indent=1))
    os.replace(tmp, folder / "done.json")


def exploration_options(cfg: CompareConfig, method: str) -> dict:
    """The RunConfig fields of an exploration method (``demo_resets`` or ``jsrl``: its curriculum); {} for others."""
    from bc2rl.rl.training import DEMO_RESETS_DEFAULTS, JSRL_DEFAULTS

    kind = EXPLORATION_METHODS.get(method)
    if kind is None:
        return {}
    defaults = DEMO_RESETS_DEFAULTS if kind == "demo_resets" else JSRL_DEFAULTS
    return {kind: {**defaults, **{k: v for k, v in cfg.curriculum.items() if k in defaults}}}


def ppo_run_config(cfg: CompareConfig, seed: int, env_kwargs: dict, init: str | None, stabilisers: dict,
                   timesteps: int | None = None, warm_start: dict | None = None, residual: dict | None = None,
                   demo_resets: dict | None = None, jsrl: dict | None = None):
    """The RunConfig of one PPO run of a compare (one env; the compare's budget, preset and evaluation)."""
    from bc2rl.rl.training import NO_WARM_START_PREP, RunConfig, resolve_ppo

    prep = dict(NO_WARM_START_PREP) if init is None else dict(cfg.warm_start if warm_start is None else warm_start)
    return RunConfig(task=cfg.task, timesteps=timesteps or cfg.timesteps, env_kwargs=env_kwargs, preset=cfg.preset,
                     ppo=resolve_ppo(cfg.preset, cfg.ppo), stabilisers=dict(stabilisers), warm_start=prep, init=init,
                     residual=residual, n_envs=1, seed=seed, eval_freq=cfg.eval_freq, eval_episodes=cfg.eval_episodes,
                     eval_deterministic=cfg.eval_deterministic, checkpoint_freq=10 ** 9, demo_resets=demo_resets,
                     jsrl=jsrl)


def residual_run_config(cfg: CompareConfig, method: str, seed: int, env_kwargs: dict, bc_run: Path):
    """The RunConfig of a residual method's run: over the expert or over the seed's BC run, the
    critic trained alone for the first ``cfg.residual["value_warmup"]`` steps."""
    from bc2rl.rl.training import NO_STABILISERS

    opts = dict(cfg.residual)
    stabilisers = {**NO_STABILISERS, "critic_warmup_steps": int(opts.pop("value_warmup", RESIDUAL_VALUE_WARMUP))}
    base = {"base": "expert"} if method == "residual_expert" else {"base": "bc", "init": str(bc_run)}
    return ppo_run_config(cfg, seed, env_kwargs, None, stabilisers, residual={**base, **opts})


def offpolicy_run_config(cfg: CompareConfig, method: str, seed: int, env_kwargs: dict, dataset: Path, bc_run: Path):
    """The RunConfig of an off-policy method's run: its algorithm's defaults (with the compare's
    ``offpolicy`` overrides) learning from the compare's demonstrations, one env; started from the
    seed's BC run ``bc_run`` where those settings ask for it."""
    from bc2rl.rl.offpolicy import resolve_offpolicy, starts_from_bc
    from bc2rl.rl.training import NO_STABILISERS, NO_WARM_START_PREP, RunConfig

    algo = OFFPOLICY_METHODS[method]
    params = resolve_offpolicy(algo, cfg.offpolicy.get(algo), env_kwargs)
    return RunConfig(task=cfg.task, timesteps=cfg.timesteps, env_kwargs=env_kwargs, stabilisers=dict(NO_STABILISERS),
                     warm_start=dict(NO_WARM_START_PREP), n_envs=1, seed=seed, eval_freq=cfg.eval_freq,
                     eval_episodes=cfg.eval_episodes, eval_deterministic=cfg.eval_deterministic, checkpoint_freq=10 ** 9,
                     algo=algo, offpolicy=params, demos=[str(dataset)],
                     init=str(bc_run) if starts_from_bc(algo, params) else None)


def bc_run_config(seed: int, epochs: int | None = None, **options):
    """The BCConfig of an experiment's BC run: BC's defaults (``epochs`` None: BC's default budget,
    :mod:`bc2rl.bc.budget`) but for ``options`` (BCConfig fields; None: BC's default), no evaluation
    of its own (the experiment evaluates)."""
    from bc2rl.bc.trainer import BCConfig

    cfg = BCConfig(seed=seed, eval_episodes=0, **{k: v for k, v in options.items() if v is not None})
    if epochs is not None:
        cfg.epochs = epochs
    return cfg


def bc_options(cfg: CompareConfig) -> dict:
    """The BCConfig fields a compare sets for its BC runs (None: BC's default)."""
    return {"class_weighting": cfg.bc_class_weighting, "loss": cfg.bc_loss, "val_fraction": cfg.bc_val_fraction}


def _curve_point(metrics: dict, steps: int = 0) -> dict:
    lo, hi = metrics["success_ci95"]
    return {"env_steps": steps, "success_rate": metrics["success_rate"], "success_low": lo, "success_high": hi,
            "mean_return": metrics["mean_return"], "mean_length": metrics["mean_length"]}


def run_method(method: str, cfg: CompareConfig, seed: int, dataset: Path, folder: Path, env_kwargs: dict) -> dict:
    """One method on one seed; returns {"curve": [...], "wall_time": s, "final": {mode: held-out metrics}}
    (BC and the expert: their curve is one point, on the curve episodes)."""
    from bc2rl.bc.trainer import load_bc, run_bc
    from bc2rl.envs import make_env
    from bc2rl.envs.experts import make_expert
    from bc2rl.policy.evaluation import CURVE_SEED_BASE, evaluate
    from bc2rl.rl.models import load_model
    from bc2rl.rl.training import NO_STABILISERS, STABILISED, run_training

    trained = _trained(method)
    done = _done(folder)
    if done is not None:
        if not _complete(done, method):  # finished by a version that did not measure it all
            done["best_checkpoint"] = _evaluate_best(folder, cfg, env_kwargs)
            _mark_done(folder, done)
        return done
    if not trained:
        if method == "bc":
            report = run_bc(dataset, cfg.task, folder, bc_run_config(seed, cfg.bc_epochs, **bc_options(cfg)),
                            overwrite=True, tensorboard=False)
            policy, env, wall = load_bc(folder)[0], make_env(cfg.task, **env_kwargs), report["train_seconds"]
        elif method in LEROBOT_METHODS:  # lerobot-train on the same demonstrations, then the same measurements
            from bc2rl.lerobot_env.train import train_policy

            wall = train_policy(dataset, folder / "train", LEROBOT_METHODS[method], seed,
                                cfg.lerobot.get(LEROBOT_METHODS[method]), overwrite=True)
            loaded = load_model(folder / "train", cfg.task)
            policy, env = loaded.policy, loaded.wrap(make_env(cfg.task, **env_kwargs))
        else:  # nothing to train: the same measurements of the scripted expert
            folder.mkdir(parents=True, exist_ok=True)
            env = make_env(cfg.task, **env_kwargs)
            policy, wall = make_expert(env), 0.0
        try:
            point = evaluate(policy, cfg.task, env_kwargs, cfg.eval_episodes, modes=(cfg.mode,), env=env,
                             seed=CURVE_SEED_BASE)
            modes = (cfg.mode,) if method in LEROBOT_METHODS else ("deterministic", "stochastic")  # it acts one way
            final = evaluate(policy, cfg.task, env_kwargs, cfg.heldout_episodes, modes=modes, env=env)
        finally:
            env.close()
        curve, extra = [_curve_point(point[cfg.mode])], {}
    else:
        if method in RESIDUAL_METHODS:
            run = residual_run_config(cfg, method, seed, env_kwargs, folder.parent / "bc")
        elif method in OFFPOLICY_METHODS:
            run = offpolicy_run_config(cfg, method, seed, env_kwargs, dataset, folder.parent / "bc")
        else:
            init = None if method == "ppo" else str(folder.parent / "bc")
            stabilisers = {"ppo": NO_STABILISERS, "bc_ppo_stab": STABILISED}.get(method, {**NO_STABILISERS, **cfg.stabilisers})
            run = ppo_run_config(cfg, seed, env_kwargs, init, stabilisers,  # the stabilisers are BC→PPO's
                                 **exploration_options(cfg, method))
        summary = run_training(run, folder, overwrite=True, progress_bar=False)
        loaded = load_model(folder, cfg.task)  # the final model of the algorithm config.json records
        curve, wall = summary["curve"], summary["wall_time"]
        final = evaluate(loaded.policy, cfg.task, env_kwargs, cfg.heldout_episodes, wrap=loaded.wrap)
        extra = {"gradient_steps": summary["gradient_steps"], "best_checkpoint": _evaluate_best(folder, cfg, env_kwargs)}
    result = {"curve": curve, "wall_time": wall, "final": final, **extra}
    _mark_done(folder, result)
    return result


def _evaluate_best(folder: Path, cfg: CompareConfig, env_kwargs: dict) -> dict:
    """The held-out success of a run's best curve checkpoint (SB3's best_model.zip, by mean curve
    return), beside its final model's: does training end where it was best?"""
    from bc2rl.policy.evaluation import evaluate
    from bc2rl.rl.models import load_model

    best = load_model(folder / "best_model.zip", cfg.task)
    return evaluate(best.policy, cfg.task, env_kwargs, cfg.heldout_episodes, modes=(cfg.mode,), wrap=best.wrap)


def run_seed(cfg: CompareConfig, seed: int, out: Path) -> dict:
    """Every method of ``cfg`` on one seed (BC first: the warm starts need it): one compare job."""
    env_kwargs = cfg.env_options()
    order = sorted(cfg.methods, key=lambda m: (m != "bc", METHODS.index(m)))  # BC first: others start from it
    return {m: run_method(m, cfg, seed, cfg.dataset(out, seed), out / f"seed_{seed}" / m, env_kwargs) for m in order}


def steps_to(curve: list[dict], threshold: float) -> float | None:
    """First evaluated env step with success ≥ threshold (0 if the start is above), or None."""
    for row in curve:
        if row["success_rate"] >= threshold - 1e-9:
            return float(row["env_steps"])
    return None


def summarise(per_seed: dict[int, dict], cfg: CompareConfig) -> dict:
    """Per-method figures over seeds (the ones the markdown table prints), and the probability
    that BC→PPO's held-out success exceeds PPO from scratch's."""
    from bc2rl.experiments.stats import iqm_interval, probability_of_improvement

    seeds = sorted(per_seed)
    methods = [m for m in METHODS if all(m in per_seed[s] for s in seeds)]
    out: dict = {}
    for method in methods:
        runs = [per_seed[s][method] for s in seeds]
        curves = [r["curve"] for r in runs]
        entry: dict = {"label": LABELS[method], "seeds": len(runs)}
        for thr in THRESHOLDS:
            steps = [steps_to(c, thr) for c in curves]
            reached = [x for x in steps if x is not None]
            entry[f"steps_to_{int(thr * 100)}"] = {"per_seed": steps, "reached": len(reached),
                                                  "mean": float(np.mean(reached)) if reached else None}
        finals = [r["final"][cfg.mode] for r in runs]
        wins = sum(int(round(f["success_rate"] * f["episodes"])) for f in finals)
        episodes = sum(f["episodes"] for f in finals)
        per_seed_rates = [f["success_rate"] for f in finals]
        entry["heldout"] = {"mode": cfg.mode, "episodes_per_seed": finals[0]["episodes"],
                            "first_seed": finals[0].get("first_seed"),
                            "distinct_configurations": finals[0].get("distinct_configurations"),
                            "per_seed": per_seed_rates, "mean": float(np.mean(per_seed_rates)),
                            "pooled": {"successes": wins, "episodes": episodes, "rate": wins / episodes,
                                       "ci95": list(wilson_interval(wins, episodes))},
                            "iqm": iqm_interval(per_seed_rates)}
        if all("best_checkpoint" in r for r in runs):  # held-out, the curve's best model beside the final one
            best = [r["best_checkpoint"][cfg.mode]["success_rate"] for r in runs]
            entry["best_checkpoint"] = {"per_seed": best, "iqm": iqm_interval(best),
                                        "final_minus_best": [f - b for f, b in zip(per_seed_rates, best)]}
        entry["start_success"] = {"mean": float(np.mean([c[0]["success_rate"] for c in curves]))}
        entry["lowest_success"] = {"per_seed": [min(r["success_rate"] for r in c) for c in curves]}
        base = BASE_OF.get(method)
        if base in methods:
            drops = [per_seed[s][base]["curve"][0]["success_rate"] - low
                     for s, low in zip(seeds, entry["lowest_success"]["per_seed"])]
            entry["worst_drop_below_base"] = {"base": base, "per_seed": drops, "max": float(max(drops))}
        entry["wall_time"] = {"mean": float(np.mean([r["wall_time"] for r in runs]))}
        if all("gradient_steps" in r for r in runs):
            entry["gradient_steps"] = {"mean": float(np.mean([r["gradient_steps"] for r in runs]))}
        timed = [f["policy_ms_per_step"] for f in finals if "policy_ms_per_step" in f]
        entry["policy_ms_per_step"] = {"mean": float(np.mean(timed))} if timed else None
        out[method] = entry
    comparisons = {}
    for method in (m for m in BASE_OF if m in out):
        for other in ("ppo", BASE_OF[method]):
            if other in out:
                comparisons[f"{method}>{other}"] = probability_of_improvement(out[method]["heldout"]["per_seed"],
                                                                            out[other]["heldout"]["per_seed"])
    return {"methods": out, "probability_of_improvement": comparisons}


def _fmt_steps(v: dict) -> str:
    n = len(v["per_seed"])
    if v["reached"] == 0:
        return "not reached"
    text = f"{v['mean']:,.0f}"
    return text if v["reached"] == n else f"{text} ({v['reached']}/{n} seeds; others not reached)"


def fmt_interval(rate: float, ci: list[float]) -> str:
    """A rate with its 95 % interval: ``91.2% [82.5%, 93.5%]``."""
    return f"{rate:.1%} [{ci[0]:.1%}, {ci[1]:.1%}]"


def describe_demos(cfg: CompareConfig) -> str:
    """The demonstrations and BC's training, in words ("20 expert demonstrations, BC to early stopping")."""
    who = f"{cfg.demos} {'human-like ' if cfg.demo_style == 'human' else ''}expert demonstrations"
    if cfg.demo_noise:
        who += f" with {cfg.demo_noise:.0%} random actions"
    who += " (each seed its own)" if cfg.demo_draw == "per-seed" else " (one set for every seed)"
    if "bc" not in cfg.methods:
        return who
    if cfg.bc_epochs is None:
        return f"{who}, BC to early stopping"
    return f"{who}, BC for {cfg.bc_epochs} epoch{'s' if cfg.bc_epochs != 1 else ''}"


def describe(cfg: CompareConfig, summary: dict) -> str:
    """One sentence: what was compared, on what, and how it was measured."""
    first = next(iter(summary["methods"].values()))
    h = first["heldout"]
    options = f" with {json.dumps(cfg.env_kwargs)}" if cfg.env_kwargs else ""
    demos = f"{describe_demos(cfg)}, " if cfg.uses_demos else ""
    configs = f" ({h['distinct_configurations']:,} distinct initial configurations)" if h.get("distinct_configurations") else ""
    learners = set(cfg.methods) - {"bc", "expert", *LEROBOT_METHODS}
    ppo = (f"{cfg.timesteps:,} {'PPO ' if not learners & set(OFFPOLICY_METHODS) else ''}env steps, " if learners else "")
    lerobot = [LABELS[m] for m in cfg.methods if m in LEROBOT_METHODS]
    demos += f"{' and '.join(lerobot)} trained by lerobot-train on them, " if lerobot else ""
    preset = f"preset `{cfg.preset}`" + (f" with {json.dumps(cfg.ppo)}" if cfg.ppo else "")
    return (f"**{cfg.task}**, {cfg.variant} variant{options}: {first['seeds']} seeds, {ppo}"
            f"{demos}{preset}; curves: {cfg.eval_episodes} {cfg.mode} episodes every {cfg.eval_freq:,} "
            f"steps; held out: {h['episodes_per_seed']} {cfg.mode} episodes per seed from seed {h['first_seed']:,}{configs}.")


def markdown_table(summary: dict, cfg: CompareConfig) -> str:
    lines = [describe(cfg, summary), "",
             "| method | steps to 90 % | steps to 95 % | held-out success, IQM over seeds [95 % CI] "
             "| held-out success, all episodes [95 % CI] | worst drop below its base (curve) | training wall time, s "
             "| policy time per step, ms |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for method, e in summary["methods"].items():
        h = e["heldout"]
        drop = f"{e['worst_drop_below_base']['max'] * 100:.0f} points" if "worst_drop_below_base" in e else "–"
        timed = e.get("policy_ms_per_step")
        per_step = f"{timed['mean']:.2f}" if timed else "–"
        lines.append(f"| {e['label']} | {_fmt_steps(e['steps_to_90'])} | {_fmt_steps(e['steps_to_95'])} "
                     f"| {fmt_interval(h['iqm']['iqm'], h['iqm']['ci95'])} "
                     f"| {fmt_interval(h['pooled']['rate'], h['pooled']['ci95'])} ({h['pooled']['episodes']:,} episodes) "
                     f"| {drop} | {e['wall_time']['mean']:.0f} | {per_step} |")
    for key, p in summary["probability_of_improvement"].items():
        warm, base = key.split(">")
        lines += ["", f"Probability that {LABELS[warm]} ends above {LABELS[base]} (held-out success, over seeds): "
                      f"{p['probability']:.2f} [{p['ci95'][0]:.2f}, {p['ci95'][1]:.2f}]."]
    return "\n".join(lines) + "\n"


def _config_record(cfg: CompareConfig) -> dict:
    record = {k: v for k, v in asdict(cfg).items() if k not in ("workers", "backend", "ray_address")}
    record["env_options"] = cfg.env_options()  # what the runs get: a variant's defaults may change between versions
    return json.loads(json.dumps(record))  # as compare.json holds it (tuples become lists)


def env_default(option: str):
    """The value a task env takes for ``option`` when it is not given."""
    import inspect

    from bc2rl.envs.valve_env import ValveEnv

    parameter = inspect.signature(ValveEnv.__init__).parameters.get(option)
    return None if parameter is None else parameter.default


def _recorded_env_options(theirs: dict, out: Path) -> dict | None:
    """The env options a compare's runs used: as its compare.json records them, or (a compare written
    before it did) as its first finished run's config records them; None if nothing ran yet."""
    if "env_options" in theirs:
        return theirs["env_options"]
    for path in sorted(out.glob("seed_*/*/config.json")) + sorted(out.glob("seed_*/*/bc_meta.json")):
        recorded = json.loads(path.read_text()).get("env_kwargs")
        if recorded is not None:
            return recorded
    return None


#: Settings only some methods use: a compare whose finished runs used none of those methods may
#: be resumed with other values for them.
BC_SETTINGS = ("bc_epochs", "bc_class_weighting", "bc_loss", "bc_val_fraction")
DEMO_SETTINGS = ("demos", "demo_noise", "demo_style", "demo_draw", *BC_SETTINGS)
WARM_SETTINGS = ("warm_start", "stabilisers")
RESIDUAL_SETTINGS = ("residual",)
LEROBOT_SETTINGS = ("lerobot",)
CURRICULUM_SETTINGS = ("curriculum",)
OFFPOLICY_SETTINGS = ("offpolicy",)
PPO_SETTINGS = ("ppo",)
#: The methods that train with PPO (their hyper-parameters: the preset and ``ppo``).
PPO_METHODS = ("ppo", *WARM_METHODS, *RESIDUAL_METHODS)


def _offpolicy_changes(cfg: CompareConfig, out: Path) -> list[str] | None:
    """How the off-policy settings ``cfg`` asks for differ from those the compare's runs used (each
    method's first run's config.json); None if no off-policy run started."""
    from bc2rl.rl.offpolicy import recorded_offpolicy, resolve_offpolicy

    changes, started = [], False
    for method, algo in OFFPOLICY_METHODS.items():
        for path in sorted(out.glob(f"seed_*/{method}/config.json"))[:1]:
            started = True
            used = recorded_offpolicy(algo, json.loads(path.read_text())["offpolicy"])
            changes += [f"{algo} {k}: {used.get(k)} there, {v} asked"
                        for k, v in resolve_offpolicy(algo, cfg.offpolicy.get(algo), cfg.env_kwargs).items()
                        if used.get(k) != v]
    return changes if started else None


def check_resumable(cfg: CompareConfig, out: Path) -> dict:
    """The compare.json to write, or a ValueError if ``out`` holds a compare with other settings
    (other than those no run of it used: a PPO-from-scratch-only compare used no demonstrations)."""
    mine = _config_record(cfg)
    path = out / "compare.json"
    if path.exists():
        theirs = json.loads(path.read_text())
        ran = set(theirs.get("methods", METHODS))
        unused = set(RESUMABLE_CHANGES)
        if "bc" not in ran and not ran & (set(LEROBOT_METHODS) | set(OFFPOLICY_METHODS)):
            unused |= set(DEMO_SETTINGS)
        if not ran & set(LEROBOT_METHODS):
            unused |= set(LEROBOT_SETTINGS)
        if not ran & set(WARM_METHODS):
            unused |= set(WARM_SETTINGS)
        if not ran & set(RESIDUAL_METHODS):
            unused |= set(RESIDUAL_SETTINGS)
        if not ran & set(EXPLORATION_METHODS):
            unused |= set(CURRICULUM_SETTINGS)
        if not ran & set(OFFPOLICY_METHODS):
            unused |= set(OFFPOLICY_SETTINGS)
        if not ran & set(PPO_METHODS):
            unused |= set(PPO_SETTINGS)
        if any(out.glob("seed_*/bc/bc_meta.json")):
            unused |= set(BC_SETTINGS)  # judged from the BC runs themselves (check_bc_runs)
        other = _offpolicy_changes(cfg, out)
        if other is not None:  # judged from the runs' own settings: a default may have changed since they ran
            unused.add("offpolicy")
            if other:
                raise ValueError(f"{out} holds off-policy runs made with other settings ({'; '.join(other)}): pass "
                                 "them in --offpolicy-kwargs to resume, or another --out")
        if _bc_term_unused(theirs.get("stabilisers", {}), mine["stabilisers"], out, cfg.seeds):
            unused.add("stabilisers")
        # a setting older compares did not record: today's default, but for the stabilisers, which
        # BC→PPO had none of before compare.json recorded them, and the demonstrations, which every seed shared
        defaults = {**_config_record(CompareConfig(task=cfg.task)), "stabilisers": {}, "demo_draw": "fixed"}
        # the env options are compared as the runs got them, however they were asked for (variant and --env-kwargs)
        diff = sorted(k for k in mine if k not in unused and k not in ("env_kwargs", "env_options")
                      and theirs.get(k, defaults[k]) != mine[k])
        if diff:
            said = ", ".join(f"{k}: {theirs.get(k, defaults[k])} there, {mine[k]} asked" if isinstance(mine[k], dict)
                             else k for k in diff)  # a dict's keys are its options: show them
            raise ValueError(f"{out} holds a compare with other settings ({said}): "
                             f"pass the same settings to resume, or another --out")
        recorded = _recorded_env_options(theirs, out)
        now = mine["env_options"]
        changed = [] if recorded is None else sorted(  # an option not given is the env's default
            k for k in set(recorded) | set(now) if recorded.get(k, env_default(k)) != now.get(k, env_default(k)))
        if changed:
            given = {k: recorded[k] if k in recorded else env_default(k) for k in changed}
            raise ValueError(f"{out} holds runs made with other env options ({', '.join(changed)}; a variant's "
                             f"defaults may have changed since): pass --env-kwargs '{json.dumps(given)}' to resume "
                             "them, or another --out")
    return mine


def _bc_term_unused(theirs: dict, mine: dict, out: Path, seeds: int) -> bool:
    """Whether two stabiliser settings differ only in a BC term that no BC→PPO run of ``out`` runs:
    both put it only over unfinished BC runs (``bc_reg_when`` unfinished) and every seed's BC run
    finished (bc2rl.bc.trainer.finished_training), so its weight or schedule changes nothing."""
    def rest(s: dict) -> dict:
        return {k: v for k, v in s.items() if not k.startswith("bc_reg_")}

    if rest(theirs) != rest(mine) or {theirs.get("bc_reg_when"), mine.get("bc_reg_when")} != {"unfinished"}:
        return False
    from bc2rl.bc.trainer import finished_training

    metas = [out / f"seed_{s}" / "bc" / "bc_meta.json" for s in range(seeds)]
    return all(m.exists() and finished_training(json.loads(m.read_text()))[0] for m in metas)


def _bc_training(config: dict, episodes: int) -> tuple:
    """What decides how a BC run of ``episodes`` demonstrations trained, from its recorded BCConfig
    fields: the epoch budget, how many episodes it validated on, and the optimiser's settings. Runs
    from before the default budget (bc2rl.bc.budget) recorded no ``min_val_episodes``: they allowed
    a 1-episode split."""
    from bc2rl.bc.budget import split_episodes

    c = {"min_steps": None, "min_val_episodes": 1, "class_weighting": "none", **config}
    val = int(split_episodes(np.arange(episodes), c["val_fraction"], 0, c["min_val_episodes"])[1].sum())
    budget = f"at most {c['epochs']} epochs" if c["epochs"] is not None else f"BC's default budget ({c['min_steps']:,} steps)"
    return (budget, f"{val} validation episode{'' if val == 1 else 's'}",
            *(c.get(k) for k in ("patience", "batch_size", "learning_rate", "loss")), f"class weighting {c['class_weighting']}")


def check_bc_runs(cfg: CompareConfig, out: Path) -> None:
    """Refuse to resume BC runs that trained otherwise than this compare's BC would (one line): a
    resumed BC→PPO would start from them."""
    metas = sorted(out.glob("seed_*/bc/bc_meta.json"))
    if not metas or "bc" not in cfg.methods:
        return
    theirs = _bc_training(json.loads(metas[0].read_text())["config"], cfg.demos)
    mine = _bc_training(asdict(bc_run_config(0, cfg.bc_epochs, **bc_options(cfg))), cfg.demos)
    differ = "; ".join(f"{a}, not {b}" for a, b in zip(theirs, mine, strict=True) if a != b)
    if not differ:
        return
    fix = "another --out, or resume it with the bc2rl version that trained them"
    epochs = theirs[0].removeprefix("at most ").removesuffix(" epochs")
    same = asdict(bc_run_config(0, int(epochs), **bc_options(cfg))) if epochs.isdigit() else None
    if same is not None and _bc_training(same, cfg.demos) == theirs:
        fix = f"--bc-epochs {epochs} to resume them, or another --out"
    raise ValueError(f"{out} holds BC runs trained otherwise ({differ}; BC's defaults may have changed since): pass {fix}")


def run_compare(cfg: CompareConfig, out: Path | str, on_seed_done=None) -> dict:
    """Run (or resume) a comparison and write results.json, results.md and curves.png."""
    from bc2rl.envs import get_task
    from bc2rl.experiments.plots import plot_curves

    out = Path(out)
    env_kwargs = cfg.env_options()
    if cfg.eval_deterministic is None:
        cfg.eval_deterministic = get_task(cfg.task).evaluates_greedily(env_kwargs)
    out.mkdir(parents=True, exist_ok=True)
    mine = check_resumable(cfg, out)
    check_bc_runs(cfg, out)  # before compare.json is rewritten
    (out / "compare.json").write_text(json.dumps(mine, indent=1))
    seeds = list(range(cfg.seeds))
    owners = {cfg.dataset(out, s): s for s in seeds}  # each dataset once: the fixed draw's is every seed's
    datasets = [cfg.record_demos(out, s) for s in owners.values()] if cfg.uses_demos else []
    if set(cfg.methods) & set(LEROBOT_METHODS):  # before any job: a dataset LeRobot cannot train on fails them all
        from bc2rl.lerobot_env.train import LeRobotTrainError, check_trainable

        try:
            for dataset in datasets:
                check_trainable(dataset)
        except LeRobotTrainError as e:
            raise ValueError(str(e)) from None
    per_seed: dict[int, dict] = {}
    for s in seeds:  # a seed whose runs are all done is read back, not submitted again
        runs = {m: _done(out / f"seed_{s}" / m) for m in cfg.methods}
        if all(_complete(r, m) for m, r in runs.items()):
            per_seed[s] = runs
            if on_seed_done:
                on_seed_done(s)
    todo = [s for s in seeds if s not in per_seed]

    def finished(job) -> None:
        per_seed[todo[job.index]] = job.value
        if on_seed_done:
            on_seed_done(todo[job.index])

    ran = run_jobs(run_seed, [(cfg, s, out) for s in todo], backend=cfg.backend,
                   workers=cfg.workers or max(1, min(len(todo), os.cpu_count() or 1)),
                   address=cfg.ray_address, on_done=finished)
    jobs = {"backend": cfg.backend, "submitted": todo, "nodes": {str(todo[j.index]): j.node for j in ran}}
    per_seed = dict(sorted(per_seed.items()))
    summary = summarise(per_seed, cfg)
    results = {"config": mine, **summary, "curves": {str(s): per_seed[s] for s in seeds}, "jobs": jobs}
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "results.md").write_text(markdown_table(summary, cfg))
    options = "".join(f", {k}={v}" for k, v in cfg.env_kwargs.items())  # what --env-kwargs changed
    title = (f"{cfg.task} ({cfg.variant}{options}): {cfg.mode} success on the curve episodes, "
             f"{'IQM' if len(seeds) > 1 else 'one seed'} over {len(seeds)} seed{'s' if len(seeds) > 1 else ''}")
    plot_curves(per_seed, {m: LABELS[m] for m in cfg.methods}, title, out / "curves.png")
    return results
