"""Training runs: PPO from scratch (``train``) or warm-started from a BC policy (``finetune``), and
the off-policy learners that keep the demonstrations (``finetune --algo dqn|sac``, :mod:`bc2rl.rl.offpolicy`).

A run folder holds ``config.json`` (the resolved configuration, ``algo`` among it), ``curve.csv`` (env
steps, success rate with its 95 % interval, mean return, mean length, wall time of every evaluation,
the first at step 0), ``progress.csv`` (what SB3 logs after each update: PPO's entropy, approx KL,
clip fraction, ...; DQN's TD and margin losses; SAC's actor and critic losses), ``best_model.zip``,
``start_model.zip`` (the policy before the first update, after any pre-training), the final model ``<algo>.zip`` (:func:`model_file`), ``checkpoints/`` and ``tensorboard/``; a run
with an exploration curriculum (``demo_resets`` or ``jsrl``, :mod:`bc2rl.rl.exploration`) also
``curriculum.json``, the schedule's state at its last change.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import CallbackList, CheckpointCallback, EvalCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import Logger, make_output_format
from stable_baselines3.common.monitor import Monitor
from stable_baselines3.common.utils import LinearSchedule
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from bc2rl.envs import get_task, make_env
from bc2rl.envs.options import check_env_options
from bc2rl.envs.rollout import wilson_interval
from bc2rl.policy.evaluation import CURVE_SEED_BASE, SeedCycle, curve_seeds
from bc2rl.policy.network import architecture, policy_kwargs
from bc2rl.rl.averaging import schedule_problem
from bc2rl.rl.exploration import (CurriculumCallback, DemoResets, ExplorationError, GuideRollIn, StageSchedule,
                                   curriculum_of, demonstration_episodes)
from bc2rl.rl.offpolicy import (ALGOS, FROM_BC, SELECTS, OffPolicyError, attach_demonstrations, build_offpolicy,
                                 check_action_space, load_from_bc, model_file, penalise_takeovers, resolve_offpolicy,
                                 selected_model, starts_from_bc)
from bc2rl.rl.ppo import Stabilisers, StepDecay, WarmStartPPO
from bc2rl.rl.residual import ResidualError, ResidualObservation, ResidualPolicy, ResidualSpec, base_size
from bc2rl.rl.resume import (RESUME_DIR, RESUME_SEED_OFFSET, ResumeError, ResumePoints, check_resumable, keep_log, load_point,
                             write_curve)

#: Hyper-parameter presets. ``thesis``: the thesis's PPO settings; ``default``: what measures best here
#: (docs/RESULTS.md). ``n_steps`` is per env. ``learning_rate_end``: the rate decays linearly to it by
#: the run's last env step (None: constant, resolved to the rate); ``average_last``: the final model
#: is the mean of the policy's weights over this last share of the run (0: off).
PPO_SCHEDULE = {"learning_rate_end": None, "average_last": 0.0}
PRESETS: dict[str, dict] = {
    "thesis": {"learning_rate": 0.01, "gamma": 0.99, "ent_coef": 0.001, "clip_range": 0.1, "clip_range_end": 0.01,
               "clip_decay_steps": 10_000, "n_epochs": 10, "batch_size": 512, "n_steps": 512, "gae_lambda": 0.95,
               "vf_coef": 0.5, "max_grad_norm": 0.5, **PPO_SCHEDULE},
    "default": {"learning_rate": 3e-4, "gamma": 0.99, "ent_coef": 0.0, "clip_range": 0.2, "clip_range_end": 0.2,
                "clip_decay_steps": 0, "n_epochs": 10, "batch_size": 128, "n_steps": 256, "gae_lambda": 0.95,
                "vf_coef": 0.5, "max_grad_norm": 0.5, **PPO_SCHEDULE},
}

#: The stabilised warm start that ``compare`` runs as "BC→PPO + stabilisers": critic warm-up 2,000
#: steps, actor learning-rate ramp 4,000, BC term of weight 1.0 decaying to 0 over 20,000.
STABILISED = {"critic_warmup_steps": 2_000, "actor_lr_ramp_steps": 4_000, "bc_reg_weight": 1.0, "bc_reg_steps": 20_000}
NO_STABILISERS = {k: 0 for k in STABILISED}
#: ``finetune``'s, ``compare``'s and ``pipeline``'s defaults for BC→PPO: over a BC policy whose
#: training was cut short while its loss still fell (e.g. ``--epochs 1``), BC's own loss on the
#: demonstrated actions (MSE, weight 5.0 decaying to 0 over 20,000 env steps) joins PPO's, so BC
#: keeps training while PPO learns (DAPG's demo term); over a finished BC policy, nothing. In the
#: demonstration matrix (5 seeds, docs/results/demo-quality.md) it took the 1-epoch policy to 90 % in 6,000
#: steps on every seed on reach random, ending at 96.0 % (weight 1.0: 6,000–10,000 steps and 92.2 %),
#: and in 3,600 on push random (weight 1.0: 4,800), where without it 1 seed of 5 got there in
#: 40,000 on reach; over a finished BC policy it holds PPO near BC while it lasts and measured no
#: better than the critic alone, hence ``unfinished``. A term toward the frozen BC policy's outputs
#: (the stabilised start's) once fell 37 points below BC.
STABILISER_DEFAULTS = {**NO_STABILISERS, "bc_reg_weight": 5.0, "bc_reg_steps": 20_000, "bc_reg_target": "demos",
                       "bc_reg_when": "unfinished"}

#: Preparations of the loaded BC policy before PPO starts (bc2rl.rl.warmstart): the logits tempered
#: to a mean entropy of ``target_entropy`` nats over the demonstration states (0: off), and the
#: critic regressed on the demonstrations' discounted returns for ``value_pretrain_epochs`` epochs.
NO_WARM_START_PREP = {"target_entropy": 0.0, "value_pretrain_epochs": 0}
#: ``finetune``'s, ``compare``'s and ``pipeline``'s defaults: the critic pre-trained, the logits as
#: cloned. On reach random (benchmarks/warm_start.py, 5 seeds) it raised the held-out IQM above
#: BC's and kept every curve within 2 points of BC; tempering up to 0.5 nats dipped 10–16 points
#: below BC, and sharpening to 0.05 nats measured within the critic alone's interval.
WARM_START_DEFAULTS = {"target_entropy": 0.0, "value_pretrain_epochs": 20}

CURVE_FIELDS = ("env_steps", "success_rate", "success_low", "success_high", "mean_return", "mean_length",
                "rollout_success_rate", "wall_time")


class RunError(Exception):
    """A run that cannot start as asked; the message says why and what to do."""


def resolve_ppo(preset: str, overrides: dict | None = None) -> dict:
    """A preset's hyper-parameters with the given (non-None) overrides applied, a constant rate's
    ``learning_rate_end`` resolved to the rate (so config.json says what the run used)."""
    if preset not in PRESETS:
        raise RunError(f"unknown preset {preset!r}: choose {' or '.join(PRESETS)}")
    ppo = dict(PRESETS[preset])
    unknown = set(overrides or {}) - set(ppo)
    if unknown:
        raise RunError(f"unknown hyper-parameters {sorted(unknown)}: choose from {', '.join(ppo)}")
    ppo.update({k: v for k, v in (overrides or {}).items() if v is not None})
    if ppo["learning_rate_end"] is None:
        ppo["learning_rate_end"] = ppo["learning_rate"]
    problem = schedule_problem(ppo["learning_rate"], ppo["learning_rate_end"], ppo["average_last"])
    if problem:
        raise RunError(problem)
    return ppo


@dataclass
class RunConfig:
    task: str
    timesteps: int
    env_kwargs: dict = field(default_factory=dict)
    preset: str = "default"
    ppo: dict = field(default_factory=lambda: resolve_ppo("default"))
    stabilisers: dict = field(default_factory=lambda: dict(NO_STABILISERS))
    warm_start: dict = field(default_factory=lambda: dict(WARM_START_DEFAULTS))
    init: str | None = None  # BC run folder
    residual: dict | None = None  # a residual run's base (bc2rl.rl.residual.ResidualSpec as a dict)
    n_envs: int = 2
    vec_env: str = "auto"  # auto (subproc when every env can have a core of its own) | dummy | subproc
    torch_threads: int | None = None  # torch's threads while training (None: 1 beside env subprocesses, else torch's default)
    init_threads: int | None = None  # torch's threads until PPO starts: init, warm start (None: the run's; see run_threads)
    seed: int = 0
    eval_freq: int = 2_000  # env steps between evaluations
    eval_episodes: int = 50  # curve episodes per evaluation
    eval_deterministic: bool | None = None  # None: the task's choice (TaskSpec.evaluates_greedily)
    checkpoint_freq: int = 20_000
    arch: dict = field(default_factory=architecture)
    algo: str = "ppo"  # ppo | dqn | sac (bc2rl.rl.offpolicy)
    offpolicy: dict | None = None  # dqn's or sac's hyper-parameters (bc2rl.rl.offpolicy.resolve_offpolicy); None: defaults
    demos: list[str] | None = None  # dqn/sac: the demonstration datasets (None: the init BC run's datasets)
    #: Training episodes from states along the BC run's demonstrations, moved back to the task's own
    #: starts as success rises (bc2rl.rl.exploration.Curriculum's fields); None: off.
    demo_resets: dict | None = None
    #: The BC policy acts for the first h steps of each training episode, h shrinking as success rises
    #: (Curriculum's fields and ``horizon``, None: the demonstrations' median length); None: off.
    jsrl: dict | None = None
    #: The model the run names, which its folder opens (:func:`selected_model`): ``final``, its last
    #: weights; ``best``, its curve's best checkpoint (``best_model.zip``: SB3's first best mean return
    #: on the curve's own seeds, never held-out ones).
    select: str = "final"


#: Defaults of the exploration curricula (``finetune --demo-resets`` / ``--jsrl`` and compare's methods).
DEMO_RESETS_DEFAULTS = {"stages": 5, "threshold": 0.6, "window": 20, "task_share": 0.1}
JSRL_DEFAULTS = {**DEMO_RESETS_DEFAULTS, "horizon": None}


#: The run's policy before its first RL update (after any pre-training on the demonstrations), which its
#: curve's first point measures: what fine-tuning must not fall below.
START_MODEL = "start_model.zip"


class CurveCallback(EvalCallback):
    """SB3's EvalCallback on a fixed set of episodes (the eval env restarts its seed list before
    each evaluation), with one more evaluation at step 0 and a row of ``curve.csv`` per evaluation.

    A stochastic evaluation draws from torch's generator seeded afresh (and restored after), so it
    is repeatable and leaves training's random stream as it was. ``rollout_success_rate`` is SB3's
    success rate over the last 100 training episodes (stochastic actions, training seeds).
    """

    def __init__(self, eval_env, curve_path: Path, **kwargs) -> None:
        super().__init__(eval_env, **kwargs)
        self.curve_path = Path(curve_path)
        self.t_start = time.perf_counter()
        self.rows: list[dict] = []
        self._resumed: dict | None = None

    def _on_training_start(self) -> None:
        super()._on_training_start()
        if self._resumed is not None:  # a resumed run: its curve so far, no second start
            write_curve(self.curve_path, CURVE_FIELDS, self.rows)
            self.t_start = time.perf_counter() - self._resumed["wall_time"]
            return
        with self.curve_path.open("w", newline="") as f:
            csv.writer(f).writerow(CURVE_FIELDS)
        self.t_start = time.perf_counter()
        self._on_step()  # n_calls == 0: evaluates the initial policy
        if self.best_model_save_path is not None:  # the start (after any pre-training), beside the best and the final
            self.model.save(Path(self.best_model_save_path) / START_MODEL)

    def resume_state(self) -> dict:
        """What a resumed run's curve needs (bc2rl.rl.resume)."""
        return {"rows": self.rows, "best_mean_reward": float(self.best_mean_reward),
                "last_mean_reward": float(self.last_mean_reward), "timesteps": [int(t) for t in self.evaluations_timesteps],
                "results": [[float(r) for r in rs] for rs in self.evaluations_results],
                "lengths": [[int(n) for n in ns] for ns in self.evaluations_length],
                "successes": [[bool(x) for x in xs] for xs in self.evaluations_successes],
                "wall_time": time.perf_counter() - self.t_start}

    def resume_from(self, state: dict) -> None:
        """Take a resume point's curve: its rows, SB3's evaluation logs and best mean return."""
        self._resumed = state
        self.rows = list(state["rows"])
        self.best_mean_reward, self.last_mean_reward = state["best_mean_reward"], state["last_mean_reward"]
        self.evaluations_timesteps, self.evaluations_results = list(state["timesteps"]), list(state["results"])
        self.evaluations_length, self.evaluations_successes = list(state["lengths"]), list(state["successes"])

    def _on_step(self) -> bool:
        if not (self.eval_freq > 0 and self.n_calls % self.eval_freq == 0):
            return True
        self.eval_env.env_method("restart")  # the same seeded episodes every time
        before = len(self.evaluations_timesteps)
        rng = th.get_rng_state()
        th.manual_seed(CURVE_SEED_BASE)
        try:
            keep_going = super()._on_step()
        finally:
            th.set_rng_state(rng)
        if len(self.evaluations_timesteps) > before:
            lengths = self.evaluations_length[-1]
            wins = int(np.sum(self._is_success_buffer))
            low, high = wilson_interval(wins, len(self._is_success_buffer))
            row = {"env_steps": self.num_timesteps,
                   "success_rate": wins / len(self._is_success_buffer) if self._is_success_buffer else 0.0,
                   "success_low": low, "success_high": high,
                   "mean_return": float(self.last_mean_reward), "mean_length": float(np.mean(lengths)),
                   "rollout_success_rate": float(np.mean(self.model.ep_success_buffer))
                   if len(self.model.ep_success_buffer) else float("nan"),
                   "wall_time": round(time.perf_counter() - self.t_start, 3)}
            self.rows.append(row)
            with self.curve_path.open("a", newline="") as f:
                csv.writer(f).writerow([row[k] for k in CURVE_FIELDS])
        return keep_going


