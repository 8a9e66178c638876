"""LeRobot v3.0 datasets of valve-task episodes, written and read through LeRobot's own API.

Every finished episode is made durable at once: the writer calls ``save_episode()`` and then
``finalize()`` (without which LeRobot's parquet files are unreadable), and the next episode goes
into new parquet files (see :func:`_continue_after_finalize`). A crash, Ctrl-C or SIGKILL then
loses at most the episode being recorded.

Beside LeRobot's files, ``meta/bc2rl.json`` (ours, written atomically) keeps what LeRobot has no
place for: the task, the env kwargs and each episode's seed and initial configuration, so any
episode can be replayed exactly.
"""

from __future__ import annotations

import json
import os
import shutil
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from bc2rl.envs import get_task
from bc2rl.envs.kinematics import ARM_JOINTS

SIDECAR = Path("meta") / "bc2rl.json"
SIDECAR_FORMAT = 1
ROBOT_TYPE = "openmanipulator_x"


class DatasetError(Exception):
    """A dataset that cannot be used as asked; the message says why and what to do."""


def _lerobot():
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local dataset never needs the hub
    # One "Map" bar per saved episode drowns the operator panel, and LeRobot's SuppressProgressBars
    # re-enables them on exit: only the environment variable (read at import) keeps them off.
    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder's banner: errors only
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    warnings.filterwarnings("ignore", message="Cannot enable progress bars", category=UserWarning)
    warnings.filterwarnings("ignore", message="The video decoding and encoding capabilities of torchvision")
    warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)

    return LeRobotDataset


def repo_id_for(root: Path) -> str:
    """The repo id we give a local dataset: ``local/<folder name>``."""
    return f"local/{Path(root).resolve().name}"


def env_state_names(kind: str, env_state_dim: int) -> list[str]:
    if kind == "push":
        return ["valve_progress"]
    return ["goal_dx", "goal_dz"] if env_state_dim == 2 else ["goal_dx", "goal_dy", "goal_dz"]


def dataset_features(env, camera: tuple[int, int] | None = None) -> dict[str, dict]:
    """LeRobot feature dictionary for episodes of ``env`` (optionally with a front camera (h, w))."""
    u = env.unwrapped
    joints = [ARM_JOINTS[i] for i in u.active_idx]
    features = {
        "observation.state": {"dtype": "float32", "shape": (len(joints),), "names": joints},
        "observation.environment_state": {
            "dtype": "float32", "shape": (u.task.env_state_dim,),
            "names": env_state_names(u.kind, u.task.env_state_dim),
        },
        "action": {"dtype": "float32", "shape": (len(joints),), "names": [f"{j}.delta" for j in joints]},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if camera is not None:
        h, w = camera
        features["observation.images.front"] = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    return features


def lerobot_frame(state, env_state, action, reward: float, done: bool, success: bool, task: str,
                  image: np.ndarray | None = None) -> dict:
    """One step as the frame dict ``LeRobotDataset.add_frame`` takes (dtypes cast as LeRobot checks them)."""
    frame = {
        "observation.state": np.asarray(state, dtype=np.float32),
        "observation.environment_state": np.asarray(env_state, dtype=np.float32),
        "action": np.asarray(action, dtype=np.float32),
        "next.reward": np.array([reward], dtype=np.float32),
        "next.done": np.array([done], dtype=bool),
        "next.success": np.array([success], dtype=bool),
        "task": task,
    }
    if image is not None:
        frame["observation.images.front"] = image
    return frame


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    return obj


def _comparable_features(features: dict) -> dict:
    return {k: {"dtype": v["dtype"], "shape": list(v["shape"]), "names": v.get("names")} for k, v in features.items()}


def read_sidecar(root: Path) -> dict | None:
    path = Path(root) / SIDECAR
    return json.loads(path.read_text()) if path.exists() else None


def _write_sidecar(root: Path, data: dict) -> None:
    path = Path(root) / SIDECAR
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=1))
    os.replace(tmp, path)  # atomic: a crash leaves the old or the new file, never half of one


def open_dataset(root: Path | str, video_backend: str = "pyav", episodes: list[int] | None = None):
    """Open a local LeRobot dataset with a one-line error if it is missing or not a LeRobot dataset."""
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"no dataset at {root}: record one with `python cli.py record --dataset {root}`")
    if not (root / "meta" / "info.json").exists():
        raise DatasetError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    try:
        return _lerobot()(repo_id_for(root), root=root, video_backend=video_backend, episodes=episodes)
    except Exception as e:  # LeRobot raises many kinds; the user needs one line
        raise DatasetError(f"{root} could not be opened as a LeRobot dataset: {type(e).__name__}: {e}") from None


