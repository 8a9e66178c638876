"""PPO with the warm-start stabilisers, built on SB3's extension points (not a copy of PPO).

:class:`WarmStartPPO` is SB3's ``PPO`` plus three optional stabilisers for fine-tuning a cloned
actor, each driven by the env-step count:

- **critic warm-up** (``critic_warmup_steps``): for the first K steps the actor's parameters have
  ``requires_grad`` off, so PPO's updates train only the value function, which learns the value
  of the demonstrated behaviour before the actor moves;
- **actor learning-rate ramp** (``actor_lr_ramp_steps``): after the warm-up the actor's update is
  scaled from 0 up to 1 linearly (for Adam, scaling the update is scaling the learning rate);
- **BC regularisation** (``bc_reg_weight``, ``bc_reg_steps``): a term ``w(t) · D(actor, target)``
  on demonstration states is added to PPO's loss (its gradient joins PPO's before the optimiser
  step), with ``w`` decaying linearly to 0 over ``bc_reg_steps`` after the warm-up. The target
  (``bc_reg_target``) is the frozen BC policy's output (``bc``: holds PPO near the cloned policy)
  or the demonstrated actions themselves (``demos``: BC's own loss keeps training on the
  demonstrations while PPO learns, DAPG's demo-augmented policy gradient). ``D``
  (``bc_reg_loss``) is the MSE between outputs (action probabilities or Gaussian means), or the
  KL divergence from the target distribution to the actor's (discrete: from the target's
  probabilities, so on demonstrated actions the negative log-likelihood; Box: between Gaussians
  of the actor's standard deviation). With ``bc_reg_when`` ``unfinished`` the term is on only
  over a BC policy whose training was cut short while its loss still fell;
- **a lower actor learning rate** (``actor_lr_scale``): the actor's updates scaled by a constant
  in (0, 1] throughout (the critic's are not).

It hooks ``train()`` (freezing) and the policy optimiser's ``step`` (BC term and ramp), so the
optimiser keeps SB3's single parameter group and a saved model opens with plain ``PPO.load``.
With ``average_last`` > 0 the final model is the mean of the policy's weights (actor and critic)
after each rollout's update over the run's last ``average_last`` share
(:class:`~bc2rl.rl.averaging.WeightAveraging`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch as th
from stable_baselines3 import PPO

from bc2rl.policy.network import ACTOR_PREFIXES, action_targets
from bc2rl.rl.averaging import WeightAveraging


@dataclass
class StepDecay:
    """A schedule from ``start`` to ``end`` linearly over the first ``steps`` env steps of a run of
    ``total`` steps (SB3 schedules see progress remaining, 1 → 0)."""

    start: float
    end: float
    steps: int
    total: int

    def __call__(self, progress_remaining: float) -> float:
        done = (1.0 - progress_remaining) * self.total
        frac = min(1.0, done / max(1, self.steps))
        return self.start + (self.end - self.start) * frac


#: The divergences the BC term can measure (``Stabilisers.bc_reg_loss``) and what it measures them
#: to (``Stabilisers.bc_reg_target``).
BC_REG_LOSSES = ("mse", "kl")
BC_REG_TARGETS = ("bc", "demos")
#: When the BC term is on (``Stabilisers.bc_reg_when``): always, or only over a BC policy whose
#: training was cut short (:func:`bc2rl.bc.trainer.finished_training`; decided at the warm start).
BC_REG_WHENS = ("always", "unfinished")


@dataclass
class Stabilisers:
    critic_warmup_steps: int = 0
    actor_lr_ramp_steps: int = 0
    bc_reg_weight: float = 0.0
    bc_reg_steps: int = 0
    bc_reg_loss: str = "mse"
    bc_reg_target: str = "bc"
    bc_reg_when: str = "always"
    actor_lr_scale: float = 1.0

    def __post_init__(self) -> None:
        if self.bc_reg_loss not in BC_REG_LOSSES:
            raise ValueError(f"unknown BC term {self.bc_reg_loss!r}: choose {' or '.join(BC_REG_LOSSES)}")
        if self.bc_reg_target not in BC_REG_TARGETS:
            raise ValueError(f"unknown BC term target {self.bc_reg_target!r}: choose {' or '.join(BC_REG_TARGETS)}")
        if self.bc_reg_when not in BC_REG_WHENS:
            raise ValueError(f"unknown --bc-reg-when {self.bc_reg_when!r}: choose {' or '.join(BC_REG_WHENS)}")
        if not 0.0 < self.actor_lr_scale <= 1.0:
            raise ValueError(f"the actor's learning-rate scale must be in (0, 1], not {self.actor_lr_scale}")

    def actor_factor(self, t: int) -> float:
        """Scale of the actor's updates at env step ``t`` (0 while frozen)."""
        if t < self.critic_warmup_steps:
            return 0.0
        if self.actor_lr_ramp_steps <= 0:
            return self.actor_lr_scale
        return self.actor_lr_scale * min(1.0, (t - self.critic_warmup_steps + 1) / self.actor_lr_ramp_steps)

    def bc_weight(self, t: int) -> float:
        if self.bc_reg_weight <= 0 or t < self.critic_warmup_steps:
            return 0.0
        if self.bc_reg_steps <= 0:
            return self.bc_reg_weight
        return self.bc_reg_weight * max(0.0, 1.0 - (t - self.critic_warmup_steps) / self.bc_reg_steps)


