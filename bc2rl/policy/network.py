"""The policy definition shared by behaviour cloning and PPO: the one home of the architecture.

An architecture is a small JSON-able dict (hidden sizes, activation, ``ortho_init``) that maps to
SB3 ``ActorCriticPolicy`` keyword arguments with separate actor and critic networks, as in the
thesis (2 hidden layers × 400 units each). BC builds its network with :func:`build_policy` from
the task env's spaces, and PPO gets the same :func:`policy_kwargs`, so their ``state_dict`` keys
are equal by construction.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

ACTIVATIONS: dict[str, type[th.nn.Module]] = {"tanh": th.nn.Tanh, "relu": th.nn.ReLU, "elu": th.nn.ELU}

#: The thesis's network: separate actor and critic MLPs of 2 × 400.
DEFAULT_ARCHITECTURE: dict[str, Any] = {"hidden": [400, 400], "activation": "tanh", "ortho_init": True}

#: Parameter-name prefixes of the actor (what BC trains and warm start loads).
ACTOR_PREFIXES = ("mlp_extractor.policy_net.", "action_net.", "log_std")
#: Parameter-name prefixes of the critic.
CRITIC_PREFIXES = ("mlp_extractor.value_net.", "value_net.")


def architecture(hidden: list[int] | None = None, activation: str | None = None, ortho_init: bool | None = None) -> dict:
    """An architecture dict, defaults filled in and checked."""
    arch = dict(DEFAULT_ARCHITECTURE)
    if hidden is not None:
        arch["hidden"] = [int(h) for h in hidden]
    if activation is not None:
        arch["activation"] = activation
    if ortho_init is not None:
        arch["ortho_init"] = bool(ortho_init)
    if arch["activation"] not in ACTIVATIONS:
        raise ValueError(f"unknown activation {arch['activation']!r}: choose one of {', '.join(ACTIVATIONS)}")
    if not arch["hidden"] or min(arch["hidden"]) < 1:
        raise ValueError(f"hidden layer sizes must be positive, got {arch['hidden']}")
    return arch


def policy_kwargs(arch: dict | None = None, log_std_init: float = 0.0) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` for an architecture: separate actor (pi) and critic (vf) networks."""
    arch = architecture(**(arch or {}))
    return {
        "net_arch": {"pi": list(arch["hidden"]), "vf": list(arch["hidden"])},
        "activation_fn": ACTIVATIONS[arch["activation"]],
        "ortho_init": arch["ortho_init"],
        "log_std_init": float(log_std_init),
    }


def build_policy(observation_space: spaces.Space, action_space: spaces.Space, arch: dict | None = None,
                 log_std_init: float = 0.0, learning_rate: float = 3e-4) -> ActorCriticPolicy:
    """The ``ActorCriticPolicy`` PPO would build for these spaces and this architecture."""
    return ActorCriticPolicy(observation_space, action_space, lambda _: learning_rate,
                             **policy_kwargs(arch, log_std_init))


def actor_state_dict(policy: ActorCriticPolicy) -> dict[str, th.Tensor]:
    """The actor's parameters (those warm start copies into PPO)."""
    return {k: v.detach().clone() for k, v in policy.state_dict().items() if k.startswith(ACTOR_PREFIXES)}


def action_targets(policy: ActorCriticPolicy, obs: th.Tensor) -> th.Tensor:
    """What the MSE losses compare: action probabilities (Discrete) or the Gaussian mean (Box)."""
    dist = policy.get_distribution(obs).distribution
    return dist.probs if isinstance(policy.action_space, spaces.Discrete) else dist.mean


def demonstrated_targets(action_space: spaces.Space, actions: th.Tensor) -> th.Tensor:
    """The demonstrated actions in :func:`action_targets`' terms: one-hot (Discrete) or as they are (Box)."""
    if isinstance(action_space, spaces.Discrete):
        return th.nn.functional.one_hot(th.as_tensor(actions).long(), int(action_space.n)).float()
    return th.as_tensor(actions, dtype=th.float32)


def deterministic_actions(policy: ActorCriticPolicy, obs: np.ndarray) -> np.ndarray:
    """The policy's deterministic actions for a batch of observations."""
    with th.no_grad():
        return policy._predict(th.as_tensor(obs, dtype=th.float32, device=policy.device), deterministic=True).cpu().numpy()


def describe_space(space: spaces.Space) -> dict:
    """A JSON description of a Discrete, Box or Dict space (to check a checkpoint fits a task)."""
    if isinstance(space, spaces.Dict):
        return {"type": "Dict", "spaces": {k: describe_space(v) for k, v in space.spaces.items()}}
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n)}
    return {"type": "Box", "shape": list(space.shape), "low": np.asarray(space.low).tolist(),
            "high": np.asarray(space.high).tolist()}


def space_mismatch(trained: dict[str, dict], env) -> tuple[str, dict, dict] | None:
    """The first of the observation and action spaces whose description in ``trained`` (keys
    ``observation_space``, ``action_space``) differs from ``env``'s: (name, trained, env's), or None."""
    for name in ("observation", "action"):
        mine = describe_space(getattr(env, f"{name}_space"))
        if trained[f"{name}_space"] != mine:
            return name, trained[f"{name}_space"], mine
    return None
