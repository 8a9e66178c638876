"""The recording loop: one source of commands drives the env, and every step becomes a frame.

A command is a joint-increment vector (rad, one per active joint), or an episode control:
``end`` (save the episode), ``rerecord`` (discard it and start it again), ``stop`` (save what is
done and stop), ``estop`` (discard it, hold the arm and stop at once). Keyboard, scripted keys and the scripted expert all go through this same loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from bc2rl.datasets.lerobot_io import DatasetWriter
from bc2rl.envs.actions import command_size
from bc2rl.envs.experts import make_expert
from bc2rl.teleop.keys import KeyMap, KeySource

Command = np.ndarray | str | None


class CommandSource:
    """Interface: ``next(obs, info)`` returns a command, or None while waiting for input."""

    def next(self, obs: np.ndarray, info: dict) -> Command:
        raise NotImplementedError

    def start_episode(self) -> None:
        """An episode starts (after its reset)."""

    def frame_extras(self) -> dict | None:
        """The last command's columns beyond the demonstration's (a correction's takeover flag and the
        policy's proposal), or None."""
        return None


class KeyboardCommands(CommandSource):
    """Key presses through a :class:`KeyMap`: one joint increment per key press."""

    def __init__(self, keys: KeySource, keymap: KeyMap, delta: float, poll: float = 0.1) -> None:
        self.keys, self.keymap, self.delta, self.poll = keys, keymap, delta, poll

    def next(self, obs, info) -> Command:
        key = self.keys.read(self.poll)
        return None if key is None else self.command(key)

    def command(self, key: str) -> Command:
        """What ``key`` commands: a joint increment, a gripper command, a control, or None."""
        hit = self.keymap.lookup(key)
        if hit is None:
            return None
        if hit[0] not in ("move", "gripper"):
            return hit[0]
        cmd = np.zeros(command_size(len(self.keymap.active_joints), self.keymap.gripper), dtype=np.float32)
        if hit[0] == "gripper":
            cmd[-1] = hit[1]
        else:
            cmd[hit[1]] = hit[2] * self.delta
        return cmd


def expert_source(noise: float, style: str, seed: int) -> dict:
    """What a dataset's sidecar records (``source``) of an expert-driven session."""
    return {"source": "expert", "noise": float(noise), "style": style, "seed": int(seed)}


class ExpertCommands(CommandSource):
    """The scripted expert, with probability ``noise`` of a random action instead, driven
    precisely or by the human-like operator model (``style``, see :func:`make_expert`)."""

    def __init__(self, env, noise: float = 0.0, seed: int | None = None, style: str = "precise") -> None:
        self.env = env.unwrapped
        self.expert = make_expert(env, epsilon=noise, seed=seed, style=style)

    def next(self, obs, info) -> Command:
        return self.env.command_of(self.expert(obs, info))


@dataclass
class RecordingStats:
    saved: list[int] = field(default_factory=list)  # episode indices saved in this session
    discarded: int = 0
    frames: int = 0
    successes: int = 0
    stopped: bool = False
    lengths: list[int] = field(default_factory=list)  # frames of each saved episode
    seconds: list[float] = field(default_factory=list)  # wall time of each saved episode, from its reset


def record(env, source: CommandSource, writer: DatasetWriter, episodes: int, seed: int = 0,
           camera: tuple[int, int] | None = None, display=None, stats: RecordingStats | None = None) -> RecordingStats:
    """Record ``episodes`` episodes into ``writer``; returns what was saved (into ``stats`` if
    given, so that a caller still has it when Ctrl-C interrupts the session).

    Episode k of the dataset starts from ``env.reset(seed=seed + k)``. On Ctrl-C or any exception
    the current episode is discarded and the saved ones stay on disk; the exception propagates.
    """
    u = env.unwrapped
    stats = RecordingStats() if stats is None else stats
    writer.prepare()  # LeRobot's start-up cost is paid now, not on the first key
    started = time.perf_counter()

    def save(ep_seed: int, configuration: dict, obs, info: dict, reward: float, frames: int, ret: float) -> None:
        stats.saved.append(writer.save_episode(ep_seed, configuration))
        stats.successes += bool(info.get("is_success"))
        stats.lengths.append(frames)
        stats.seconds.append(time.perf_counter() - started)
        if display:  # the count shows the episode saved (it is on disk by now)
            display.update(obs, info, reward, frames, len(stats.saved), episodes, ret)

    try:
        while len(stats.saved) < episodes and not stats.stopped:
            ep_seed = seed + writer.num_episodes
            obs, info = env.reset(seed=ep_seed)
            started = time.perf_counter()
            configuration = info["configuration"]
            source.start_episode()
            frames = 0
            ret = 0.0
            if display:
                display.update(obs, info, 0.0, frames, len(stats.saved), episodes, ret)
            while True:
                cmd = source.next(obs, info)
                if cmd is None:
                    continue
                if isinstance(cmd, str):
                    if cmd == "estop":  # the episode is discarded; the real arm holds where it is
                        _emergency_stop(env)
                    if cmd == "rerecord":
                        writer.discard_episode()
                        stats.discarded += 1
                        obs, info = env.reset(seed=ep_seed)
                        source.start_episode()
                        started = time.perf_counter()
                        frames, ret = 0, 0.0
                        if display:
                            display.update(obs, info, 0.0, frames, len(stats.saved), episodes, ret)
                        continue
                    stats.stopped = cmd == "stop"
                    if frames:
                        save(ep_seed, configuration, obs, info, 0.0, frames, ret)
                    break
                image = u.camera_image(camera[1], camera[0]) if camera else None
                action = u.action_for(cmd)
                applied = u.command_of(action)
                next_obs, reward, terminated, truncated, next_info = env.step(action)
                writer.add_frame(info["robot_state"], info["environment_state"], applied, reward,
                                 terminated or truncated, next_info["is_success"], image, source.frame_extras())
                frames += 1
                stats.frames += 1
                ret += reward
                obs, info = next_obs, next_info
                if display:
                    display.update(obs, info, reward, frames, len(stats.saved), episodes, ret)
                if terminated or truncated:
                    save(ep_seed, configuration, obs, info, reward, frames, ret)
                    break
    finally:
        writer.close()
    return stats


def _emergency_stop(env) -> None:
    """Stop the session at once: the real arm holds its pose; the current episode is discarded."""
    from bc2rl.hardware.world import EmergencyStop

    world = env.unwrapped.world
    if world.name == "real":
        world.robot.hold()
    raise EmergencyStop("emergency stop: the arm holds where it is; the current episode was discarded")
