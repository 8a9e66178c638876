"""Warm start: the BC actor's parameters loaded into SB3 PPO and checked, then prepared for PPO.

Two preparations, each measured in docs/results/warm-start.md ("A warm start that keeps learning"):

- :func:`temper_actor`: an MSE-cloned softmax is nearly one-hot, so PPO's rollouts barely explore;
  dividing the logits by a temperature that reaches a target entropy keeps every greedy action and
  sets how far PPO's rollouts stray from them;
- :func:`pretrain_value`: PPO's critic starts untrained, so its first advantages are noise that
  pushes the actor away from the cloned behaviour; regressing it first on the demonstrations' own
  discounted returns gives it the value of that behaviour.
"""

from __future__ import annotations

import numpy as np
import torch as th

from bc2rl.policy.network import (ACTOR_PREFIXES, CRITIC_PREFIXES, actor_state_dict, describe_space,
                                  deterministic_actions, space_mismatch)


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


def mean_entropy(policy, obs: np.ndarray) -> float:
    """Mean entropy (nats) of the policy's action distribution over ``obs``."""
    with th.no_grad():
        return float(policy.get_distribution(th.as_tensor(obs, dtype=th.float32)).entropy().mean())


def check_target_entropy(target_entropy: float, action_space: dict) -> None:
    """Refuse a target entropy that cannot be reached on this action space (a
    :func:`~bc2rl.policy.network.describe_space` description): Discrete only, 0 < H < log n."""
    if action_space["type"] != "Discrete":
        raise WarmStartError("--target-entropy tempers Discrete policies only (a Box policy's spread is its "
                             "log_std): pass --target-entropy 0")
    n = int(action_space["n"])
    if not 0.0 < target_entropy < float(np.log(n)):
        raise WarmStartError(f"--target-entropy must lie between 0 and log({n}) = {np.log(n):.3f} nats")


def temper_actor(policy, obs: np.ndarray, target_entropy: float) -> float:
    """Divide a Discrete actor's logits by the temperature that gives a mean entropy of
    ``target_entropy`` nats over ``obs`` (by scaling ``action_net``): above the cloned entropy
    PPO explores more around the cloned behaviour, below it PPO's rollouts come closer to the
    greedy policy's. The greedy actions stay exactly the same. Returns the temperature."""
    check_target_entropy(target_entropy, describe_space(policy.action_space))
    net = policy.action_net
    weight, bias = net.weight.detach().clone(), net.bias.detach().clone()

    def entropy_at(t: float) -> float:
        with th.no_grad():
            net.weight.copy_(weight / t)
            net.bias.copy_(bias / t)
        return mean_entropy(policy, obs)

    lo, hi = -12.0, 12.0  # log-temperatures; the mean entropy grows with the temperature: bisect
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if entropy_at(float(np.exp(mid))) < target_entropy else (lo, mid)
    t = float(np.exp(hi))
    entropy_at(t)
    return t


def discounted_returns(rewards: np.ndarray, episodes: np.ndarray, gamma: float) -> np.ndarray:
    """Each frame's discounted return to the end of its episode (frames in episode order)."""
    out = np.zeros(len(rewards), dtype=np.float64)
    running = 0.0
    for t in range(len(rewards) - 1, -1, -1):
        if t == len(rewards) - 1 or episodes[t + 1] != episodes[t]:
            running = 0.0
        running = float(rewards[t]) + gamma * running
        out[t] = running
    return out.astype(np.float32)


def pretrain_value(policy, obs: np.ndarray, returns: np.ndarray, epochs: int, batch_size: int = 64,
                   learning_rate: float = 1e-3, seed: int = 0) -> tuple[float, float]:
    """Regress the critic (``mlp_extractor.value_net`` and ``value_net``) on the demonstrations'
    discounted returns, so PPO's first advantages measure something; the actor is not touched.
    Returns the value loss (MSE) before and after."""
    params = [p for n, p in policy.named_parameters() if n.startswith(CRITIC_PREFIXES)]
    optimizer = th.optim.Adam(params, lr=learning_rate)
    x = th.as_tensor(obs, dtype=th.float32)
    y = th.as_tensor(returns, dtype=th.float32)

    def loss_on(idx) -> th.Tensor:
        return th.nn.functional.mse_loss(policy.predict_values(x[idx]).flatten(), y[idx])

    with th.no_grad():
        before = float(loss_on(slice(None)))
    gen = th.Generator().manual_seed(seed)
    for _ in range(epochs):
        order = th.randperm(len(x), generator=gen)
        for start in range(0, len(x), batch_size):
            loss = loss_on(order[start:start + batch_size])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with th.no_grad():
        after = float(loss_on(slice(None)))
    return before, after
