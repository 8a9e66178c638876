"""robomimic-layout HDF5 export and import of bc2rl's LeRobot datasets.

Layout (robomimic): group ``data`` with attrs ``total`` (frames) and ``env_args`` (JSON with
``env_name``, ``type``, ``env_kwargs``); ``data/demo_N`` with attr ``num_samples`` and datasets
``actions`` (N, A), ``rewards`` (N,), ``dones`` (N,), ``states`` (N, S), ``obs/<key>`` and
``next_obs/<key>``; ``mask/train`` and ``mask/valid`` list demo names as byte strings.

What robomimic has no slot for rides along where robomimic readers ignore it: ``env_args``
carries ``bc2rl`` (task name, fps), each demo's attrs carry its ``seed``, ``configuration`` (JSON)
and ``task`` string, and ``successes`` (N,) sits beside ``dones``. So LeRobot -> HDF5 -> LeRobot
keeps every value both formats hold. Camera frames are decoded into ``obs/front`` (uint8) and
re-encoded on import, which the video codec makes lossy.

``next_obs`` at the last step repeats the last observation: a LeRobot frame holds the
observation before its action, so the one after the final action is not in the dataset.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np

from bc2rl.datasets.lerobot_io import IMAGE_FEATURE, DatasetError, DatasetWriter, load_arrays, open_dataset, read_sidecar
from bc2rl.envs import TASKS, get_task, make_env
from bc2rl.envs.options import check_env_options

#: robomimic's EnvType for plain gym environments.
GYM_ENV_TYPE = 2
#: obs/<key> names for our LeRobot features.
OBS_KEYS = {"observation.state": "state", "observation.environment_state": "environment_state"}
IMAGE_KEY = "front"


def _episode_images(ds, start: int, stop: int) -> np.ndarray:
    """Decoded camera frames [start, stop) of an open dataset as uint8 (N, H, W, 3)."""
    frames = [ds[i][IMAGE_FEATURE] for i in range(start, stop)]  # (3, H, W) float in [0, 1]
    return np.stack([(f.permute(1, 2, 0).numpy() * 255.0).round().astype(np.uint8) for f in frames])


def export_hdf5(root: Path | str, out: Path | str, overwrite: bool = False, valid_fraction: float = 0.1) -> dict:
    """Write the dataset at ``root`` to ``out`` in robomimic's layout; returns a summary."""
    import h5py

    out = Path(out)
    if out.exists() and not overwrite:
        raise DatasetError(f"{out} already exists: pass --overwrite to replace it")
    ds = open_dataset(root)
    sidecar = read_sidecar(root)
    if sidecar is None:
        raise DatasetError(f"{root} was not recorded by bc2rl (no meta/bc2rl.json): its task and env options are unknown")
    spec = get_task(sidecar["task"])
    arrays = load_arrays(ds)
    tasks = ds.meta.tasks.index.tolist()
    has_images = IMAGE_FEATURE in ds.features
    ep_index = arrays["episode_index"]
    env_args = {"env_name": spec.env_id, "type": GYM_ENV_TYPE, "env_kwargs": sidecar["env_kwargs"],
                "bc2rl": {"task": spec.name, "fps": int(ds.fps), "format": 1,
                          **({"source": sidecar["source"]} if "source" in sidecar else {})}}
    tmp = out.with_name(out.name + ".part")
    out.parent.mkdir(parents=True, exist_ok=True)
    names = []
    try:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            data.attrs["total"] = int(len(ep_index))
            data.attrs["env_args"] = json.dumps(env_args)
            for k, record in enumerate(sidecar["episodes"]):
                rows = np.flatnonzero(ep_index == k)
                demo = data.create_group(f"demo_{k}")
                names.append(f"demo_{k}")
                demo.attrs["num_samples"] = len(rows)
                demo.attrs["seed"] = int(record["seed"])
                demo.attrs["configuration"] = json.dumps(record["configuration"])
                demo.attrs["task"] = tasks[int(arrays["task_index"][rows[0]])]
                demo.create_dataset("actions", data=arrays["action"][rows])
                demo.create_dataset("rewards", data=arrays["next.reward"][rows])
                demo.create_dataset("dones", data=arrays["next.done"][rows].astype(np.uint8))
                demo.create_dataset("successes", data=arrays["next.success"][rows].astype(np.uint8))
                if "is_intervention" in arrays:  # a correction session's takeovers and the policy's proposals
                    demo.create_dataset("interventions", data=arrays["is_intervention"][rows].astype(np.uint8))
                    demo.create_dataset("policy_actions", data=arrays["policy_action"][rows])
                obs = {key: arrays[feat][rows] for feat, key in OBS_KEYS.items()}
                demo.create_dataset("states", data=np.concatenate([obs["state"], obs["environment_state"]], axis=1))
                if has_images:
                    obs[IMAGE_KEY] = _episode_images(ds, int(rows[0]), int(rows[-1]) + 1)
                for key, value in obs.items():
                    demo.create_dataset(f"obs/{key}", data=value)
                    demo.create_dataset(f"next_obs/{key}", data=np.concatenate([value[1:], value[-1:]]))
            n_valid = int(round(valid_fraction * len(names))) if len(names) > 1 else 0
            mask = f.create_group("mask")
            mask.create_dataset("train", data=np.array(names[: len(names) - n_valid], dtype="S"))
            mask.create_dataset("valid", data=np.array(names[len(names) - n_valid:], dtype="S"))
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return {"episodes": len(names), "frames": int(len(ep_index)), "images": has_images}


