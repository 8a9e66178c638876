"""Residual PPO: PPO learns a correction added to a base controller's action.

The base is the task's scripted expert (``"expert"``) or a frozen BC policy (``"bc"``).

- **Discrete actions**: the policy's logits are ``base logits / temperature + residual logits``.
  A BC base's logits are its log-probabilities; the expert's are the log-probabilities of a
  one-hot softened to :data:`EXPERT_CONFIDENCE` on the expert's action (the rest shared evenly).
- **Box actions**: the action is ``clip(base action + residual mean + noise)``, the noise's
  standard deviation starting at ``std``.

The residual head (``action_net``) starts at exactly zero, so before any update the policy's
greedy action is the base's on every state. :class:`ResidualObservation` appends the base's
output to each observation (so PPO's rollout buffer replays it exactly in its updates) and
:class:`ResidualPolicy` splits it off again (:class:`ResidualExtractor`): its networks see the
observation and the base's action probabilities (or action), and :class:`ResidualHead` adds the
base term to the head's output. Every SB3 path to the action distribution goes through both, so
the policy is SB3's own otherwise and a saved model opens with ``PPO.load``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.torch_layers import MlpExtractor
from torch import nn

#: Bases a residual policy can correct.
BASES = ("expert", "bc")
#: Probability the softened one-hot of the expert's discrete action gives that action.
EXPERT_CONFIDENCE = 0.9


class ResidualError(Exception):
    """A residual run that cannot start as asked; the message says why."""


@dataclass
class ResidualSpec:
    """What a residual run corrects: the base (``expert`` or ``bc`` with ``init``, a BC run
    folder), the discrete base's temperature and the Box residual's initial standard deviation."""

    base: str
    init: str | None = None
    temperature: float = 1.0
    std: float = 0.1

    def __post_init__(self) -> None:
        if self.base not in BASES:
            raise ResidualError(f"unknown residual base {self.base!r}: choose {' or '.join(BASES)}")
        if self.base == "bc" and self.init is None:
            raise ResidualError("--residual bc needs --init, the BC run whose policy is the base")
        if self.base == "expert" and self.init is not None:
            raise ResidualError("--residual expert takes no --init (the base is the task's scripted expert)")
        if not self.temperature > 0 or not self.std > 0:
            raise ResidualError("--residual-temperature and --residual-std must be positive")


def base_size(action_space: spaces.Space) -> int:
    """Length of the base's output: one logit per discrete action, or the Box action."""
    if isinstance(action_space, spaces.Discrete):
        return int(action_space.n)
    if isinstance(action_space, spaces.Box) and len(action_space.shape) == 1:
        return int(action_space.shape[0])
    raise ResidualError(f"residual PPO needs a Discrete or 1-D Box action space, not {action_space}")


class ResidualObservation(gym.ObservationWrapper):
    """Appends the base's output to each observation: its logits (Discrete) or action (Box),
    computed on the state the observation comes from."""

    def __init__(self, env: gym.Env, spec: ResidualSpec) -> None:
        super().__init__(env)
        self.residual = spec
        self.discrete = isinstance(env.action_space, spaces.Discrete)
        k = base_size(env.action_space)
        low, high = (np.full(k, -np.inf), np.zeros(k)) if self.discrete else (env.action_space.low, env.action_space.high)
        inner = env.observation_space
        self.observation_space = spaces.Box(np.concatenate([inner.low, low]).astype(np.float32),
                                            np.concatenate([inner.high, high]).astype(np.float32), dtype=np.float32)
        if spec.base == "expert":
            from bc2rl.envs.experts import make_expert

            self._expert = make_expert(env)
            self._soft = np.full(k, math.log((1 - EXPERT_CONFIDENCE) / (k - 1)), dtype=np.float32) if self.discrete else None
        else:
            from bc2rl.bc.trainer import BCError, load_bc

            try:
                self._bc = load_bc(spec.init)[0]
            except BCError as e:
                raise ResidualError(str(e)) from None

    def base_output(self, obs: np.ndarray) -> np.ndarray:
        """The base's logits (Discrete) or action (Box) on the env's current state."""
        if self.residual.base == "expert":
            action = self._expert()
            if not self.discrete:
                return np.asarray(action, dtype=np.float32)
            out = self._soft.copy()
            out[int(action)] = math.log(EXPERT_CONFIDENCE)
            return out
        with th.no_grad():
            dist = self._bc.get_distribution(th.as_tensor(obs, dtype=th.float32)[None]).distribution
            out = dist.logits if self.discrete else dist.mean  # Categorical's logits are log-probabilities
        out = out[0].numpy().astype(np.float32)
        return out if self.discrete else np.clip(out, self.action_space.low, self.action_space.high)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        return np.concatenate([observation, self.base_output(observation)]).astype(np.float32)


class ResidualExtractor(MlpExtractor):
    """SB3's ``MlpExtractor`` on observations ending with the base's output: the networks see the
    observation and the base's probabilities (Discrete) or action (Box), and the actor's latent
    carries the base term (logits / temperature, or the action) on to :class:`ResidualHead`."""

    def __init__(self, feature_dim: int, *args, base_size: int, discrete: bool, temperature: float, **kwargs) -> None:
        super().__init__(feature_dim, *args, **kwargs)
        self.base_size, self.discrete, self.temperature = base_size, discrete, temperature

    def _split(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        raw, base = features[..., :-self.base_size], features[..., -self.base_size:]
        shown = th.softmax(base, dim=-1) if self.discrete else base
        term = base / self.temperature if self.discrete else base
        return th.cat([raw, shown], dim=-1), term

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        seen, term = self._split(features)
        return th.cat([self.policy_net(seen), term], dim=-1)

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        return self.value_net(self._split(features)[0])


class ResidualHead(nn.Module):
    """The residual head: a linear layer on the actor's latent, plus the base term it carries."""

    def __init__(self, linear: nn.Linear, base_size: int) -> None:
        super().__init__()
        self.linear, self.base_size = linear, base_size

    def forward(self, latent: th.Tensor) -> th.Tensor:
        return self.linear(latent[..., :-self.base_size]) + latent[..., -self.base_size:]


class ResidualPolicy(ActorCriticPolicy):
    """SB3's ``ActorCriticPolicy`` for residual PPO (observations from :class:`ResidualObservation`,
    ``base_size`` values of base output at their end). Its head starts at exactly zero, so its
    greedy action starts as the base's."""

    def __init__(self, *args, base_size: int, temperature: float = 1.0, **kwargs) -> None:
        self.base_size, self.temperature = int(base_size), float(temperature)
        super().__init__(*args, **kwargs)
        if not isinstance(self.action_space, (spaces.Discrete, spaces.Box)):
            raise ResidualError(f"residual PPO needs a Discrete or Box action space, not {self.action_space}")
        self.action_net = ResidualHead(self.action_net, self.base_size)  # the optimiser already holds its parameters
        with th.no_grad():
            self.action_net.linear.weight.zero_()
            self.action_net.linear.bias.zero_()

    def _build_mlp_extractor(self) -> None:
        self.mlp_extractor = ResidualExtractor(self.features_dim, net_arch=self.net_arch, activation_fn=self.activation_fn,
                                               device=self.device, base_size=self.base_size,
                                               discrete=isinstance(self.action_space, spaces.Discrete),
                                               temperature=self.temperature)

    def _get_constructor_parameters(self) -> dict:
        return {**super()._get_constructor_parameters(), "base_size": self.base_size, "temperature": self.temperature}
