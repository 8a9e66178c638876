"""Warm start: the BC actor's parameters loaded into SB3 PPO, and checked before any training."""

from __future__ import annotations

import numpy as np
import torch as th

from bc2rl.rl.policy import ACTOR_PREFIXES, actor_state_dict, deterministic_actions, space_mismatch


class WarmStartError(Exception):
    """A BC policy that cannot initialise this PPO; the message says why."""


def check_compatible(meta: dict, task: str, env) -> None:
    """Refuse a BC run of another task or other spaces (one line each)."""
    if meta["task"] != task:
        raise WarmStartError(f"the BC policy was trained for {meta['task']}, not {task}: pass --task {meta['task']} "
                             f"or a BC run of {task}")
    mismatch = space_mismatch(meta, env)
    if mismatch:
        name, theirs, mine = mismatch
        raise WarmStartError(f"the BC policy's {name} space {theirs} differs from the {task} env's {mine}: "
                             f"use the env options it was trained with")


def load_actor(model, bc_policy) -> list[str]:
    """Copy the actor's parameters into ``model.policy``; returns their names. Checks every actor
    parameter was loaded, with its exact values."""
    actor = actor_state_dict(bc_policy)
    target = model.policy.state_dict()
    expected = sorted(k for k in target if k.startswith(ACTOR_PREFIXES))
    if sorted(actor) != expected:
        raise WarmStartError(f"the BC actor's parameters {sorted(actor)} do not match PPO's actor {expected}")
    for k, v in actor.items():
        if target[k].shape != v.shape:
            raise WarmStartError(f"parameter {k} has shape {tuple(v.shape)} in the BC policy but {tuple(target[k].shape)} in PPO")
    result = model.policy.load_state_dict(actor, strict=False)
    if result.unexpected_keys:
        raise WarmStartError(f"unexpected parameters {result.unexpected_keys}")
    loaded = model.policy.state_dict()
    not_loaded = [k for k, v in actor.items() if not th.equal(loaded[k].cpu(), v.cpu())]
    if not_loaded:
        raise WarmStartError(f"parameters {not_loaded} did not load")
    return sorted(actor)


def check_same_actions(model, bc_policy, probe_obs: np.ndarray) -> int:
    """Assert PPO's deterministic actions equal the BC policy's on ``probe_obs``; returns the count."""
    a = deterministic_actions(model.policy, probe_obs)
    b = deterministic_actions(bc_policy, probe_obs)
    same = np.array_equal(a, b) if a.dtype.kind in "iu" else np.allclose(a, b, atol=1e-6)
    if not same:
        raise WarmStartError("after loading, PPO's deterministic actions differ from the BC policy's on the probe batch")
    return len(probe_obs)
