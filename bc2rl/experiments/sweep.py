"""Hyper-parameter sweeps with Optuna: PPO's and the warm start's (or the residual's) settings for one task.

Each trial is one run (``finetune`` from the BC run ``init``, ``finetune --residual`` over the
expert or over the BC run ``init``, or ``train`` from scratch) on the sweep's budget, its settings
drawn by Optuna's TPE sampler from :data:`SPACE` (and :data:`WARM_SPACE` for warm starts,
:data:`RESIDUAL_SPACE` for residual runs). A trial's score is its learning curve's area: the mean
success over every curve evaluation (the curve episodes, disjoint from the held-out ones), so
the search rewards learning fast and staying up; each trial's final policy is also measured on
held-out episodes, which choose nothing and report how the chosen settings generalise.

The study lives in an Optuna storage: by default a journal file in the sweep folder
(``optuna.journal``), or another journal file, or an RDB URL (``sqlite:///…``, ``postgresql://…``)
that workers on many machines share. Trials run as jobs of :mod:`bc2rl.experiments.backends`
(local processes or Ray tasks), each loading the study, so a sweep resumes where it stopped:
``trials`` is the total it aims at, and finished trials count. Writes ``trials.csv`` and ``trials.md`` (one row per
trial) and ``best.json`` (the best trial's settings and the command that reruns them).
"""

from __future__ import annotations

import csv
import json
import shlex
from dataclasses import asdict, dataclass, field
from pathlib import Path

#: PPO's settings a sweep draws: name → (kind, choices or (low, high)); "log": log-uniform float.
SPACE: dict[str, tuple[str, object]] = {
    "learning_rate": ("log", (1e-5, 1e-3)),
    "ent_coef": ("log", (1e-6, 1e-2)),
    "clip_range": ("float", (0.1, 0.3)),
    "n_steps": ("choice", (128, 256, 512)),
    "n_epochs": ("int", (3, 15)),
}
#: The warm start's settings (sweeps from a BC run only).
WARM_SPACE: dict[str, tuple[str, object]] = {
    "target_entropy": ("choice", (0.0, 0.05, 0.1, 0.25)),
    "value_pretrain_epochs": ("choice", (0, 20)),
    "critic_warmup_steps": ("choice", (0, 2_000, 5_000)),
}
#: The residual's settings (residual sweeps only): the base's temperature (discrete actions) or the
#: residual's initial standard deviation (Box actions), and the critic-only steps.
RESIDUAL_SPACE: dict[str, tuple[str, object]] = {
    "residual_temperature": ("choice", (1.0, 2.0, 3.0, 4.0, 6.0)),
    "residual_std": ("choice", (0.05, 0.1, 0.2, 0.4)),
    "critic_warmup_steps": ("choice", (0, 1_000, 2_000, 5_000)),
}
#: The command-line option of each setting in ``finetune``/``train``.
OPTIONS = {"learning_rate": "--learning-rate", "ent_coef": "--ent-coef", "clip_range": "--clip-range",
           "n_steps": "--n-steps", "n_epochs": "--n-epochs", "target_entropy": "--target-entropy",
           "value_pretrain_epochs": "--value-pretrain", "critic_warmup_steps": "--critic-warmup",
           "residual_temperature": "--residual-temperature", "residual_std": "--residual-std"}
JOURNAL = "optuna.journal"
#: What ``--storage`` accepts, for the refusal of one that cannot be opened.
STORAGE_FORMS = "a journal file path (e.g. sweep.journal) or an RDB URL such as sqlite:///sweep.db"


class SweepError(Exception):
    """A sweep that cannot run as asked; the message says why and what to do."""


@dataclass
class SweepConfig:
    task: str
    trials: int
    init: str | None = None  # BC run to fine-tune (the base with residual="bc"); None: PPO from scratch
    residual: str | None = None  # residual PPO over "expert" or "bc" (the BC run init); None: no residual
    variant: str = "random"
    env_kwargs: dict = field(default_factory=dict)  # on top of the variant's (a BC run's own when init is given)
    timesteps: int = 30_000
    eval_freq: int = 2_000
    eval_episodes: int = 30
    heldout_episodes: int = 100
    seed: int = 0  # every trial's PPO seed; the sampler's seed
    storage: str | None = None  # None: a journal file in the sweep folder
    study_name: str = "bc2rl"

    def space(self) -> dict[str, tuple[str, object]]:
        if self.residual:
            unused = "residual_temperature" if env_options(self).get("continuous") else "residual_std"
            return {**SPACE, **{k: v for k, v in RESIDUAL_SPACE.items() if k != unused}}
        return {**SPACE, **(WARM_SPACE if self.init else {})}

    def what(self) -> str:
        """What each trial trains, for the table's title."""
        if self.residual:
            return "residual PPO over " + ("the expert" if self.residual == "expert" else f"BC from {self.init}")
        return f"BC→PPO from {self.init}" if self.init else "PPO from scratch"