def make_run_env(task: str, env_kwargs: dict, residual: dict | None = None, explore=None):
    """A run's env: the task's, with the base's output appended to its observations in a residual run;
    ``explore(env)`` wraps a training env in an exploration curriculum (never an evaluation env)."""
    env = make_env(task, **env_kwargs)
    if explore is not None:
        env = explore(env)
    return env if residual is None else ResidualObservation(env, ResidualSpec(**residual))


VEC_ENVS = ("auto", "dummy", "subproc")


def uses_subprocesses(vec_env: str, n_envs: int) -> bool:
    """Whether a run's envs step in subprocesses. ``auto``: only when each env can have a core of
    its own beside the learner's; with fewer cores, inter-process traffic costs more than the
    parallel stepping gains (docs/BENCHMARKS.md, "PPO training throughput")."""
    if vec_env == "auto":
        return 1 < n_envs < (os.cpu_count() or 1)
    return vec_env == "subproc"


def run_threads(cfg: RunConfig) -> int:
    """The torch threads a run trains on in this process: ``torch_threads``, else one beside env
    subprocesses (they need the cores), else torch's present count.

    The count changes what a run learns through what happens before PPO starts: the networks'
    orthogonal init and the warm start's critic regression sum in a thread-dependent order (by up
    to 2e-6), and PPO's updates turn that into another run. PPO's own updates came out the same to
    the bit on one and two threads (30 updates of the default preset, from scratch and warm
    started). So ``init_threads`` set to this count in the caller makes a run trained on one
    thread in another process (the pipeline's parallel stages) learn what it would have here."""
    if cfg.torch_threads or uses_subprocesses(cfg.vec_env, cfg.n_envs):
        return cfg.torch_threads or 1
    return th.get_num_threads()