def bc_divergence(policy, obs: th.Tensor, targets: th.Tensor, loss: str = "mse") -> th.Tensor:
    """The BC term on ``obs``: MSE between the actor's outputs and ``targets`` (probabilities or
    means, :func:`~bc2rl.policy.network.action_targets`), or KL(target ‖ actor)."""
    if loss == "mse":
        return th.nn.functional.mse_loss(action_targets(policy, obs), targets)
    dist = policy.get_distribution(obs).distribution
    if isinstance(dist, th.distributions.Categorical):
        return (targets * (th.log(targets.clamp_min(1e-8)) - dist.logits)).sum(-1).mean()
    return ((dist.mean - targets) ** 2 / (2 * dist.stddev ** 2)).sum(-1).mean()  # equal standard deviations


class WarmStartPPO(WeightAveraging, PPO):
    """SB3 PPO with the stabilisers above and weight averaging; with the defaults it is plain PPO."""

    def __init__(self, *args, stabilisers: Stabilisers | None = None, demo_obs: np.ndarray | None = None,
                 demo_targets: np.ndarray | None = None, demo_weights: np.ndarray | None = None,
                 average_last: float = 0.0, **kwargs) -> None:
        self.stabilisers = stabilisers or Stabilisers()
        self._init_averaging(average_last)
        self._demo_obs = None if demo_obs is None else th.as_tensor(demo_obs, dtype=th.float32)
        self._demo_targets = None if demo_targets is None else th.as_tensor(demo_targets, dtype=th.float32)
        # the BC term's batches drawn in proportion to each frame's weight in BC's loss (None: uniformly)
        self._demo_p = None if demo_weights is None else np.asarray(demo_weights, np.float64) / np.sum(demo_weights)
        super().__init__(*args, **kwargs)
        if self.stabilisers.bc_reg_weight > 0 and self._demo_obs is None:
            raise ValueError("BC regularisation needs demonstration states (demo_obs and demo_targets)")
        self._demo_rng = np.random.default_rng(self.seed)

    def _setup_model(self) -> None:
        super()._setup_model()
        self._actor_params = [p for n, p in self.policy.named_parameters() if n.startswith(ACTOR_PREFIXES)]
        self._sb3_step = self.policy.optimizer.step
        self.policy.optimizer.step = self._step  # PPO calls it after backward and gradient clipping

    def _excluded_save_params(self) -> list[str]:
        return super()._excluded_save_params() + ["_demo_obs", "_demo_targets", "_demo_p", "_demo_rng", "_actor_params", "_sb3_step"]

    def _averaged_networks(self):
        return self.policy, [self.policy]

    def train(self) -> None:
        t = self.num_timesteps
        frozen = self.stabilisers.actor_factor(t) == 0.0
        for p in self._actor_params:
            p.requires_grad_(not frozen)
        self.logger.record("warmstart/actor_factor", self.stabilisers.actor_factor(t))
        self.logger.record("warmstart/bc_weight", self.stabilisers.bc_weight(t))
        try:
            super().train()
        finally:
            for p in self._actor_params:
                p.requires_grad_(True)
        self._after_update()

    def _step(self, closure=None):
        t = self.num_timesteps
        weight = self.stabilisers.bc_weight(t)
        if weight > 0:
            size = min(self.batch_size, len(self._demo_obs))
            idx = (self._demo_rng.integers(0, len(self._demo_obs), size=size) if self._demo_p is None
                   else self._demo_rng.choice(len(self._demo_obs), size=size, p=self._demo_p))
            obs = self._demo_obs[idx].to(self.device)
            bc_loss = bc_divergence(self.policy, obs, self._demo_targets[idx].to(self.device), self.stabilisers.bc_reg_loss)
            (weight * bc_loss).backward()
            if getattr(self, "_logger", None) is not None:  # set up by learn(); a bare step has none
                self.logger.record_mean("warmstart/bc_loss", bc_loss.item())
        factor = self.stabilisers.actor_factor(t)
        before = [p.detach().clone() for p in self._actor_params] if 0.0 < factor < 1.0 else None
        result = self._sb3_step(closure)
        if before is not None:
            with th.no_grad():
                for p, old in zip(self._actor_params, before, strict=True):
                    p.copy_(old + factor * (p - old))
        return result