def storage_for(cfg: SweepConfig, out: Path):
    """The Optuna storage: ``cfg.storage`` (an RDB URL, or else a journal file's path), or the journal
    file in ``out``."""
    if cfg.storage and "://" in cfg.storage:
        return cfg.storage
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend

    return JournalStorage(JournalFileBackend(cfg.storage or str(out / JOURNAL)))


def open_storage(cfg: SweepConfig, out: Path):
    """The storage ``cfg.storage`` names, opened (an RDB's tables created), or a SweepError naming the
    accepted forms; None for the default journal, which lives in ``out`` and waits for it."""
    if not cfg.storage:
        return None
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        storage = storage_for(cfg, out)
        return optuna.storages.RDBStorage(storage) if isinstance(storage, str) else storage
    except Exception as e:  # noqa: BLE001  (SQLAlchemy, its drivers and the file system each raise their own)
        why = (str(e).strip().splitlines() or [""])[0]
        raise SweepError(f"--storage {cfg.storage} cannot be opened ({type(e).__name__}: {why}): "
                         f"pass {STORAGE_FORMS}") from None


def suggest(trial, space: dict[str, tuple[str, object]]) -> dict:
    """One trial's settings drawn from ``space``."""
    out = {}
    for name, (kind, spec) in space.items():
        if kind == "log":
            out[name] = trial.suggest_float(name, *spec, log=True)
        elif kind == "float":
            out[name] = trial.suggest_float(name, *spec)
        elif kind == "int":
            out[name] = trial.suggest_int(name, *spec)
        else:
            out[name] = trial.suggest_categorical(name, list(spec))
    return out


def env_options(cfg: SweepConfig) -> dict:
    """The env options every trial uses: the BC run's (warm starts) or the variant's, with ``env_kwargs``."""
    if cfg.init:
        from bc2rl.bc.trainer import BCError, load_bc

        try:
            base = load_bc(cfg.init)[1]["env_kwargs"]
        except BCError as e:
            raise SweepError(str(e)) from None
    else:
        from bc2rl.envs import get_task

        base = get_task(cfg.task).env_kwargs(cfg.variant)
    return {**base, **cfg.env_kwargs}


def run_config(cfg: SweepConfig, params: dict):
    """The RunConfig of a trial with these settings."""
    from bc2rl.rl.training import NO_STABILISERS, NO_WARM_START_PREP, STABILISER_DEFAULTS, RunConfig, resolve_ppo

    ppo = resolve_ppo("default", {k: v for k, v in params.items() if k in SPACE})  # n_steps ≥ its batch of 128
    warm = {k: params.get(k, v) for k, v in NO_WARM_START_PREP.items()}
    warm_started = cfg.init is not None and cfg.residual is None
    stabilisers = {**(STABILISER_DEFAULTS if warm_started else NO_STABILISERS),  # a warm start's default BC term
                   "critic_warmup_steps": int(params.get("critic_warmup_steps", 0))}
    residual = None
    if cfg.residual:
        residual = {"base": cfg.residual, "init": cfg.init, "temperature": params.get("residual_temperature", 1.0),
                    "std": params.get("residual_std", 0.1)}
    return RunConfig(task=cfg.task, timesteps=cfg.timesteps, env_kwargs=env_options(cfg), ppo=ppo,
                     stabilisers=stabilisers, warm_start=warm, init=cfg.init if warm_started else None,
                     residual=residual, n_envs=1, torch_threads=1, seed=cfg.seed, eval_freq=cfg.eval_freq,
                     eval_episodes=cfg.eval_episodes, checkpoint_freq=10**9)


def _objective(cfg: SweepConfig, out: Path):
    def objective(trial) -> float:
        from bc2rl.experiments.compare import steps_to
        from bc2rl.policy.evaluation import evaluate
        from bc2rl.rl.models import load_model
        from bc2rl.rl.training import run_training

        params = suggest(trial, cfg.space())
        run = run_config(cfg, params)
        folder = out / "trials" / f"trial_{trial.number}"
        summary = run_training(run, folder, overwrite=True, progress_bar=False)
        curve = [row["success_rate"] for row in summary["curve"]]
        model = load_model(folder / "ppo.zip", cfg.task)
        mode = "deterministic" if run.eval_deterministic else "stochastic"
        final = evaluate(model.policy, cfg.task, run.env_kwargs, cfg.heldout_episodes, modes=(mode,), wrap=model.wrap)[mode]
        trial.set_user_attr("heldout_success", final["success_rate"])
        trial.set_user_attr("heldout_ci95", list(final["success_ci95"]))
        trial.set_user_attr("final_curve_success", curve[-1])
        trial.set_user_attr("steps_to_90", steps_to(summary["curve"], 0.9))
        trial.set_user_attr("wall_time", summary["wall_time"])
        return float(sum(curve) / len(curve))

    return objective