def _vec_env(cfg: RunConfig, n_envs: int, seed: int, explore=None):
    subproc = uses_subprocesses(cfg.vec_env, n_envs)
    cls = SubprocVecEnv if subproc else DummyVecEnv
    return make_vec_env(make_run_env, n_envs=n_envs, seed=seed, vec_env_cls=cls,
                        env_kwargs={"task": cfg.task, "env_kwargs": cfg.env_kwargs, "residual": cfg.residual,
                                    "explore": explore})


@dataclass
class Exploration:
    """A run's exploration curriculum, resolved: which (``demo_resets`` or ``jsrl``), its
    curriculum, and what its wrapper needs (the demonstrations' episodes, or the guide and its horizon)."""

    kind: str
    options: dict
    episodes: list | None = None
    guide: str | None = None
    horizon: int | None = None

    def __call__(self, env):
        """Wrap a training env."""
        curriculum = curriculum_of(self.options)
        if self.kind == "demo_resets":
            return DemoResets(env, self.episodes, curriculum)
        return GuideRollIn(env, self.guide, self.horizon, curriculum)

    def report(self) -> dict:
        """What config.json records of it."""
        out = {"kind": self.kind, **self.options}
        if self.episodes is not None:
            out["demonstrations"] = len(self.episodes)
            out["demonstration_lengths"] = [len(e.actions) for e in self.episodes]
        if self.horizon is not None:
            out["horizon"] = self.horizon
        return out


