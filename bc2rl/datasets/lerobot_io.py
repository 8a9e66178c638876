"""LeRobot v3.0 datasets of valve-task episodes, written and read through LeRobot's own API.

Every finished episode is made durable at once, and the dataset on disk is a complete LeRobot
dataset at every instant, so a crash, Ctrl-C or SIGKILL loses at most the episode being recorded:

- LeRobot writes into a private working copy beside the dataset (``.<name>.recording``). After
  each episode it runs ``save_episode()`` and ``finalize()`` there (without ``finalize()`` LeRobot's
  parquet files are unreadable), and the next episode goes into new parquet files
  (:func:`_continue_after_finalize`).
- The files that episode added or changed are then published into the dataset: all are copied
  beside their places under hidden names, then renamed over them back to back, with
  ``meta/info.json`` (LeRobot's episode count) last: its rename commits the episode. The
  episode's line in our episode log, appended first, names those files, so the next writer can
  finish or roll back a publication cut off (:func:`_repair`).
- The first episode builds the whole dataset in ``.<name>.publishing`` and renames it into place,
  so a new (or ``--overwrite``) dataset appears complete or not at all.
- A lock file (``.<name>.lock``, released by the kernel when the process dies) keeps two writers
  off one dataset.

Beside LeRobot's files we keep what LeRobot has no place for: ``meta/bc2rl.json`` holds the task,
env kwargs, fps and features (written once), and ``meta/bc2rl_episodes.jsonl`` one line per episode
with its seed and initial configuration, so that any episode can be replayed exactly. The log is
only ever appended to (O(1) per episode); lines beyond LeRobot's episode count are not committed.
"""

from __future__ import annotations

import fcntl
import json
import os
import shutil
import warnings
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from bc2rl.envs import get_task
from bc2rl.envs.actions import command_names
from bc2rl.messages import first_line

SIDECAR = Path("meta") / "bc2rl.json"
EPISODE_LOG = Path("meta") / "bc2rl_episodes.jsonl"
SIDECAR_FORMAT = 2
_ENTRY_KEYS = ("episode_index", "seed", "configuration")
ROBOT_TYPE = "openmanipulator_x"
#: LeRobot's ``robot_type`` of a dataset by the world it was recorded in (the sidecar's ``world``
#: says it too; datasets from before it are simulated), so that sim and real data never mix silently.
ROBOT_TYPES = {"sim": "openmanipulator_x_sim", "real": ROBOT_TYPE}


class DatasetError(Exception):
    """A dataset that cannot be used as asked; the message says why and what to do."""


def _lerobot():
    os.environ.setdefault("HF_HUB_OFFLINE", "1")  # a local dataset never needs the hub
    # One "Map" bar per saved episode drowns the operator panel, and LeRobot's SuppressProgressBars
    # re-enables them on exit: only the environment variable (read at import) keeps them off.
    os.environ.setdefault("HF_DATASETS_DISABLE_PROGRESS_BARS", "1")
    os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder's banner: errors only
    import av
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    # LeRobot hands FFmpeg's log back to FFmpeg's own printer after each encode, which then prints
    # the mp4 muxer's notes ("Starting second pass") over the operator panel: warnings and up only.
    av.logging.set_libav_level(av.logging.WARNING)

    warnings.filterwarnings("ignore", message="Cannot enable progress bars", category=UserWarning)
    warnings.filterwarnings("ignore", message="The video decoding and encoding capabilities of torchvision")
    warnings.filterwarnings("ignore", message="Converting input from bool", category=RuntimeWarning)

    return LeRobotDataset


#: The camera's feature (``--camera``).
IMAGE_FEATURE = "observation.images.front"


@contextmanager
def no_progress_bars():
    """Hugging Face datasets' progress bars off within the block ("Map: 100%|…" after every saved
    episode would print into the operator's panel), as they were after it."""
    import datasets

    was_disabled = datasets.are_progress_bars_disabled()
    datasets.disable_progress_bars()
    try:
        yield
    finally:
        if not was_disabled:
            datasets.enable_progress_bars()


