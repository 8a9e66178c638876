"""A LeRobot policy (a ``pretrained_model`` folder ``lerobot-train`` wrote) acting in bc2rl's envs.

:class:`LeRobotPolicy` has SB3's ``predict`` on :class:`~bc2rl.lerobot_env.adapter.LeRobotEnv`'s
observations, and ``reset`` (the rollout loop calls it at each episode's start: LeRobot policies
keep observation and action queues), so bc2rl's evaluation runs it on the same seeded episodes as
BC and PPO. Its action is LeRobot's: a command vector, which the env maps onto its action space.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bc2rl.lerobot_env.adapter import CAMERA, command_space, observation_space

#: The files that make a folder a LeRobot pretrained policy.
PRETRAINED_FILES = ("config.json", "model.safetensors")
_IMAGE_KEY = f"observation.images.{CAMERA}"


class LeRobotPolicyError(Exception):
    """A folder that is not a LeRobot policy bc2rl can run."""


def find_pretrained(path: Path) -> Path | None:
    """The ``pretrained_model`` folder at ``path``: the folder itself, a checkpoint's, or a
    ``lerobot-train`` output folder's last checkpoint; None if ``path`` holds none."""
    path = Path(path)
    for candidate in (path, path / "pretrained_model", path / "checkpoints" / "last" / "pretrained_model"):
        if all((candidate / f).is_file() for f in PRETRAINED_FILES):
            return candidate
    return None


def _dataset_root(folder: Path) -> Path | None:
    train_config = folder / "train_config.json"
    if not train_config.exists():
        return None
    root = json.loads(train_config.read_text()).get("dataset", {}).get("root")
    return Path(root) if root else None


class LeRobotPolicy:
    """A LeRobot ``pretrained_model`` folder, loaded on the CPU with its pre- and post-processors."""

    def __init__(self, folder: Path | str, task_text: str = "") -> None:
        from lerobot.configs.policies import PreTrainedConfig
        from lerobot.policies.factory import get_policy_class, make_pre_post_processors

        self.folder = Path(folder)
        try:
            config = PreTrainedConfig.from_pretrained(str(self.folder))
            config.device = "cpu"
            self.policy = get_policy_class(config.type).from_pretrained(str(self.folder), config=config)
            self.preprocessor, self.postprocessor = make_pre_post_processors(
                config, pretrained_path=str(self.folder),
                preprocessor_overrides={"device_processor": {"device": "cpu"}})
        except Exception as e:  # LeRobot raises many kinds on a folder it cannot read
            raise LeRobotPolicyError(f"{self.folder} could not be loaded as a LeRobot policy: "
                                     f"{type(e).__name__}: {e}") from None
        self.policy.eval()
        self.type = config.type
        inputs = config.input_features
        for key in inputs:
            if key not in ("observation.state", "observation.environment_state", _IMAGE_KEY):
                raise LeRobotPolicyError(f"{self.folder} observes {key}, which bc2rl's envs do not give: train it "
                                         "on a bc2rl dataset")
        image = inputs.get(_IMAGE_KEY)
        #: (height, width) of the camera the policy observes, or None.
        self.camera: tuple[int, int] | None = tuple(image.shape[1:]) if image is not None else None
        state, env_state = inputs.get("observation.state"), inputs.get("observation.environment_state")
        self.observation_space = observation_space(state.shape[0] if state else 0,
                                                   env_state.shape[0] if env_state else 0, self.camera)
        self.action_space = command_space(config.output_features["action"].shape[0])
        #: The dataset it was trained on (from ``train_config.json``), if it says.
        self.dataset_root = _dataset_root(self.folder)
        #: The task string passed with each observation (language-conditioned policies read it).
        self.task_text = task_text

    def reset(self) -> None:
        """Clear the policy's queues: the next call starts an episode."""
        self.policy.reset()

    def predict(self, observation: dict, deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The policy's action (a command vector) for one observation of a LeRobotEnv. LeRobot
        policies have one way to act (``select_action``), so ``deterministic`` changes nothing."""
        import torch
        from lerobot.envs.utils import preprocess_observation

        batch = preprocess_observation(observation)
        batch["task"] = [self.task_text]
        with torch.inference_mode():
            action = self.postprocessor(self.policy.select_action(self.preprocessor(batch)))
        return action.cpu().numpy().reshape(-1), None