def resolve_exploration(cfg: RunConfig, demos) -> Exploration | None:
    """The run's exploration curriculum, checked, or None; a :class:`RunError` in one line for a
    combination that cannot run (before anything is written). ``demos``: the BC run's
    demonstrations (bc2rl.bc.trainer.Demonstrations) or None if they cannot be read."""
    if cfg.demo_resets is None and cfg.jsrl is None:
        return None
    if cfg.demo_resets is not None and cfg.jsrl is not None:
        raise RunError("--demo-resets and --jsrl are two curricula over the episodes' start: choose one")
    kind = "demo_resets" if cfg.demo_resets is not None else "jsrl"
    flag = "--demo-resets" if kind == "demo_resets" else "--jsrl"
    if cfg.residual is not None:
        raise RunError(f"{flag} runs on a warm-started BC→PPO run (--init without --residual), not on a residual "
                       f"one: drop {flag} or --residual")
    if cfg.init is None:
        raise RunError(f"{flag} needs --init, the BC run whose {'demonstrations' if kind == 'demo_resets' else 'policy'} "
                       "it starts from")
    defaults = DEMO_RESETS_DEFAULTS if kind == "demo_resets" else JSRL_DEFAULTS
    given = cfg.demo_resets if kind == "demo_resets" else cfg.jsrl
    options = {**defaults, **given}
    allowed = set(defaults)
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise RunError(f"unknown {flag} settings {unknown}: choose from {', '.join(sorted(allowed))}")
    try:
        curriculum_of(options)
    except ExplorationError as e:
        raise RunError(f"{flag}: {e}") from None
    from bc2rl.bc.trainer import BCError, load_bc

    try:
        meta = load_bc(cfg.init)[1]
    except BCError as e:
        raise RunError(str(e)) from None
    if kind == "demo_resets":
        env = make_env(cfg.task, **cfg.env_kwargs)
        try:
            episodes = demonstration_episodes(meta, env)
        except ExplorationError as e:
            raise RunError(str(e)) from None
        finally:
            env.close()
        cfg.demo_resets = options  # config.json records the settings the run used
        return Exploration(kind, options, episodes=episodes)
    horizon = options.get("horizon")
    if horizon is None:
        if demos is None:
            raise RunError("the BC run's dataset cannot be read to size the guide's roll-in: pass --jsrl-horizon STEPS")
        horizon = int(np.median(np.bincount(demos.episodes)[np.unique(demos.episodes)]))
    if int(horizon) != horizon or horizon < 1:
        raise RunError(f"--jsrl-horizon must be a positive number of steps, not {horizon}")
    cfg.jsrl = {**options, "horizon": int(horizon)}
    return Exploration(kind, cfg.jsrl, guide=str(cfg.init), horizon=int(horizon))


def _eval_vec_env(cfg: RunConfig):
    """One env playing the curve's episodes (:func:`~bc2rl.policy.evaluation.curve_seeds`) in order.

    Built without ``make_vec_env``: that seeds the vec env (randomly when given no seed), and the
    first reset would then play that seed instead of the curve's first episode."""
    seeds = curve_seeds(cfg.eval_episodes)
    return DummyVecEnv([lambda: Monitor(SeedCycle(make_run_env(cfg.task, cfg.env_kwargs, cfg.residual), seeds))])


def build_model(cfg: RunConfig, env, demo_obs=None, demo_targets=None, demo_weights=None) -> WarmStartPPO:
    """The PPO (with stabilisers) a run configuration asks for."""
    ppo = cfg.ppo
    policy, kwargs = "MlpPolicy", policy_kwargs(cfg.arch)
    if cfg.residual is not None:
        spec = ResidualSpec(**cfg.residual)
        box = isinstance(env.action_space, spaces.Box)
        policy = ResidualPolicy
        kwargs = {**policy_kwargs(cfg.arch, log_std_init=math.log(spec.std) if box else 0.0),
                  "base_size": base_size(env.action_space), "temperature": spec.temperature}
    clip = (StepDecay(ppo["clip_range"], ppo["clip_range_end"], ppo["clip_decay_steps"], cfg.timesteps)
            if ppo["clip_decay_steps"] > 0 else ppo["clip_range"])
    rate, end = ppo["learning_rate"], ppo["learning_rate_end"]  # resolve_ppo's: a constant rate's end is the rate
    lr = rate if end == rate else LinearSchedule(rate, end, 1.0)
    return WarmStartPPO(
        policy, env, learning_rate=lr, n_steps=ppo["n_steps"], batch_size=ppo["batch_size"],
        n_epochs=ppo["n_epochs"], gamma=ppo["gamma"], gae_lambda=ppo["gae_lambda"], clip_range=clip,
        ent_coef=ppo["ent_coef"], vf_coef=ppo["vf_coef"], max_grad_norm=ppo["max_grad_norm"],
        policy_kwargs=kwargs, seed=cfg.seed, device="cpu", verbose=0,
        stabilisers=Stabilisers(**cfg.stabilisers), average_last=ppo["average_last"],
        demo_obs=demo_obs, demo_targets=demo_targets, demo_weights=demo_weights,
    )


def prepare_out(out: Path, overwrite: bool) -> None:
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            raise RunError(f"{out} already exists: pass --overwrite to replace it or choose another --out")
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


