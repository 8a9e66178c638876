"""Resume points: what a killed ``train`` or ``finetune`` run needs to go on where it was (``--resume``).

Every ``checkpoint_freq`` env steps a run writes ``resume/`` in its folder: the model (its weights and
its optimisers' states, SB3's zip), an off-policy learner's replay buffer, the curve's rows and its best
model so far, the weight averaging's running mean, the counters and the random generators' states. The
folder is built aside and renamed into place, so a run killed at any instant leaves the previous point
whole. Resuming loads it into the model the run's own settings build, drops what the killed run wrote
after it (curve rows, checkpoints) and trains the remaining env steps with the learning rate, ε and
averaging schedules where they were. The training envs start fresh episodes (a killed run's episodes
in progress are not kept), from seeds of their own; everything else follows the unbroken run.
"""

from __future__ import annotations

import csv
import json
import os
import random
import shutil
from pathlib import Path

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback

RESUME_DIR = "resume"
#: The training envs of a resumed run are seeded this far from the run's own seed plus its env steps so far:
#: apart from the demonstration, curve and held-out seed ranges (bc2rl.policy.evaluation).
RESUME_SEED_OFFSET = 10_000_000


class ResumeError(Exception):
    """A run that cannot be resumed; the message says why and what to do."""


def _rng_state() -> dict:
    return {"torch": th.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}


def _set_rng_state(state: dict) -> None:
    th.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])


class ResumePoints(BaseCallback):
    """Writes a resume point into ``out/resume`` once every ``every`` env steps, with the state of the run's
    ``curve`` callback (a :class:`bc2rl.rl.training.CurveCallback`): at the start of a rollout, where the
    last one's update is done and the next has not begun (PPO's rollout whole, DQN's transition stored)."""

    def __init__(self, out: Path, every: int, curve) -> None:
        super().__init__()
        self.out, self.every, self.curve = Path(out), max(1, int(every)), curve
        self.next_at = self.every

    def _init_callback(self) -> None:
        self.next_at = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self.next_at:
            save_point(self.model, self.out, self.curve)
            self.next_at = (self.model.num_timesteps // self.every + 1) * self.every

    def _on_step(self) -> bool:
        return True


def save_point(model, out: Path, curve) -> Path:
    """Write the resume point of ``model`` (mid-``learn``) and its ``curve`` into ``out/resume``."""
    tmp, final, old = out / f".{RESUME_DIR}.tmp", out / RESUME_DIR, out / f".{RESUME_DIR}.old"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    model.save(tmp / "model.zip")
    if hasattr(model, "replay_buffer") and model.replay_buffer is not None:
        model.save_replay_buffer(tmp / "replay_buffer.pkl")
    best = out / "best_model.zip"
    if best.exists():
        shutil.copyfile(best, tmp / "best_model.zip")
    average = getattr(model, "_average", None)
    th.save({"rng": _rng_state(), "average": average, "averaged_updates": getattr(model, "averaged_updates", 0)},
            tmp / "state.pt")
    state = {"num_timesteps": int(model.num_timesteps), "n_updates": int(model._n_updates),
             "n_calls": int(getattr(model, "_n_calls", 0)), "episode_num": int(getattr(model, "_episode_num", 0)),
             "curve": curve.resume_state()}
    (tmp / "state.json").write_text(json.dumps(state))
    shutil.rmtree(old, ignore_errors=True)
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)
    return final


def check_resumable(out: Path, recorded: dict, cfg: dict) -> dict:
    """The resume point in ``out`` (its state.json) for a run of settings ``cfg`` (asdict of its RunConfig),
    whose folder recorded ``recorded`` (config.json); a one-line ResumeError where it cannot go on."""
    point = out / RESUME_DIR / "state.json"
    if "result" in recorded and not recorded["result"].get("interrupted"):
        raise ResumeError(f"{out} has finished its {recorded['result']['env_steps']:,} env steps: nothing to resume "
                          "(--overwrite starts it again)")
    if not point.exists():
        raise ResumeError(f"{out} has no resume point yet (one is written every --checkpoint-freq env steps): "
                          "start it again with --overwrite")
    differ = [k for k in cfg if k in recorded and json.loads(json.dumps(cfg[k])) != recorded[k]]
    if differ:
        raise ResumeError(f"--resume continues {out} with its own settings, and --{differ[0].replace('_', '-')} differs "
                          f"from them ({recorded[differ[0]]!r} there): give the run's command as it was")
    if recorded.get("exploration"):
        raise ResumeError("--resume does not continue a run with an exploration curriculum (--demo-resets, --jsrl) "
                          "yet: start it again with --overwrite")
    return json.loads(point.read_text())


def load_point(model, out: Path, state: dict, curve, callbacks=()) -> None:
    """Load the resume point of ``out`` into ``model`` (built by the run's own settings) and ``curve``, set
    every step-counting callback (``curve``, ``callbacks``) where the unbroken run's would be, and drop what
    the killed run wrote after the point."""
    folder = out / RESUME_DIR
    model.set_parameters(str(folder / "model.zip"), exact_match=True, device=model.device)
    if (folder / "replay_buffer.pkl").exists():
        model.load_replay_buffer(folder / "replay_buffer.pkl")
    model.num_timesteps, model._n_updates = state["num_timesteps"], state["n_updates"]
    if hasattr(model, "_n_calls"):
        model._n_calls = state["n_calls"]
    model._episode_num = state["episode_num"]
    saved = th.load(folder / "state.pt", weights_only=False)
    if saved["average"] is not None:
        model._restored_average = (saved["average"], saved["averaged_updates"])
    _set_rng_state(saved["rng"])
    if (folder / "best_model.zip").exists():
        shutil.copyfile(folder / "best_model.zip", out / "best_model.zip")
    for kept in (out / "checkpoints").glob("*_steps.*"):  # the killed run's checkpoints after the point
        steps = kept.stem.split("_")[-2]
        if steps.isdigit() and int(steps) > state["num_timesteps"]:
            kept.unlink()
    curve.resume_from(state["curve"])
    for callback in (curve, *callbacks):  # their evaluations and checkpoints fall on the unbroken run's steps
        callback.n_calls = state["num_timesteps"] // model.n_envs


def keep_log(out: Path, state: dict) -> None:
    """Before a resumed run opens its log: the killed run's ``progress.csv`` kept beside it (SB3 starts a new one)."""
    progress = out / "progress.csv"
    if progress.exists():
        os.replace(progress, out / f"progress_until_{state['num_timesteps']}.csv")


def write_curve(path: Path, fields: tuple[str, ...], rows: list[dict]) -> None:
    """The curve file with ``rows`` (a resumed run's, up to its resume point)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(fields)
        for row in rows:
            w.writerow([row[k] for k in fields])
