"""Recording speed: frames/s of `record` with the expert source, beside its ingredients.

    python benchmarks/record_speed.py [--episodes 20] [--repeats 3] [--task reach-valve]

For a state-only dataset and one with a 128×128 front camera it times, on the same seeded
episodes: (1) the env and the expert alone (camera rendering included); (2) LeRobot writing the
very same frames alone, through the same calls bc2rl makes: `create`, `add_frame`, and after every
episode `save_episode` and `finalize` (each episode into new files), which is the least any
recorder must ask of LeRobot for a crash to lose at most one episode (its parquet files are
unreadable until `finalize`); (3) bc2rl's whole recording loop (`record` with `ExpertCommands`
into `DatasetWriter`, which also publishes each episode atomically into the dataset). Each is run
``--repeats`` times and the fastest run counts (a 2-core machine's background noise only ever
adds time).

Overhead = (3) / ((1) + (2)) − 1; target ≤ 20 %. For reference it also times LeRobot writing as
`lerobot-record` does (one `finalize` at the end, which a crash would leave unreadable), and shows
what the per-episode `finalize` costs LeRobot itself over that.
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
            action = u.action_for(commands.next(obs, info))
            obs2, reward, term, trunc, info2 = env.step(action)
            done = term or trunc
            frames.append(dict(state=info["robot_state"], env_state=info["environment_state"],
                               action=u.command_of(action),
                               reward=reward, done=done, success=info2["is_success"], image=image))
            obs, info = obs2, info2
        eps.append(frames)
    seconds = time.perf_counter() - t0
    env.close()
    return seconds, eps


def lerobot_alone(task: str, eps: list[list[dict]], camera, root: Path, durable: bool = False) -> float:
    """Seconds LeRobot takes to write the frames itself: with ``durable`` a finalize after every
    episode, each into new files (the least any crash-safe recorder must do), else one at the end."""
    env = make_env(task)
    features, fps = dataset_features(env, camera), int(env.metadata["render_fps"])
    env.close()
    description = get_task(task).description
    LeRobotDataset = _lerobot()
    t0 = time.perf_counter()
    ds = LeRobotDataset.create(repo_id_for(root), fps=fps, features=features, root=root, robot_type=ROBOT_TYPE,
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
            runs = []  # per repeat: env, LeRobot finalising once, LeRobot finalising every episode, bc2rl
            for r in range(args.repeats):
                t_env, eps = env_alone(args.task, args.episodes, camera)
                t_write = lerobot_alone(args.task, eps, camera, tmp / f"lerobot_{len(rows)}_{r}")
                t_durable = lerobot_alone(args.task, eps, camera, tmp / f"durable_{len(rows)}_{r}", durable=True)
                t_rec, frames = bc2rl_record(args.task, args.episodes, camera, tmp / f"bc2rl_{len(rows)}_{r}")
                runs.append((t_env, t_write, t_durable, t_rec))
            assert frames == sum(len(e) for e in eps), "the recording and the timed episodes differ"
            t_env, t_write, t_durable, t_rec = np.min(runs, axis=0)
            overhead = t_rec / (t_env + t_durable) - 1.0
            vs_once = t_rec / (t_env + t_write) - 1.0
            durability = (t_durable - t_write) / (t_env + t_write)
            rows.append((label, frames, t_env, t_write, t_durable, t_rec, overhead, vs_once, durability))
            print(f"{label}: {frames} frames; env+expert {frames / t_env:,.0f} fps, LeRobot writing alone "
                  f"{frames / t_durable:,.0f} fps finalising each episode ({frames / t_write:,.0f} finalising once), "
                  f"bc2rl record {frames / t_rec:,.0f} fps; overhead {overhead:.1%} ({vs_once:.1%} over finalising once, "
                  f"{durability:.1%} of it LeRobot's own per-episode finalize)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    lines = [
        "## Recording speed (`benchmarks/record_speed.py`)",
        "",
        f"Command: `python benchmarks/record_speed.py --episodes {args.episodes} --repeats {args.repeats} --task {args.task}`."
        f" Machine: {machine()}. Fastest of {args.repeats} runs each.",
        "Expert source, seeded episodes. *LeRobot alone* writes the same frames through the same calls as bc2rl's",
        "recorder: `add_frame`, then `save_episode` and `finalize` after every episode (each episode into new files). That",
        "is the least any recorder must ask of LeRobot for a crash to lose at most one episode, since LeRobot's parquet",
        "files are unreadable until `finalize`. bc2rl adds the recording loop and publishing each episode atomically into",
        "the dataset. Overhead = recording time ÷ (env-and-expert time + LeRobot-alone time) − 1. Target ≤ 20 %.",
        "",
        "For reference, *finalising once* is LeRobot writing as `lerobot-record` does (one `finalize` at the end: a crash",
        "before it leaves every parquet file unreadable). *Over finalising once* is bc2rl's recording time against env +",
        "that, and the last column is the part of it LeRobot itself spends finalising after every episode.",
        "",
        "| dataset | frames | env + expert, fps | LeRobot alone, fps | bc2rl `record`, fps | overhead | target "
        "| LeRobot finalising once, fps | over finalising once | of which LeRobot's per-episode finalize |",
        "|---|---:|---:|---:|---:|---:|---|---:|---:|---:|",
    ]
    for label, frames, t_env, t_write, t_durable, t_rec, overhead, vs_once, durability in rows:
        lines.append(f"| {label} | {frames} | {frames / t_env:,.0f} | {frames / t_durable:,.0f} | {frames / t_rec:,.0f} "
                     f"| {overhead:.1%} | {'met' if overhead <= 0.20 else 'missed'} | {frames / t_write:,.0f} "
                     f"| {vs_once:.1%} | {durability:.1%} |")
    print("wrote", write_section("record_speed", "\n".join(lines)))


if __name__ == "__main__":
    main()