def warm_start_inputs(cfg: RunConfig):
    """(BC policy, its meta, probe observations, the BC term's targets on them, the demonstrations
    or None) for ``cfg.init``: the targets are the BC policy's outputs, or with ``bc_reg_target``
    ``demos`` the demonstrated actions."""
    from bc2rl.bc.trainer import BCError, load_bc, load_bc_demonstrations
    from bc2rl.policy.network import action_targets, demonstrated_targets

    try:
        bc_policy, meta = load_bc(cfg.init)
    except BCError as e:
        raise RunError(str(e)) from None
    demos = None
    try:  # every dataset the BC run trained on, a correction session's takeovers weighed as BC weighed them
        demos, env = load_bc_demonstrations(meta)
        env.close()
        obs = demos.obs
    except BCError as e:
        needs = [flag for flag, on in (("--bc-reg-weight 0", cfg.stabilisers.get("bc_reg_weight", 0) > 0),
                                       ("--target-entropy 0", cfg.warm_start.get("target_entropy", 0) > 0),
                                       ("--value-pretrain 0", cfg.warm_start.get("value_pretrain_epochs", 0) > 0)) if on]
        if needs:
            raise RunError(f"the BC run's dataset cannot be read ({e}); the warm start's options need it: "
                           f"pass {' '.join(needs)}") from None
        rng = np.random.default_rng(cfg.seed)  # no dataset: probe with uniform observations
        obs = rng.uniform(-1, 1, size=(256, int(meta["observation_space"]["shape"][0]))).astype(np.float32)
    if cfg.stabilisers.get("bc_reg_target", "bc") == "demos" and demos is not None:
        obs = demos.obs[demos.labelled]  # the operator's actions only: not a corrected policy's own steps
        targets = demonstrated_targets(bc_policy.action_space, demos.actions[demos.labelled]).numpy()
    else:
        with th.no_grad():
            targets = action_targets(bc_policy, th.as_tensor(obs)).numpy()
    return bc_policy, meta, obs, targets, demos


def critic_rewards(cfg: RunConfig, demos):
    """The rewards of the env being trained (``cfg.env_kwargs``' reward mode) on the demonstrations' frames,
    relabelled from the recorded episodes where the dataset recorded another reward
    (:func:`~bc2rl.datasets.transitions.demonstration_rewards`); a one-line RunError where they cannot be."""
    from bc2rl.datasets.lerobot_io import DatasetError
    from bc2rl.datasets.transitions import demonstration_rewards

    roots = [fp["path"] for fp in demos.fingerprint.get("datasets") or [demos.fingerprint]]
    try:
        critic = demonstration_rewards(roots, cfg.task, cfg.env_kwargs)
    except DatasetError as e:
        raise RunError(f"the critic's pre-training needs the trained env's rewards on the demonstrations: {e} "
                       "(or pass --value-pretrain 0)") from None
    if len(critic.rewards) != len(demos.obs):  # the datasets changed since the BC run read them
        raise RunError(f"{', '.join(roots)} hold {len(critic.rewards)} frames, the BC run's demonstrations "
                       f"{len(demos.obs)}: pass --value-pretrain 0 or retrain BC on them")
    return critic


def demo_term_weights(cfg: RunConfig, meta: dict, demos) -> np.ndarray | None:
    """How the BC term (target ``demos``) weighs the demonstrated frames: by the rules the BC run's
    loss weighed them (a correction session's takeovers, rare actions with its ``class_weighting``), so
    the term keeps what BC learned (an unweighted term would let the rare gripper keys fade again);
    None when BC weighed every frame alike."""
    from bc2rl.bc.trainer import loss_weights

    if demos is None or cfg.stabilisers.get("bc_reg_target", "bc") != "demos":
        return None
    labelled = demos.labelled  # the term's frames (warm_start_inputs); a Box BC run has no class weighting
    weights = loss_weights(demos.weights, demos.actions, np.flatnonzero(labelled),
                           meta.get("config", {}).get("class_weighting", "none"))
    return None if weights is None else weights[labelled]


def prepare_warm_start(model, cfg: RunConfig, bc_policy, demos, probe_obs: np.ndarray, critic=None) -> dict:
    """Load the BC actor into ``model``, check it, and apply ``cfg.warm_start``'s preparations;
    returns what was done (for config.json). ``critic``: the critic's rewards (:func:`critic_rewards`,
    computed here if None)."""
    from bc2rl.rl.warmstart import (check_same_actions, discounted_returns, load_actor, mean_entropy, pretrain_value,
                                    temper_actor)

    loaded = load_actor(model, bc_policy)
    probe = probe_obs[:512]
    check_same_actions(model, bc_policy, probe)
    report = {"loaded": loaded, "probe_checked": len(probe), "entropy_before": mean_entropy(model.policy, probe_obs)}
    target = cfg.warm_start.get("target_entropy", 0.0)
    if target:
        report["temperature"] = temper_actor(model.policy, probe_obs, target)
        check_same_actions(model, bc_policy, probe)  # tempering keeps every greedy action
    report["entropy_after"] = mean_entropy(model.policy, probe_obs)
    epochs = cfg.warm_start.get("value_pretrain_epochs", 0)
    if epochs:
        critic = critic_rewards(cfg, demos) if critic is None else critic
        returns = discounted_returns(critic.rewards, critic.episodes, cfg.ppo["gamma"])
        before, after = pretrain_value(model.policy, demos.obs, returns, epochs, seed=cfg.seed)
        report["value_loss_before"], report["value_loss_after"] = before, after
        report["value_targets"] = {"reward_mode": critic.reward_mode, "how": critic.how}
    return report