def run_trial(cfg: SweepConfig, out: Path, sampler_seed: int) -> int:
    """One trial of the study (a backend job): load the study, draw, run, record; its number."""
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.load_study(study_name=cfg.study_name, storage=storage_for(cfg, out),
                              sampler=optuna.samplers.TPESampler(seed=sampler_seed))
    numbers: list[int] = []
    study.optimize(_objective(cfg, out), n_trials=1, callbacks=[lambda s, t: numbers.append(t.number)])
    return numbers[0]


def _check(cfg: SweepConfig) -> None:
    from bc2rl.envs import get_task
    from bc2rl.envs.options import check_env_options

    if cfg.trials < 1 or cfg.timesteps < 1:
        raise SweepError("--trials and --timesteps must be positive")
    if cfg.residual is not None:  # the base and its BC run, checked as finetune --residual checks them
        from bc2rl.rl.residual import ResidualError, ResidualSpec

        try:
            ResidualSpec(base=cfg.residual, init=cfg.init)
        except ResidualError as e:
            raise SweepError(str(e)) from None
    try:
        get_task(cfg.task)
    except ValueError as e:
        raise SweepError(str(e)) from None
    if cfg.init:
        from bc2rl.bc.trainer import BCError, load_bc

        try:
            meta = load_bc(cfg.init)[1]
        except BCError as e:
            raise SweepError(str(e)) from None
        if meta["task"] != cfg.task:
            raise SweepError(f"the BC run {cfg.init} was trained for {meta['task']}, not {cfg.task}: "
                             f"pass --task {meta['task']} or a BC run of {cfg.task}")
    try:  # every trial's options, the BC run's included
        check_env_options(cfg.task, env_options(cfg))
    except ValueError as e:
        raise SweepError(str(e)) from None


def _record(cfg: SweepConfig) -> dict:
    """sweep.json's content: the settings a resumed sweep must repeat."""
    return asdict(cfg) | {"trials": None}  # the target count may grow on a rerun


def check_sweep(cfg: SweepConfig, out: Path | str):
    """Refuse, before anything is written, a sweep that cannot run as asked (SweepError, one line): its
    settings, a folder holding another sweep, a storage that cannot be opened. Returns the opened
    storage (None: the default journal in ``out``)."""
    _check(cfg)
    record = Path(out) / "sweep.json"
    # a sweep recorded before a setting existed ran with its default
    recorded = {**asdict(SweepConfig(task=cfg.task, trials=cfg.trials)), **json.loads(record.read_text())} \
        if record.exists() else None
    if recorded is not None and recorded | {"trials": None} != _record(cfg):
        raise SweepError(f"{out} holds a sweep with other settings: pass the same settings to resume, or another --out")
    return open_storage(cfg, Path(out))


def run_sweep(cfg: SweepConfig, out: Path | str, backend: str = "local", workers: int = 1,
              address: str | None = None, on_trial=None) -> dict:
    """Run the study up to ``cfg.trials`` finished trials; write the tables; the best trial."""
    import optuna

    from bc2rl.experiments.backends import run_jobs

    out = Path(out)
    storage = check_sweep(cfg, out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "sweep.json").write_text(json.dumps(_record(cfg), indent=1))
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    if storage is None:  # the default journal, now that out exists
        storage = storage_for(cfg, out)
    study = optuna.create_study(study_name=cfg.study_name, storage=storage, direction="maximize", load_if_exists=True)
    finished = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    todo = max(0, cfg.trials - len(finished))
    run_jobs(run_trial, [(cfg, out, cfg.seed + len(study.trials) + k) for k in range(todo)], backend=backend,
             workers=workers, address=address, on_done=(lambda job: on_trial(job.value)) if on_trial else None)
    return write_tables(cfg, out, optuna.load_study(study_name=cfg.study_name, storage=storage_for(cfg, out)))