def _demo_names(data) -> list[str]:
    return sorted((k for k in data.keys() if k.startswith("demo_")), key=lambda k: int(k.split("_")[1]))


def import_hdf5(path: Path | str, root: Path | str, overwrite: bool = False) -> dict:
    """Create a LeRobot dataset at ``root`` from a robomimic-layout HDF5 file written for a bc2rl task.

    The dataset is built in a hidden folder beside ``root`` and moved into place only when every
    demo is in, so a failed import leaves nothing half-written.
    """
    import h5py

    path, root = Path(path), Path(root)
    if root.exists() and any(root.iterdir()) and not overwrite:
        raise DatasetError(f"{root} already exists: pass --overwrite to replace it")
    if not path.exists():
        raise DatasetError(f"no HDF5 file at {path}")
    try:
        f = h5py.File(path, "r")
    except OSError as e:
        raise DatasetError(f"{path} is not an HDF5 file: {e}") from None
    with f:
        if "data" not in f or "env_args" not in f["data"].attrs:
            raise DatasetError(f"{path} is not in robomimic's layout (no data group with env_args)")
        env_args = json.loads(f["data"].attrs["env_args"])
        info = env_args.get("bc2rl") or {}
        task = info.get("task") or next((s.name for s in TASKS.values() if s.env_id == env_args.get("env_name")), None)
        if task is None:
            raise DatasetError(f"{path} was written for env {env_args.get('env_name')!r}, not a bc2rl task: "
                               f"cannot import it")
        names = _demo_names(f["data"])
        if not names:
            raise DatasetError(f"{path} holds no demos")
        env_kwargs = env_args.get("env_kwargs") or {}
        try:
            check_env_options(task, env_kwargs)
        except ValueError as e:
            raise DatasetError(f"{path}'s env_args record env options that are refused: {e}") from None
        first = f["data"][names[0]]
        camera = tuple(first[f"obs/{IMAGE_KEY}"].shape[1:3]) if f"obs/{IMAGE_KEY}" in first else None
        env = make_env(task, **env_kwargs)
        try:
            if int(info.get("fps", env.metadata["render_fps"])) != env.metadata["render_fps"]:
                raise DatasetError(f"{path} was recorded at {info['fps']} fps; the {task} env runs at "
                                   f"{env.metadata['render_fps']} fps")
            building = root.with_name(f".{root.name}.importing")
            writer = DatasetWriter(building, task, env, env_kwargs, camera=camera, overwrite=True,
                                   source=info.get("source"))
            try:
                frames = 0
                for name in names:
                    demo = f["data"][name]
                    state, env_state = demo["obs/state"][()], demo["obs/environment_state"][()]
                    actions, rewards, dones = demo["actions"][()], demo["rewards"][()], demo["dones"][()]
                    successes = demo["successes"][()] if "successes" in demo else np.zeros(len(actions), bool)
                    images = demo[f"obs/{IMAGE_KEY}"][()] if camera else None
                    for t in range(len(actions)):
                        writer.add_frame(state[t], env_state[t], actions[t], float(rewards[t]), bool(dones[t]),
                                         bool(successes[t]), None if images is None else images[t])
                    configuration = json.loads(demo.attrs["configuration"]) if "configuration" in demo.attrs else {}
                    writer.save_episode(int(demo.attrs.get("seed", -1)), configuration)
                    frames += len(actions)
                writer.close()
                if root.exists():
                    shutil.rmtree(root)
                os.replace(building, root)
            finally:
                writer.close()
                shutil.rmtree(building, ignore_errors=True)
        except ValueError as e:  # LeRobot's feature checks: shapes that do not fit the task
            raise DatasetError(f"{path} does not fit the {task} task: {e}") from None
        finally:
            env.close()
    return {"task": task, "episodes": len(names), "frames": frames, "images": camera is not None}

