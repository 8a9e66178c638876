"""Recording speed: frames/s of `record` with the expert source, beside its two ingredients.

    python benchmarks/record_speed.py [--episodes 20] [--repeats 3] [--task reach-valve]

For a state-only dataset and one with a 128×128 front camera it times, on the same seeded
episodes: (1) the env and the expert alone (camera rendering included); (2) LeRobot writing the
very same frames alone, as `lerobot-record` does (`create`, `add_frame`, `save_episode` per
episode, one `finalize` at the end), and for reference once more finalising after every episode;
(3) bc2rl's whole recording loop (`record` with `ExpertCommands` into `DatasetWriter`, which
finalises every episode in a working copy, each in new parquet files, and publishes its files
into the dataset, so that a crash loses at most one). Each is run ``--repeats`` times and the
fastest run counts (a 2-core machine's background noise only ever adds time).
Overhead = (3) / ((1) + (2)) − 1; target ≤ 20 %.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
from report import machine, write_section

from bc2rl.datasets.lerobot_io import (ROBOT_TYPE, DatasetWriter, _continue_after_finalize, _lerobot,
                                      dataset_features, lerobot_frame, repo_id_for)
from bc2rl.envs import get_task, make_env
from bc2rl.envs.actions import from_increments, to_increments
from bc2rl.teleop.recorder import ExpertCommands, record


def env_alone(task: str, episodes: int, camera) -> tuple[float, list[list[dict]]]:
    """Seconds spent by the env and expert (and camera) on the episodes, and their frames."""
    env = make_env(task)
    u = env.unwrapped
    commands = ExpertCommands(env, seed=0)
    eps = []
    t0 = time.perf_counter()
    for k in range(episodes):
        obs, info = env.reset(seed=k)
        frames, done = [], False
        while not done:
            image = u.camera_image(camera[1], camera[0]) if camera else None
            action = from_increments(commands.next(obs, info), u.continuous, u.delta)
            obs2, reward, term, trunc, info2 = env.step(action)
            done = term or trunc
            frames.append(dict(state=info["joint_positions"], env_state=info["environment_state"],
                               action=to_increments(action, len(u.active_idx), u.continuous, u.delta),
                               reward=reward, done=done, success=info2["is_success"], image=image))
            obs, info = obs2, info2
        eps.append(frames)
    seconds = time.perf_counter() - t0
    env.close()
    return seconds, eps


def lerobot_alone(task: str, eps: list[list[dict]], camera, root: Path, durable: bool = False) -> float:
    """Seconds LeRobot takes to write the frames itself: one finalize at the end, or with ``durable``
    one after every episode (each into new files, the least any crash-safe recorder must do)."""
    env = make_env(task)
    features = dataset_features(env, camera)
    env.close()
    description = get_task(task).description
    LeRobotDataset = _lerobot()
    t0 = time.perf_counter()
    ds = LeRobotDataset.create(repo_id_for(root), fps=30, features=features, root=root, robot_type=ROBOT_TYPE,
                               use_videos=camera is not None)
    for frames in eps:
        for f in frames:
            frame = lerobot_frame(f["state"], f["env_state"], f["action"], f["reward"], f["done"], f["success"],
                                  description, f["image"])
            ds.add_frame(frame)
        ds.save_episode()
        if durable:
            ds.finalize()
            _continue_after_finalize(ds)
    ds.finalize()
    return time.perf_counter() - t0


def bc2rl_record(task: str, episodes: int, camera, root: Path) -> tuple[float, int]:
    env = make_env(task)
    t0 = time.perf_counter()
    stats = record(env, ExpertCommands(env, seed=0), DatasetWriter(root, task, env, {}, camera=camera), episodes,
                   seed=0, camera=camera)
    seconds = time.perf_counter() - t0
    env.close()
    return seconds, stats.frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--task", default="reach-valve")
    args = ap.parse_args()
    rows = []
    tmp = Path(tempfile.mkdtemp(prefix="record_speed_"))
    try:
        for label, camera in (("state only", None), ("128×128 camera", (128, 128))):
            _lerobot()  # imports and settings outside the timings
            t_env = t_write = t_durable = t_rec = float("inf")
            for r in range(args.repeats):
                seconds, eps = env_alone(args.task, args.episodes, camera)
                t_env = min(t_env, seconds)
                t_write = min(t_write, lerobot_alone(args.task, eps, camera, tmp / f"lerobot_{len(rows)}_{r}"))
                t_durable = min(t_durable, lerobot_alone(args.task, eps, camera, tmp / f"durable_{len(rows)}_{r}",
                                                         durable=True))
                seconds, frames = bc2rl_record(args.task, args.episodes, camera, tmp / f"bc2rl_{len(rows)}_{r}")
                t_rec = min(t_rec, seconds)
            assert frames == sum(len(e) for e in eps), "the recording and the timed episodes differ"
            overhead = t_rec / (t_env + t_write) - 1.0
            durability = (t_durable - t_write) / (t_env + t_write)
            rows.append((label, frames, t_env, t_write, t_durable, t_rec, overhead, durability))
            print(f"{label}: {frames} frames; env+expert {frames / t_env:,.0f} fps, LeRobot writing alone "
                  f"{frames / t_write:,.0f} fps ({frames / t_durable:,.0f} finalising each episode), bc2rl record "
                  f"{frames / t_rec:,.0f} fps; overhead {overhead:.1%}, of which LeRobot's per-episode finalize "
                  f"{durability:.0%}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lines = [
        "## Recording speed (`benchmarks/record_speed.py`)",
        "",
        f"Command: `python benchmarks/record_speed.py --episodes {args.episodes} --repeats {args.repeats} --task {args.task}`."
        f" Machine: {machine()}. Fastest of {args.repeats} runs each.",
        "Expert source, seeded episodes. *LeRobot alone* writes the same frames as `lerobot-record` does (one `finalize` at",
        "the end); bc2rl's recorder finalises every episode (each in new files) and publishes it atomically, so a crash",
        "loses at most one.",
        "Overhead = recording time ÷ (env-and-expert time + LeRobot-alone time) − 1. Target ≤ 20 %. The part of it that",
        "LeRobot itself spends when it finalises after every episode (timed alone, as *LeRobot alone, durable*) is shown",
        "beside it; the rest is bc2rl's (recording loop, publishing, episode log).",
        "",
        "| dataset | frames | env + expert, fps | LeRobot writing alone, fps | LeRobot alone, durable, fps "
        "| bc2rl `record`, fps | overhead | of which LeRobot's per-episode finalize | target |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for label, frames, t_env, t_write, t_durable, t_rec, overhead, durability in rows:
        lines.append(f"| {label} | {frames} | {frames / t_env:,.0f} | {frames / t_write:,.0f} | {frames / t_durable:,.0f} "
                     f"| {frames / t_rec:,.0f} | {overhead:.1%} | {durability:.1%} "
                     f"| {'met' if overhead <= 0.20 else 'missed'} |")
    print("wrote", write_section("record_speed", "\n".join(lines)))


if __name__ == "__main__":
    main()