def best_command(cfg: SweepConfig, params: dict) -> str:
    """The ``finetune`` (or ``train``) command line that reruns a trial's settings."""
    cmd = ["python", "cli.py", "finetune" if cfg.init or cfg.residual else "train", "--task", cfg.task]
    if cfg.residual:
        cmd += ["--residual", cfg.residual]
    if cfg.init:
        cmd += ["--init", cfg.init]
    else:
        cmd += ["--variant", cfg.variant]
    if cfg.env_kwargs:
        cmd += ["--env-kwargs", json.dumps(cfg.env_kwargs)]
    # the curve the trial was scored on, and the trial's one torch thread
    cmd += ["--timesteps", str(cfg.timesteps), "--n-envs", "1", "--seed", str(cfg.seed), "--eval-freq", str(cfg.eval_freq),
            "--eval-episodes", str(cfg.eval_episodes), "--torch-threads", "1"]
    for name, value in params.items():  # exact values: PPO's updates turn a rounded one into another run
        cmd += [OPTIONS[name], repr(value) if isinstance(value, float) else str(value)]
    return shlex.join(cmd + ["--out", "runs/best"])


def _steps_to_90(trial, out: Path) -> float | None:
    """The first curve step at 90 % of a trial (recorded by the trial; for trials of studies older than
    that record, read from the trial's curve.csv when it is in ``out``)."""
    if "steps_to_90" in trial.user_attrs:
        return trial.user_attrs["steps_to_90"]
    from bc2rl.experiments.compare import steps_to

    path = out / "trials" / f"trial_{trial.number}" / "curve.csv"
    if trial.state.name != "COMPLETE" or not path.exists():
        return None
    with path.open() as f:
        return steps_to([{k: float(row[k]) for k in ("env_steps", "success_rate")} for row in csv.DictReader(f)], 0.9)


def write_tables(cfg: SweepConfig, out: Path, study) -> dict:
    """trials.csv, trials.md and best.json from the study; returns best.json's content."""
    import optuna

    names = list(cfg.space())
    rows = []
    for t in sorted(study.trials, key=lambda t: t.number):
        rows.append({"trial": t.number, "state": t.state.name, "curve_auc": t.value,
                     "steps_to_90": _steps_to_90(t, out),
                     "heldout_success": t.user_attrs.get("heldout_success"),
                     "heldout_ci95": t.user_attrs.get("heldout_ci95"),
                     "final_curve_success": t.user_attrs.get("final_curve_success"),
                     "wall_time": t.user_attrs.get("wall_time"), **{n: t.params.get(n) for n in names}})
    with (out / "trials.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["trial"])
        w.writeheader()
        w.writerows(rows)
    complete = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    best = max(complete, key=lambda t: t.value) if complete else None

    def fmt(v) -> str:
        return "–" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v))

    def heldout(r: dict) -> str:
        if r["heldout_success"] is None:
            return "–"
        low, high = r["heldout_ci95"] or (None, None)
        return f"{r['heldout_success']:.1%}" + (f" [{low:.1%}, {high:.1%}]" if low is not None else "")

    lines = [f"Sweep of {cfg.task} ({cfg.what()}): "
             f"{len(complete)} finished trials of {cfg.timesteps:,} env steps; score: the curve's mean success "
             f"({cfg.eval_episodes} curve episodes every {cfg.eval_freq:,} steps); held out: {cfg.heldout_episodes} "
             "episodes from seed 1,000,000.", "",
             "| trial | state | curve AUC | curve at 90 %, env steps | held-out success [95 % interval] | "
             + " | ".join(names) + " |",
             "|---:|---|---:|---:|---:|" + "---:|" * len(names)]
    for r in rows:
        mark = " (best)" if best is not None and r["trial"] == best.number else ""
        at_90 = f"{r['steps_to_90']:,.0f}" if r["steps_to_90"] is not None else \
            "not reached" if r["state"] == "COMPLETE" else "–"
        lines.append(f"| {r['trial']}{mark} | {r['state']} | {fmt(r['curve_auc'])} | {at_90} | "
                     f"{heldout(r)} | " + " | ".join(fmt(r[n]) for n in names) + " |")
    result = {"best": None}
    if best is not None:
        result = {"best": {"trial": best.number, "curve_auc": best.value, "params": best.params,
                           "heldout_success": best.user_attrs.get("heldout_success"),
                           "heldout_ci95": best.user_attrs.get("heldout_ci95"),
                           "command": best_command(cfg, best.params)}}
        lines += ["", f"Best settings: `{result['best']['command']}`"]
    (out / "trials.md").write_text("\n".join(lines) + "\n")
    (out / "best.json").write_text(json.dumps(result, indent=1))
    return result