@contextmanager
def own_scheduling():
    """Keep this thread's CPU scheduling across LeRobot's video encoding.

    LeRobot encodes with SVT-AV1, which, in a process run as root, moves the calling thread to
    real-time scheduling (SCHED_FIFO, priority 99) and leaves it there: everything the process
    computes afterwards, and every process it starts, would then starve the rest of the machine (a
    recording's PyBullet GUI took both cores and stopped answering)."""
    get = getattr(os, "sched_getscheduler", None)
    before = (get(0), os.sched_getparam(0)) if get else None
    try:
        yield
    finally:
        if before and get(0) != before[0]:
            os.sched_setscheduler(0, *before)


def repo_id_for(root: Path) -> str:
    """The repo id we give a local dataset: ``local/<folder name>``."""
    return f"local/{Path(root).resolve().name}"


#: A correction session's columns (bc2rl.teleop.corrections): whether the operator took over the
#: step (HIL-SERL's name) and the command the policy proposed.
CORRECTION_FEATURES = ("is_intervention", "policy_action")


def dataset_features(env, camera: tuple[int, int] | None = None, corrections: bool = False) -> dict[str, dict]:
    """LeRobot feature dictionary for episodes of ``env`` (optionally with a front camera (h, w), and
    with a correction session's :data:`CORRECTION_FEATURES`)."""
    u = env.unwrapped
    state = list(u.obs_layout.state_names)
    action = command_names(u.active_joints, u.gripper_actions)
    features = {
        "observation.state": {"dtype": "float32", "shape": (len(state),), "names": state},
        "observation.environment_state": {
            "dtype": "float32", "shape": (u.obs_layout.env_state_dim,),
            "names": list(u.obs_layout.env_state_names),
        },
        "action": {"dtype": "float32", "shape": (len(action),), "names": action},
        "next.reward": {"dtype": "float32", "shape": (1,), "names": None},
        "next.done": {"dtype": "bool", "shape": (1,), "names": None},
        "next.success": {"dtype": "bool", "shape": (1,), "names": None},
    }
    if corrections:
        features["is_intervention"] = {"dtype": "bool", "shape": (1,), "names": None}
        features["policy_action"] = {"dtype": "float32", "shape": (len(action),), "names": action}
    if camera is not None:
        h, w = camera
        features[IMAGE_FEATURE] = {"dtype": "video", "shape": (h, w, 3), "names": ["height", "width", "channels"]}
    return features


def lerobot_frame(state, env_state, action, reward: float, done: bool, success: bool, task: str,
                  image: np.ndarray | None = None, extras: dict | None = None) -> dict:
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
        frame[IMAGE_FEATURE] = image
    if extras:
        frame["is_intervention"] = np.array([bool(extras["is_intervention"])], dtype=bool)
        frame["policy_action"] = np.asarray(extras["policy_action"], dtype=np.float32)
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


def _damaged(path: Path, e: Exception) -> DatasetError:
    return DatasetError(f"{path} is damaged ({type(e).__name__}: {first_line(e)}): restore the dataset from a copy, "
                        "or record it again")


def _read_json(path: Path) -> Any:
    """A JSON file of the dataset's, or a one-line DatasetError where it cannot be read."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise _damaged(path, e) from None


def _info_total(root: Path) -> int:
    """LeRobot's committed episode count (``meta/info.json``)."""
    path = Path(root) / "meta" / "info.json"
    if not path.exists():
        raise DatasetError(f"{root} is not a LeRobot dataset (no meta/info.json)")
    info = _read_json(path)
    try:
        return int(info["total_episodes"])
    except (TypeError, KeyError, ValueError) as e:
        raise _damaged(path, e) from None


def _has_uncommitted_frames(root: Path, total: int) -> bool:
    """Whether the episode log lists more episodes than ``meta/info.json`` commits (a publication
    a crash cut off, whose frames may already be in the data files)."""
    log = Path(root) / EPISODE_LOG
    return log.exists() and len(_log_lines(root)) > total


def _parse_log(text: str) -> list[dict]:
    """The episode log's complete lines (a last line without its newline was cut off by a crash)."""
    lines = [json.loads(line) for line in text.split("\n")[:-1]]
    if not all(isinstance(line, dict) for line in lines):
        raise ValueError("a line is not an object")
    return lines


def _log_text(lines: list[dict]) -> str:
    return "".join(json.dumps(_jsonable(line)) + "\n" for line in lines)