def check_residual(cfg: RunConfig) -> None:
    """Refuse a residual run that cannot start (one line each): an unknown base, a BC base of
    another task or spaces, or a warm start's options, which prepare a BC actor it does not have."""
    from bc2rl.bc.trainer import BCError, load_bc
    from bc2rl.rl.warmstart import WarmStartError, check_compatible

    try:
        spec = ResidualSpec(**cfg.residual)
    except ResidualError as e:
        raise RunError(str(e)) from None
    if cfg.init is not None:
        raise RunError("a residual run's BC policy is its base (residual init), not a warm start: leave init unset")
    given = [flag for flag, on in (("--bc-reg-weight", cfg.stabilisers.get("bc_reg_weight", 0) > 0),
                                   ("--target-entropy", cfg.warm_start.get("target_entropy", 0) > 0),
                                   ("--value-pretrain", cfg.warm_start.get("value_pretrain_epochs", 0) > 0)) if on]
    if given:
        raise RunError(f"{', '.join(given)} prepare a warm-started actor; a residual run has none: drop "
                       f"{'them' if len(given) > 1 else 'it'} (--value-warmup trains the critic first)")
    env = make_env(cfg.task, **cfg.env_kwargs)
    try:
        base_size(env.action_space)
        if spec.base == "bc":
            try:
                check_compatible(load_bc(spec.init)[1], cfg.task, env)
            except (BCError, WarmStartError) as e:
                raise RunError(str(e)) from None
    except ResidualError as e:
        raise RunError(str(e)) from None
    finally:
        env.close()


def offpolicy_inputs(cfg: RunConfig):
    """Check an off-policy run (one line each: PPO's options, a learner on the other action space,
    bad hyper-parameters, demonstrations of another task) and read what it starts from: (its
    resolved hyper-parameters, the demonstrations as transitions or None, the init BC policy or None).

    The demonstrations are ``cfg.demos``, else the init BC run's datasets, replayed in the trained
    env (:func:`bc2rl.datasets.transitions.demonstration_transitions`), so their rewards are its."""
    from bc2rl.bc.trainer import BCError, load_bc
    from bc2rl.datasets.lerobot_io import DatasetError
    from bc2rl.datasets.transitions import demonstration_transitions

    algo = cfg.algo
    if cfg.residual is not None:
        raise RunError("a residual run is PPO's: drop --residual, or use --algo ppo")
    if cfg.demo_resets is not None or cfg.jsrl is not None:
        raise RunError("resets to demonstration states and a JSRL roll-in are PPO's curricula: drop --demo-resets "
                       "and --jsrl, or use --algo ppo (the off-policy learners keep the demonstrations in every batch)")
    ppo_given = [k for k, v in cfg.stabilisers.items() if v and k in STABILISED] + \
                [k for k, v in cfg.warm_start.items() if v]
    if ppo_given:
        raise RunError(f"{', '.join(ppo_given)} {'is' if len(ppo_given) == 1 else 'are'} PPO's: --algo {algo} "
                       "takes none (drop them)")
    try:
        params = resolve_offpolicy(algo, cfg.offpolicy, cfg.env_kwargs)
    except OffPolicyError as e:
        raise RunError(str(e)) from None
    probe = make_env(cfg.task, **cfg.env_kwargs)
    try:
        check_action_space(algo, probe.action_space)
    except OffPolicyError as e:
        raise RunError(str(e)) from None
    finally:
        probe.close()
    bc_policy, roots = None, list(cfg.demos or [])
    if cfg.init is not None:
        from bc2rl.rl.warmstart import WarmStartError, check_compatible

        try:
            bc_policy, meta = load_bc(cfg.init)
        except BCError as e:
            raise RunError(str(e)) from None
        probe = make_env(cfg.task, **cfg.env_kwargs)
        try:
            check_compatible(meta, cfg.task, probe)
        except WarmStartError as e:
            raise RunError(str(e)) from None
        finally:
            probe.close()
        cfg.arch = meta["architecture"]
        if not roots:
            roots = [fp["path"] for fp in meta["dataset"].get("datasets") or [meta["dataset"]]]
    if starts_from_bc(cfg.algo, params) and bc_policy is None:
        option = FROM_BC[cfg.algo].replace("_", "-")
        raise RunError(f"--{option} starts the {'Q network' if cfg.algo == 'dqn' else 'actor'} from a BC run's "
                       "actor: pass --init BC_RUN")
    if params.get("anchor_weight", 0) > 0 and not (params["pretrain_steps"] > 0 or starts_from_bc(cfg.algo, params)):
        raise RunError("--anchor-weight holds the run to its start, and this one starts untrained: pre-train it "
                       "(--pretrain-steps > 0, with demonstrations) or start it from BC (--q-from-bc), or drop it")
    uses = [flag for flag, on in (("--demo-share", params["demo_share"] > 0), ("--pretrain-steps", params["pretrain_steps"] > 0),
                                  ("--margin-weight", params.get("margin_weight", 0) > 0)) if on]
    if not roots:
        if uses:
            raise RunError(f"{', '.join(uses)} need demonstrations: pass --dataset DIR or --init BC_RUN (or "
                           f"{' '.join(f + ' 0' for f in uses)} to learn without them)")
        return params, None, bc_policy
    try:
        # the options as JSON holds them (a variant's ranges are tuples here, lists in the dataset's sidecar)
        transitions = demonstration_transitions(roots, cfg.task, json.loads(json.dumps(cfg.env_kwargs)))
    except (DatasetError, ValueError) as e:
        raise RunError(str(e)) from None
    if params["takeover_penalty"]:
        transitions = penalise_takeovers(transitions, params["takeover_penalty"])
    cfg.demos = [str(r) for r in roots]
    return params, transitions, bc_policy