class DatasetWriter:
    """Appends episodes to a LeRobot dataset, making each one durable as soon as it is saved.

    Refuses to touch an existing dataset unless ``resume`` (append; the task, env kwargs and
    features must match) or ``overwrite`` (replace it) is given.
    """

    def __init__(self, root: Path | str, task: str, env, env_kwargs: dict, camera: tuple[int, int] | None = None,
                 resume: bool = False, overwrite: bool = False) -> None:
        self.root = Path(root)
        self.spec = get_task(task)
        self.fps = int(env.metadata["render_fps"])
        self.features = dataset_features(env, camera)
        self.camera = camera
        self.env_kwargs = _jsonable(dict(env_kwargs))
        self._ds = None
        exists = self.root.exists() and any(self.root.iterdir())
        if resume and overwrite:
            raise DatasetError("--resume and --overwrite contradict each other: pass one of them")
        if exists and resume:
            self.sidecar = self._check_resumable()
        elif exists and not overwrite:
            raise DatasetError(f"{self.root} already exists: pass --resume to append to it or --overwrite to replace it")
        else:
            if exists:
                shutil.rmtree(self.root)
            self.sidecar = {"format": SIDECAR_FORMAT, "task": self.spec.name, "env_kwargs": self.env_kwargs,
                            "fps": self.fps, "features": _comparable_features(self.features), "episodes": []}

    # ------------------------------------------------------------------ checks
    def _check_resumable(self) -> dict:
        sidecar = read_sidecar(self.root)
        if sidecar is None:
            raise DatasetError(f"{self.root} was not recorded by bc2rl (no {SIDECAR}): cannot resume it")
        differences = []
        if sidecar["task"] != self.spec.name:
            differences.append(f"task {sidecar['task']} vs {self.spec.name}")
        if sidecar["env_kwargs"] != self.env_kwargs:
            differences.append(f"env options {sidecar['env_kwargs']} vs {self.env_kwargs}")
        mine = _comparable_features(self.features)
        if sidecar["features"] != mine:
            keys = sorted(set(sidecar["features"]) ^ set(mine)) or sorted(
                k for k in mine if sidecar["features"].get(k) != mine[k])
            differences.append(f"features differ in {', '.join(keys)}")
        if differences:
            raise DatasetError(f"cannot resume {self.root}: " + "; ".join(differences))
        ds = open_dataset(self.root)
        if ds.num_episodes != len(sidecar["episodes"]):
            raise DatasetError(f"{self.root}: LeRobot holds {ds.num_episodes} episodes but {SIDECAR} lists "
                               f"{len(sidecar['episodes'])}: the dataset was changed outside bc2rl")
        return sidecar

    # ------------------------------------------------------------------ writing
    @property
    def num_episodes(self) -> int:
        return len(self.sidecar["episodes"])

    def _dataset(self):
        if self._ds is None:
            if self.num_episodes == 0 and not (self.root / "meta" / "info.json").exists():
                self._ds = _lerobot().create(repo_id_for(self.root), fps=self.fps, features=self.features, root=self.root,
                                             robot_type=ROBOT_TYPE, use_videos=self.camera is not None)
            else:
                self._ds = open_dataset(self.root)
        return self._ds

    def add_frame(self, state, env_state, action, reward: float, done: bool, success: bool, image=None) -> None:
        frame = lerobot_frame(state, env_state, action, reward, done, success, self.spec.description, image)
        self._dataset().add_frame(frame)

    def save_episode(self, seed: int, configuration: dict) -> int:
        """Write the buffered episode and make it durable; returns its index."""
        ds = self._dataset()
        ds.save_episode()
        ds.finalize()
        _continue_after_finalize(ds)
        self.sidecar["episodes"].append({"episode_index": self.num_episodes, "seed": seed, "configuration": configuration})
        _write_sidecar(self.root, self.sidecar)
        return self.num_episodes - 1

    def discard_episode(self) -> None:
        """Drop the frames buffered for the current episode."""
        if self._ds is not None and self._ds.episode_buffer is not None:
            self._ds.clear_episode_buffer()

    def close(self) -> None:
        """Discard an unsaved episode (everything saved is already final); remove a dataset left empty."""
        self.discard_episode()
        self._ds = None
        if self.num_episodes == 0 and self.root.exists():
            shutil.rmtree(self.root)  # we created it and nothing was saved into it


def _continue_after_finalize(ds) -> None:
    """Let a finalised LeRobotDataset take more episodes, each in new parquet files.

    In LeRobot 0.4.4 ``finalize()`` closes the data and episode-metadata writers, but the next
    ``save_episode()`` would open new writers on the same files and truncate them. Reopening the
    dataset avoids that (LeRobot then starts new files) but costs about 0.8 s per episode, as it
    reloads everything through ``datasets``. So we point both writers at the next file, as LeRobot
    itself does when its data writer was closed for reading or a file is full.
    """
    from lerobot.datasets.utils import update_chunk_file_indices

    ds._writer_closed_for_reading = True  # LeRobot's own flag: the next episode's data goes to a new file
    latest = ds.meta.latest_episode
    chunk, file = update_chunk_file_indices(latest["meta/episodes/chunk_index"][0],
                                            latest["meta/episodes/file_index"][0], ds.meta.chunks_size)
    latest["meta/episodes/chunk_index"], latest["meta/episodes/file_index"] = [chunk], [file]


def load_arrays(ds) -> dict[str, np.ndarray]:
    """All non-video columns of an open LeRobotDataset as numpy arrays (one row per frame).

    ``observation.*`` and ``action`` come back as ``(frames, *shape)`` even when the shape is (1,)
    (LeRobot stores those as scalars); the other shape-(1,) columns (``next.*``, indices,
    timestamps) are 1-d: one value per frame.
    """
    table = ds.hf_dataset.data.table  # the Arrow table LeRobot loaded: no per-item transforms
    out = {}
    for k, v in ds.features.items():
        if v["dtype"] in ("video", "image"):
            continue
        arr = np.asarray(table.column(k).to_pylist())
        vector = k.startswith(("observation.", "action")) or tuple(v["shape"]) != (1,)
        out[k] = arr.reshape((len(arr), *v["shape"])) if vector else arr.reshape(len(arr))
    return out