def _log_lines(root: Path) -> list[dict]:
    path = Path(root) / EPISODE_LOG
    if not path.exists():
        return []
    try:
        return _parse_log(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise _damaged(path, e) from None


def read_sidecar(root: Path) -> dict | None:
    """Our metadata and the committed episodes' seeds and configurations; None if bc2rl did not record it."""
    path = Path(root) / SIDECAR
    if not path.exists():
        return None
    data = _read_json(path)
    if not isinstance(data, dict):
        raise _damaged(path, ValueError("not an object"))
    if data.get("format") != SIDECAR_FORMAT:
        raise DatasetError(f"{path} is in bc2rl's sidecar format {data.get('format')}; this version reads format "
                           f"{SIDECAR_FORMAT}: record the dataset again")
    committed = _log_lines(root)[:_info_total(root)]
    data["episodes"] = [{k: line[k] for k in _ENTRY_KEYS} for line in committed]
    return data


def recorded_reward_mode(sidecar: dict) -> str:
    """The reward mode a dataset's ``next.reward`` was recorded in: the sidecar's ``reward_mode``, or
    (datasets recorded before it was kept) its env options' with the env's default."""
    from bc2rl.envs.options import with_defaults

    return sidecar.get("reward_mode") or with_defaults(sidecar.get("env_kwargs", {}))["reward_mode"]


def _write_atomic(path: Path, text: str) -> None:
    tmp = _part(path)
    tmp.write_text(text)
    os.replace(tmp, path)  # a crash leaves the old or the new file, never half of one


def _write_sidecar(root: Path, header: dict, lines: list[dict]) -> None:
    """Write the header and the whole episode log (a new dataset; recording then only appends)."""
    _write_atomic(Path(root) / SIDECAR, json.dumps(_jsonable({k: v for k, v in header.items() if k != "episodes"}),
                                                   indent=1))
    _write_atomic(Path(root) / EPISODE_LOG, _log_text(lines))


def _append_log(root: Path, line: dict) -> None:
    with open(Path(root) / EPISODE_LOG, "a") as f:
        f.write(_log_text([line]))


def _beside(root: Path, what: str) -> Path:
    """A hidden sibling of the dataset folder: ``.<name>.<what>``."""
    root = Path(root)
    return root.parent / f".{root.name}.{what}"


def _part(path: Path) -> Path:
    return path.with_name(f".{path.name}.part")  # LeRobot globs ``*.parquet``: it never sees these


def _prev(path: Path) -> Path:
    return path.with_name(f".{path.name}.prev")


def _signature(path: Path) -> tuple[int, int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_ino, st.st_size, st.st_mtime_ns


def _all_files(root: Path) -> list[str]:
    """Every file under ``root`` (LeRobot's temporary ``images/`` aside), relative to it."""
    out = []
    for dirpath, dirnames, filenames in os.walk(root):
        if dirpath == str(root):
            dirnames[:] = [d for d in dirnames if d != "images"]
        out += [(Path(dirpath, name)).relative_to(root).as_posix() for name in filenames]
    return out


def _episode_files(ds) -> list[str]:
    """The files LeRobot may have written for its latest episode: its data, episode-metadata and
    video files and everything directly in ``meta/``. Call after ``finalize()`` and before
    :func:`_continue_after_finalize` moves the indices on."""
    from lerobot.datasets.utils import DEFAULT_EPISODES_PATH

    meta, latest = ds.meta, ds.meta.latest_episode
    files = [p.relative_to(ds.root).as_posix() for p in (ds.root / "meta").iterdir() if p.is_file()]
    files.append(meta.data_path.format(chunk_index=ds.latest_episode["data/chunk_index"],
                                       file_index=ds.latest_episode["data/file_index"]))
    files.append(DEFAULT_EPISODES_PATH.format(chunk_index=latest["meta/episodes/chunk_index"][0],
                                              file_index=latest["meta/episodes/file_index"][0]))
    for key in meta.video_keys:
        files.append(meta.video_path.format(video_key=key, chunk_index=latest[f"videos/{key}/chunk_index"][0],
                                            file_index=latest[f"videos/{key}/file_index"][0]))
    return files


def _publish_order(rel: str) -> int:
    """Videos, then frames, then episode metadata, then the rest, then ``meta/info.json`` (the commit)."""
    if rel == "meta/info.json":
        return 4
    for rank, prefix in enumerate(("videos/", "data/", "meta/episodes/")):
        if rel.startswith(prefix):
            return rank
    return 3


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)
    except OSError:  # a file system without hard links
        shutil.copyfile(src, dst)


def _copy_beside(src: Path, dst: Path) -> None:
    """Copy ``src`` to ``dst``'s hidden ``.part`` name (LeRobot may rewrite ``src`` in place later)."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(src, _part(dst))


def _repair(root: Path) -> None:
    """Finish or roll back a publication that a crash cut off, from the episode log.

    Log lines beyond ``meta/info.json``'s episode count were never committed: the files they list
    as new are removed and the ones they replaced restored. Of a committed last line only the
    backups are left to remove.
    """
    root = Path(root)
    path = root / EPISODE_LOG
    if not path.exists():
        return
    raw = path.read_text()
    lines = _parse_log(raw)
    total = _info_total(root)
    committed, cut = lines[:total], lines[total:]
    for line in committed[-1:] + cut:
        for rel in line["new"] + line["replaced"]:
            _part(root / rel).unlink(missing_ok=True)
    for line in committed[-1:]:
        for rel in line["replaced"]:
            _prev(root / rel).unlink(missing_ok=True)
    for line in cut:
        for rel in line["new"]:
            (root / rel).unlink(missing_ok=True)
        for rel in line["replaced"]:
            if _prev(root / rel).exists():
                os.replace(_prev(root / rel), root / rel)
    if cut or not raw.endswith("\n") and raw:
        _write_atomic(path, _log_text(committed))


def _clone_for_writing(src: Path, dst: Path) -> None:
    """``dst`` as a working copy of dataset ``src`` for LeRobot to append to.

    LeRobot rewrites the files directly in ``meta/`` in place, so those are copied. It never
    touches an earlier episode's data, metadata or video file again (a resumed dataset gets new
    files), so those are hard links: no extra disk space. Our hidden journal files stay behind.
    """
    def link_unless_meta(s: str, d: str) -> None:
        (shutil.copyfile if Path(s).parent == src / "meta" else _link_or_copy)(s, d)

    shutil.copytree(src, dst, ignore=shutil.ignore_patterns(".*"), copy_function=link_unless_meta)


def open_dataset(root: Path | str, video_backend: str = "pyav", episodes: list[int] | None = None,
                 repo_id: str | None = None):
    """Open a local LeRobot dataset with a one-line error if it is missing or not a LeRobot dataset.

    Only committed episodes are read (by default all that ``meta/info.json`` counts): a recording
    killed while publishing an episode can leave that episode's frames in the data files until
    ``record --resume`` rolls it back, and they are not part of the dataset."""
    root = Path(root)
    if not root.exists():
        raise DatasetError(f"no dataset at {root}: record one with `python cli.py record --dataset {root}`")
    total = _info_total(root)
    if total == 0:  # LeRobot would look for the missing files on the hub
        raise DatasetError(f"{root} holds no episodes: record into it with `python cli.py record --dataset {root} --overwrite`")
    if episodes is None and _has_uncommitted_frames(root, total):
        episodes = list(range(total))
    try:
        return _lerobot()(repo_id or repo_id_for(root), root=root, video_backend=video_backend, episodes=episodes)
    except Exception as e:  # LeRobot raises many kinds, some over several lines; the user needs one
        raise DatasetError(f"{root} could not be opened as a LeRobot dataset ({type(e).__name__}: {first_line(e)}): "
                           "restore "
                           "it from a copy, or record it again") from None


class DatasetWriter:
    """Appends episodes to a LeRobot dataset, publishing each one atomically as soon as it is saved.

    Refuses to touch an existing dataset unless ``resume`` (append; the task, env kwargs and
    features must match) or ``overwrite`` (replace it, once the first new episode is saved) is given.
    """

    def __init__(self, root: Path | str, task: str, env, env_kwargs: dict, camera: tuple[int, int] | None = None,
                 resume: bool = False, overwrite: bool = False, source: dict | None = None,
                 corrections: bool = False) -> None:
        self.root = Path(root)
        self.spec = get_task(task)
        self.fps = int(env.metadata["render_fps"])
        self.features = dataset_features(env, camera, corrections)
        self.corrections = corrections
        self.camera = camera
        self.env_kwargs = _jsonable(dict(env_kwargs))
        self.world = getattr(env.unwrapped, "world", None)
        self.world = "sim" if self.world is None else self.world.name
        #: what next.reward holds (the env's resolved reward_mode), so that RL can tell it from its own
        self.reward_mode = getattr(env.unwrapped, "reward_mode", None) or recorded_reward_mode(
            {"env_kwargs": self.env_kwargs})
        self._ds = None
        self._work = _beside(self.root, "recording")  # where LeRobot writes
        self._published: dict[str, tuple[int, int, int]] = {}  # work-copy files as last published
        if resume and overwrite:
            raise DatasetError("--resume and --overwrite contradict each other: pass one of them")
        self._lock = self._acquire_lock()
        try:
            exists = self.root.exists() and any(self.root.iterdir())
            if exists and not (resume or overwrite):
                raise DatasetError(f"{self.root} already exists: pass --resume to append to it or --overwrite "
                                   f"to replace it")
            for stale in (self._work, _beside(self.root, "publishing")):  # left by a killed writer
                shutil.rmtree(stale, ignore_errors=True)
            self._appending = exists and resume  # else the first saved episode creates (or replaces) the dataset
            if self._appending:
                _repair(self.root)
                self.sidecar = self._check_resumable()
            else:
                self.sidecar = {"format": SIDECAR_FORMAT, "task": self.spec.name, "env_kwargs": self.env_kwargs,
                                "fps": self.fps, "features": _comparable_features(self.features), "episodes": [],
                                "world": self.world, "robot_type": ROBOT_TYPES[self.world],
                                "reward_mode": self.reward_mode}
                if source is not None:  # who drove the first session (keys, or the expert and its settings)
                    self.sidecar["source"] = _jsonable(dict(source))
        except BaseException:
            self._release_lock()
            raise

    # ------------------------------------------------------------------ checks
    def _acquire_lock(self):
        self.root.parent.mkdir(parents=True, exist_ok=True)
        lock = open(_beside(self.root, "lock"), "w")
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            lock.close()
            raise DatasetError(f"another bc2rl process is writing to {self.root}: wait for it to finish "
                               f"or record into another folder") from None
        return lock

    def _release_lock(self) -> None:
        if self._lock is not None:
            _beside(self.root, "lock").unlink(missing_ok=True)
            self._lock.close()  # the kernel also drops the lock if the process dies
            self._lock = None

    def _check_resumable(self) -> dict:
        sidecar = read_sidecar(self.root)
        if sidecar is None:
            raise DatasetError(f"{self.root} was not recorded by bc2rl (no {SIDECAR}): cannot resume it")
        differences = []
        if sidecar.get("world", "sim") != self.world:
            differences.append(f"it was recorded on the {sidecar.get('world', 'sim')} arm and this session runs on the "
                               f"{self.world} one (record into another folder)")
        if sidecar["task"] != self.spec.name:
            differences.append(f"task {sidecar['task']} vs {self.spec.name}")
        if sidecar["env_kwargs"] != self.env_kwargs:
            differences.append(f"env options {sidecar['env_kwargs']} vs {self.env_kwargs}")
        elif recorded_reward_mode(sidecar) != self.reward_mode:
            differences.append(f"reward mode {recorded_reward_mode(sidecar)} vs {self.reward_mode}")
        mine = _comparable_features(self.features)
        if sidecar["features"] != mine:
            keys = sorted(set(sidecar["features"]) ^ set(mine)) or sorted(
                k for k in mine if sidecar["features"].get(k) != mine[k])
            differences.append(f"features differ in {', '.join(keys)}")
        if differences:
            raise DatasetError(f"cannot resume {self.root}: " + "; ".join(differences))
        if (count := _info_total(self.root)) != len(sidecar["episodes"]):
            raise DatasetError(f"{self.root}: LeRobot holds {count} episodes but {EPISODE_LOG} lists "
                               f"{len(sidecar['episodes'])}: the dataset was changed outside bc2rl")
        open_dataset(self.root)  # LeRobot must be able to read what we append to
        return sidecar

    # ------------------------------------------------------------------ writing
    @property
    def num_episodes(self) -> int:
        return len(self.sidecar["episodes"])

    def _dataset(self):
        if self._ds is None:
            if self._appending:
                _clone_for_writing(self.root, self._work)
                self._published = {rel: _signature(self._work / rel) for rel in _all_files(self._work)}
                self._ds = open_dataset(self._work, repo_id=repo_id_for(self.root))
            else:
                self._ds = _lerobot().create(repo_id_for(self.root), fps=self.fps, features=self.features,
                                             root=self._work, robot_type=ROBOT_TYPES[self.world], use_videos=self.camera is not None)
        return self._ds

    def prepare(self) -> None:
        """Do now what the first frame would otherwise wait for (seconds: importing LeRobot, creating
        or opening the working copy, its buffers and image writer), so that the first key answers at
        once: add one blank frame and drop it. The dataset itself is not touched."""
        blank = {k: np.zeros(v["shape"], dtype=np.uint8 if v["dtype"] == "video" else v["dtype"])
                 for k, v in self.features.items()}
        extras = {"is_intervention": False, "policy_action": blank["action"]} if self.corrections else None
        self.add_frame(blank["observation.state"], blank["observation.environment_state"], blank["action"], 0.0,
                       False, False, blank.get(IMAGE_FEATURE), extras)
        self.discard_episode()

    def add_frame(self, state, env_state, action, reward: float, done: bool, success: bool, image=None,
                  extras: dict | None = None) -> None:
        if bool(extras) != self.corrections:
            raise DatasetError("a correction session's frames carry is_intervention and policy_action, and only they do")
        frame = lerobot_frame(state, env_state, action, reward, done, success, self.spec.description, image, extras)
        self._dataset().add_frame(frame)

    def save_episode(self, seed: int, configuration: dict) -> int:
        """Write the buffered episode and publish it into the dataset; returns its index."""
        ds = self._dataset()
        with no_progress_bars():
            with own_scheduling():  # the videos are encoded here
                ds.save_episode()
                ds.finalize()
            touched = _episode_files(ds)
            _continue_after_finalize(ds)
        entry = {"episode_index": self.num_episodes, "seed": seed, "configuration": _jsonable(configuration)}
        if self._appending:
            self._publish(entry, touched)
        else:
            self._publish_first(entry)
        self.sidecar["episodes"].append(entry)
        return self.num_episodes - 1

    def _publish_first(self, entry: dict) -> None:
        """Build the dataset beside its place and rename it in: it appears complete or not at all."""
        building = _beside(self.root, "publishing")
        files = _all_files(self._work)
        for rel in files:
            (building / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(self._work / rel, building / rel)
        _write_sidecar(building, self.sidecar, [{**entry, "new": [], "replaced": []}])
        if self.root.exists():
            shutil.rmtree(self.root)  # --overwrite: the old dataset goes only once a new episode is saved
        os.replace(building, self.root)
        self._published = {rel: _signature(self._work / rel) for rel in files}
        self._appending = True

    def _publish(self, entry: dict, touched: list[str]) -> None:
        """Copy the files the episode added or changed into the dataset, ``meta/info.json`` last."""
        signatures = {rel: _signature(self._work / rel) for rel in touched}
        changed = sorted((rel for rel, sig in signatures.items() if self._published.get(rel) != sig),
                         key=_publish_order)
        if "meta/info.json" not in changed:
            raise RuntimeError("LeRobot saved an episode without updating meta/info.json")
        new = [rel for rel in changed if not (self.root / rel).exists()]
        replaced = [rel for rel in changed if rel not in new]
        _append_log(self.root, {**entry, "new": new, "replaced": replaced})  # the journal comes first
        backups = [rel for rel in replaced if rel != "meta/info.json"]  # once info.json is replaced, it stays
        for rel in backups:  # kept until the commit, so that _repair can roll back
            _prev(self.root / rel).unlink(missing_ok=True)
            _link_or_copy(self.root / rel, _prev(self.root / rel))
        for rel in changed:  # the slow part first, out of LeRobot's sight
            _copy_beside(self._work / rel, self.root / rel)
        for rel in changed:  # then the renames back to back; the last one, meta/info.json, commits
            os.replace(_part(self.root / rel), self.root / rel)
        for rel in backups:
            _prev(self.root / rel).unlink()
        self._published.update(signatures)

    def discard_episode(self) -> None:
        """Drop the frames buffered for the current episode."""
        if self._ds is not None and self._ds.episode_buffer is not None:
            self._ds.clear_episode_buffer()

    def close(self) -> None:
        """Discard an unsaved episode (everything saved is already published) and remove the working copy."""
        self.discard_episode()
        self._ds = None
        shutil.rmtree(self._work, ignore_errors=True)
        self._release_lock()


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