def _build_offpolicy(cfg: RunConfig, env, params: dict, transitions, bc_policy):
    """The off-policy model with its demonstrations attached (the BC actor loaded into its Q network
    with ``q_from_bc``, into its actor with ``actor_from_bc``); returns it and what was done (for config.json)."""
    model = build_offpolicy(cfg.algo, params, env, cfg.arch, cfg.seed)
    report: dict = {}
    if transitions is not None:
        demos = attach_demonstrations(model, transitions, params["demo_share"])
        report.update(demo_transitions=int(demos.buffer_size), demo_labelled=int(demos.labelled.sum()),
                      demo_successes=int(np.sum(transitions.rewards > 0)) if cfg.env_kwargs.get("reward_mode") == "sparse"
                      else None)
    if starts_from_bc(cfg.algo, params):
        try:
            report[FROM_BC[cfg.algo]] = load_from_bc(model, cfg.algo, bc_policy)
        except OffPolicyError as e:
            raise RunError(str(e)) from None
    return model, report


def run_training(cfg: RunConfig, out: Path | str, overwrite: bool = False, progress_bar: bool = True,
                 resume: bool = False) -> dict:
    """Train (or fine-tune, with ``cfg.init``) and save everything into ``out``; returns a summary. With
    ``resume``, the killed run in ``out`` (of the same settings) goes on from its last resume point."""
    from bc2rl.rl.warmstart import WarmStartError, check_compatible, check_target_entropy

    out = Path(out)
    try:  # the options may come from a BC run's meta or a config file: refused before any env or folder
        check_env_options(cfg.task, cfg.env_kwargs)
    except ValueError as e:
        raise RunError(str(e)) from None
    if cfg.eval_deterministic is None:
        cfg.eval_deterministic = get_task(cfg.task).evaluates_greedily(cfg.env_kwargs)
    if cfg.timesteps < 1 or cfg.n_envs < 1:
        raise RunError("--timesteps and --n-envs must be positive")
    if cfg.vec_env not in VEC_ENVS:
        raise RunError(f"unknown --vec-env {cfg.vec_env!r}: choose {', '.join(VEC_ENVS)}")
    if cfg.algo not in ALGOS:
        raise RunError(f"unknown --algo {cfg.algo!r}: choose {', '.join(ALGOS)}")
    if cfg.select not in SELECTS:
        raise RunError(f"unknown --select {cfg.select!r}: choose {' or '.join(SELECTS)}")
    if cfg.algo != "ppo":
        params, transitions, bc_policy = offpolicy_inputs(cfg)
        cfg.offpolicy = params
        return _train(cfg, out, overwrite, progress_bar, lambda env: _build_offpolicy(cfg, env, params, transitions, bc_policy),
                      resume=resume,
                      pretrain=params["pretrain_steps"] if transitions is not None else 0)
    try:
        Stabilisers(**cfg.stabilisers)
    except (TypeError, ValueError) as e:
        raise RunError(str(e)) from None
    if cfg.ppo["batch_size"] > cfg.ppo["n_steps"] * cfg.n_envs:
        raise RunError(f"batch size {cfg.ppo['batch_size']} exceeds a rollout of n_steps × n_envs = "
                       f"{cfg.ppo['n_steps'] * cfg.n_envs}: lower --batch-size or raise --n-steps")
    bc_policy = demo_obs = demo_targets = demos = critic = None
    stabilisers, bc_term = dict(cfg.stabilisers), None  # what the model runs: the BC term may be off
    if cfg.init is not None:
        bc_policy, meta, demo_obs, demo_targets, demos = warm_start_inputs(cfg)
        cfg.arch = meta["architecture"]
        if stabilisers.get("bc_reg_weight", 0) > 0 and stabilisers.get("bc_reg_when") == "unfinished":
            from bc2rl.bc.trainer import finished_training

            finished, why = finished_training(meta)
            bc_term = f"{'off' if finished else 'on'}: the BC run {'finished' if finished else 'was cut short'} ({why})"
            if finished:
                stabilisers["bc_reg_weight"] = 0.0
        if cfg.warm_start.get("target_entropy", 0.0):
            try:
                check_target_entropy(cfg.warm_start["target_entropy"], meta["action_space"])
            except WarmStartError as e:
                raise RunError(str(e)) from None
        probe = make_env(cfg.task, **cfg.env_kwargs)
        try:
            check_compatible(meta, cfg.task, probe)  # first: a BC run of another task says so, not its dataset
        except WarmStartError as e:
            raise RunError(str(e)) from None
        finally:
            probe.close()
        if cfg.warm_start.get("value_pretrain_epochs", 0):  # the trained env's rewards, before any folder
            critic = critic_rewards(cfg, demos)
    if cfg.residual is not None:
        check_residual(cfg)
    explore = resolve_exploration(cfg, demos)

    def build(env):
        use_bc_reg = cfg.init is not None and stabilisers.get("bc_reg_weight", 0) > 0
        model = build_model(replace(cfg, stabilisers=stabilisers), env, demo_obs if use_bc_reg else None,
                            demo_targets if use_bc_reg else None,
                            demo_term_weights(cfg, meta, demos) if use_bc_reg else None)
        prepared = {}
        if bc_policy is not None:
            try:
                prepared = prepare_warm_start(model, cfg, bc_policy, demos, demo_obs, critic)
            except WarmStartError as e:
                raise RunError(str(e)) from None
            if bc_term:
                prepared["bc_term"] = bc_term
        return model, prepared

    return _train(cfg, out, overwrite, progress_bar, build, explore=explore, resume=resume)


def _train(cfg: RunConfig, out: Path, overwrite: bool, progress_bar: bool, build, pretrain: int = 0,
           explore=None, resume: bool = False) -> dict:
    """What every run does once its inputs are checked: the folder, the envs (the training envs with
    ``explore``'s curriculum), ``build(env) -> (model, report)``, the off-policy learners'
    ``pretrain`` gradient steps on the demonstrations, the curve, checkpoints and resume points,
    training, and the final model (:func:`model_file`). With ``resume`` the run in ``out`` goes on from
    its resume point (:mod:`bc2rl.rl.resume`)."""
    point = None
    if resume:
        recorded = json.loads((out / "config.json").read_text()) if (out / "config.json").exists() else None
        if recorded is None:
            raise RunError(f"{out} holds no run to resume (no config.json): drop --resume to start one")
        try:
            point = check_resumable(out, recorded, asdict(cfg))
        except ResumeError as e:
            raise RunError(str(e)) from None
    else:
        prepare_out(out, overwrite)
    done = point["num_timesteps"] if point else 0
    env = _vec_env(cfg, cfg.n_envs, cfg.seed + (RESUME_SEED_OFFSET + done if point else 0), explore)
    eval_env = _eval_vec_env(cfg)
    # the run's torch threads from the networks' initialisation on (run_threads: its sums depend on
    # the count), or init_threads until training starts (the init and the warm start's preparations)
    threads, training_threads = th.get_num_threads(), run_threads(cfg)
    th.set_num_threads(cfg.init_threads or training_threads)
    try:
        model, prepared = build(env)
        th.set_num_threads(training_threads)
        if point is not None:
            keep_log(out, point)
        model.set_logger(Logger(None, [make_output_format("csv", str(out)),
                                       make_output_format("tensorboard", str(out / "tensorboard"))]))
        if pretrain and point is None:
            t_pre = time.perf_counter()
            prepared.update(model.pretrain(pretrain), pretrain_seconds=round(time.perf_counter() - t_pre, 1))
        elif pretrain:
            model.act_from_start = True  # pre-trained before the resume point
        if point is None:
            config = {**asdict(cfg), "warm_start_report": prepared}
            if explore is not None:
                config["exploration"] = explore.report()
        else:
            config = {k: v for k, v in recorded.items() if k != "result"}
            config["resumed_at"] = [*config.get("resumed_at", []), done]
        (out / "config.json").write_text(json.dumps(config, indent=1))
        # SB3 warns when the evaluation env is a DummyVecEnv and training's a SubprocVecEnv; that is
        # on purpose here (evaluation replays fixed seeds in one process), so the warning only misleads.
        warnings.filterwarnings("ignore", message="Training and eval env are not of the same type")
        curve = CurveCallback(eval_env, out / "curve.csv", n_eval_episodes=cfg.eval_episodes,
                              eval_freq=max(1, cfg.eval_freq // cfg.n_envs), best_model_save_path=str(out),
                              log_path=str(out), deterministic=cfg.eval_deterministic, verbose=0)
        checkpoints = CheckpointCallback(max(1, cfg.checkpoint_freq // cfg.n_envs), str(out / "checkpoints"),
                                         name_prefix=cfg.algo)
        if point is not None:
            if getattr(model, "anchor_weight", 0) > 0:  # the anchor is the start, not the resume point
                model.set_parameters(str(out / START_MODEL), exact_match=True, device=model.device)
                model.take_anchor()
            load_point(model, out, point, curve, [checkpoints])
        callbacks = [curve, checkpoints, ResumePoints(out, cfg.checkpoint_freq, curve)]
        schedule = None
        if explore is not None:
            schedule = StageSchedule(curriculum_of(explore.options))
            callbacks.append(CurriculumCallback(schedule, explore.kind, out / "curriculum.json"))
        t0 = time.perf_counter()
        interrupted = False
        validate = th.distributions.Distribution._validate_args
        th.distributions.Distribution.set_default_validate_args(False)  # SB3 builds valid ones: 19 % of a forward pass
        try:
            model.learn(cfg.timesteps - done, callback=CallbackList(callbacks), progress_bar=progress_bar,
                        reset_num_timesteps=point is None)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            th.distributions.Distribution.set_default_validate_args(validate)
        model.save(str(out / model_file(cfg.algo)))
        model.logger.close()
        # SB3's PPO counts epochs in _n_updates, each a pass of minibatches over the rollout; DQN and
        # SAC count gradient steps (online ones: the pre-training's are added)
        updates = (model._n_updates * math.ceil(cfg.ppo["n_steps"] * cfg.n_envs / cfg.ppo["batch_size"])
                   if cfg.algo == "ppo" else model._n_updates + pretrain)
        summary = {"env_steps": int(model.num_timesteps), "wall_time": time.perf_counter() - t0,
                   "gradient_steps": int(updates), "interrupted": interrupted, "curve": curve.rows}
        if schedule is not None:
            summary["curriculum"] = schedule.state()
        if getattr(model, "average_last", 0):  # weight averaging: how many updates the final model averages
            summary["averaged_updates"] = model.averaged_updates
        if cfg.select == "best":  # the curve's best checkpoint is the run's model; the final weights stay beside it
            summary["selected"] = selected_model(out, config).name
        config["result"] = {k: v for k, v in summary.items() if k != "curve"}
        (out / "config.json").write_text(json.dumps(config, indent=1))
        if interrupted:  # its resume point stays: --resume goes on from it
            raise KeyboardInterrupt
        shutil.rmtree(out / RESUME_DIR, ignore_errors=True)  # a finished run has nothing to resume
        return summary
    finally:
        th.set_num_threads(threads)
        for vec in (env, eval_env):
            try:
                vec.close()
            except (EOFError, BrokenPipeError, ConnectionResetError):  # workers already gone after Ctrl-C
                pass
