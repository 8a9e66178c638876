"""Off-policy learners that keep the demonstrations: SB3's DQN and SAC with a fixed demonstration
buffer sampled into every batch.

- :class:`DemoDQN` (Discrete actions): RLPD's symmetric sampling (a set share of every batch from
  the demonstrations), n-step returns (SB3's :class:`NStepReplayBuffer`), double Q, DQfD's
  large-margin loss on the demonstrated actions of ``labelled`` (operator) frames, and
  pre-training on the demonstrations alone before the first env step.
- :class:`DemoSAC` (Box actions): the same demonstration share and n-step returns, RLPD's
  LayerNorm critics and critic ensemble (SB3's ``n_critics``; the target takes the minimum over a
  random subset of ``target_subset`` critics, as RLPD does).

Online transitions go to SB3's own replay buffer (:class:`MixedReplayBuffer`, which only adds the
demonstration share to ``sample``); the demonstrations live in a :class:`DemoReplayBuffer` filled
once and never written to again. Neither buffer is saved with the model (SB3 leaves replay buffers
out of its zips), so a saved model opens with ``DemoDQN.load`` / ``DemoSAC.load`` (or plain
``DQN.load``) and acts without them.
"""

from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import torch as th
import torch.nn.functional as F
from gymnasium import spaces
from stable_baselines3 import DQN, SAC
from stable_baselines3.common.buffers import NStepReplayBuffer
from stable_baselines3.common.policies import ContinuousCritic
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import ReplayBufferSamples
from stable_baselines3.common.utils import LinearSchedule, polyak_update
from stable_baselines3.sac.policies import SACPolicy

from bc2rl.policy.network import ACTIVATIONS, architecture
from bc2rl.rl.averaging import WeightAveraging, schedule_problem

#: The off-policy algorithms and their default hyper-parameters (``demo_share``: the share of every
#: batch drawn from the demonstrations; ``n_step``: the returns' horizon; ``pretrain_steps``:
#: gradient steps on the demonstrations alone before the first env step; DQN's ``margin`` and
#: ``margin_weight``: DQfD's large-margin loss; SAC's ``n_critics`` and ``target_subset``: RLPD's
#: ensemble; ``learning_rate_end``: the rate decays linearly to it by the run's last env step, None
#: for :func:`resolve_offpolicy`'s choice; DQN's ``average_last``: the share of the run, at its
#: end, over which the Q network's weights are averaged for the final model, 0 off, None for
#: :func:`resolve_offpolicy`'s choice; SAC's ``critic_hidden`` and ``critic_activation``: its critics'
#: layers, RLPD's 256, 256 ReLU (about half the update time of BC's 400, 400 tanh: docs/BENCHMARKS.md,
#: "Off-policy update cost"); None in a run recorded before them: the actor's, BC's architecture); DQN's
#: ``q_from_bc`` and SAC's ``actor_from_bc``: the Q network or the actor starts from a BC run's actor; SAC's
#: ``ent_coef``: None for SB3's "auto", or "auto_0.01" with ``actor_from_bc`` (SB3's initial 1 would widen the
#: copied actor: docs/results/few-demos.md, "SAC with its actor from BC"); DQN's ``conservative_weight``: CQL's
#: regulariser (Kumar et al. 2020, CQL(H) for discrete actions) on every batch, 0 off; DQN's ``anchor_weight``:
#: DQfD's margin loss on the online rows of every batch too, toward the greedy action of the Q network as
#: the first online update found it (:meth:`DemoDQN.train`), 0 off. One gradient
#: step per env step, of batch 128 for DQN: the settings measured in docs/results/few-demos.md, "Few
#: demonstrations" (``benchmarks/few_demos.py``).
OFFPOLICY_DEFAULTS: dict[str, dict[str, Any]] = {
    "dqn": {"learning_rate": 3e-4, "gamma": 0.99, "batch_size": 128, "buffer_size": 200_000, "learning_starts": 1_000,
            "train_freq": 1, "gradient_steps": 1, "target_update_interval": 1, "tau": 0.005, "n_step": 3,
            "demo_share": 0.5, "pretrain_steps": 5_000, "margin": 0.8, "margin_weight": 1.0, "double_q": True,
            "exploration_initial_eps": 0.1, "exploration_final_eps": 0.01, "exploration_fraction": 0.1,
            "max_grad_norm": 10.0, "q_from_bc": False, "takeover_penalty": 0.0, "learning_rate_end": None,
            "average_last": None, "conservative_weight": 0.0, "anchor_weight": 0.0},
    "sac": {"learning_rate": 3e-4, "gamma": 0.99, "batch_size": 256, "buffer_size": 200_000, "learning_starts": 1_000,
            "train_freq": 1, "gradient_steps": 1, "tau": 0.005, "n_step": 3, "demo_share": 0.5, "pretrain_steps": 0,
            "n_critics": 4, "target_subset": 2, "layer_norm": True, "ent_coef": None, "takeover_penalty": 0.0,
            "learning_rate_end": None, "critic_hidden": [256, 256], "critic_activation": "relu", "actor_from_bc": False},
}
ALGOS = ("ppo", *OFFPOLICY_DEFAULTS)
#: The action space each off-policy algorithm learns.
ACTION_SPACE_OF = {"dqn": "Discrete", "sac": "Box"}


def default_algo(env_kwargs: dict, demonstrations: bool) -> str:
    """The learner ``finetune`` uses when none is named: ``dqn`` where the trained env's reward is
    sparse, its actions Discrete and there are demonstrations to keep in every batch (there PPO
    lowered the BC policy it started from and DQN with the demonstrations held it: docs/results/few-demos.md,
    "Few demonstrations"); ``ppo`` otherwise (the thesis's learner, and every shaped-reward figure's)."""
    from bc2rl.envs.options import with_defaults

    options = with_defaults(env_kwargs)
    return "dqn" if demonstrations and options["reward_mode"] == "sparse" and not options["continuous"] else "ppo"


def model_file(algo: str) -> str:
    """The file name of a run's final model: ``ppo.zip``, ``dqn.zip`` or ``sac.zip``."""
    return f"{algo}.zip"


#: How a run may name its model (``finetune --select``, RunConfig.select), and its best checkpoint's file.
SELECTS = ("final", "best")
BEST_MODEL = "best_model.zip"


def selected_model(folder: Path, config: dict) -> Path:
    """The model file a run folder names: its curve's best checkpoint where the run selected it
    (``select: best``, and the checkpoint saved), else its final model (:func:`model_file`)."""
    if config.get("select", "final") == "best" and (folder / BEST_MODEL).exists():
        return folder / BEST_MODEL
    return folder / model_file(config.get("algo", "ppo"))


class OffPolicyError(Exception):
    """Off-policy settings that cannot run; the message says why and what to do."""


def resolve_offpolicy(algo: str, overrides: dict | None = None, env_kwargs: dict | None = None) -> dict:
    """``algo``'s default hyper-parameters with the given (non-None) overrides, checked (one line each),
    for an env of ``env_kwargs`` (its reward mode chooses DQN's default ``learning_rate_end``, and
    where that rate decays to 0 its weights are averaged over the run's second half by default)."""
    if algo not in OFFPOLICY_DEFAULTS:
        raise OffPolicyError(f"unknown off-policy algorithm {algo!r}: choose {' or '.join(OFFPOLICY_DEFAULTS)}")
    params = dict(OFFPOLICY_DEFAULTS[algo])
    given = {k: v for k, v in (overrides or {}).items() if v is not None}
    unknown = sorted(set(given) - set(params))
    if unknown:
        raise OffPolicyError(f"{', '.join(unknown)} {'is' if len(unknown) == 1 else 'are'} not {algo}'s: "
                             f"{algo} takes {', '.join(sorted(params))}")
    params.update(given)
    if not 0.0 <= params["demo_share"] < 1.0:
        raise OffPolicyError(f"--demo-share {params['demo_share']} is outside [0, 1): some of every batch must be "
                             "online transitions")
    for key in ("batch_size", "n_step", "train_freq"):
        if params[key] < 1:
            raise OffPolicyError(f"--{key.replace('_', '-')} must be at least 1, got {params[key]}")
    for key in ("conservative_weight", "anchor_weight"):
        if params.get(key, 0.0) < 0:
            raise OffPolicyError(f"--{key.replace('_', '-')} {params[key]} must be >= 0 (0: off)")
    if params["pretrain_steps"] < 0 or params["gradient_steps"] < 1 or params["learning_starts"] < 1:
        raise OffPolicyError("--pretrain-steps must be >= 0, --gradient-steps and --learning-starts >= 1")
    if params["learning_rate_end"] is None:  # resolved, so a run's config.json says what it used
        params["learning_rate_end"] = 0.0 if algo == "dqn" and decays_by_default(env_kwargs) else params["learning_rate"]
    if algo == "sac" and params["ent_coef"] is None:  # resolved, as the rate is
        params["ent_coef"] = "auto_0.01" if params["actor_from_bc"] else "auto"
    if algo == "dqn" and params["average_last"] is None:  # the setting measured beside the decay, on with it
        params["average_last"] = AVERAGE_LAST if params["learning_rate_end"] == 0.0 else 0.0
    problem = schedule_problem(params["learning_rate"], params["learning_rate_end"], params.get("average_last", 0.0))
    if problem:
        raise OffPolicyError(problem)
    if algo == "sac" and not 1 <= params["target_subset"] <= params["n_critics"]:
        raise OffPolicyError(f"--target-subset {params['target_subset']} must lie in 1..--n-critics "
                             f"({params['n_critics']})")
    if algo == "sac" and params["critic_activation"] not in (None, *ACTIVATIONS):
        raise OffPolicyError(f"--critic-activation {params['critic_activation']!r} is unknown: choose "
                             f"{', '.join(ACTIVATIONS)}")
    if algo == "sac" and params["critic_hidden"] is not None:
        hidden = params["critic_hidden"]
        if not hidden or not all(isinstance(h, int) and h > 0 for h in hidden):
            raise OffPolicyError(f"--critic-hidden {hidden!r}: give positive layer sizes, e.g. 256,256")
        params["critic_hidden"] = list(hidden)
    return params


#: DQN's default ``average_last`` where its rate decays to 0: the second half of the run
#: (docs/results/few-demos.md, "Every method on the same demonstrations and budget").
AVERAGE_LAST = 0.5


def decays_by_default(env_kwargs: dict | None) -> bool:
    """Whether DQN's learning rate decays to 0 by default: where the trained reward is sparse (there
    the final model held its level better than at a constant rate), not where it is shaped (on
    reach-valve the decay stalled learning); docs/results/few-demos.md, "Few demonstrations". SAC's stays
    constant (the decay was not measured on it)."""
    from bc2rl.envs.options import with_defaults

    return with_defaults(env_kwargs or {})["reward_mode"] == "sparse"


def recorded_offpolicy(algo: str, recorded: dict) -> dict:
    """The off-policy settings a run's config.json records, with those it predates filled as they
    were then (a constant learning rate, no weight averaging, no conservative or anchor term)."""
    legacy = {"learning_rate_end": recorded.get("learning_rate"),
              **({"average_last": 0.0, "conservative_weight": 0.0, "anchor_weight": 0.0} if algo == "dqn" else {
                  "critic_hidden": None, "critic_activation": None, "actor_from_bc": False})}
    return {**legacy, **recorded}


def check_action_space(algo: str, action_space: spaces.Space) -> None:
    """Refuse a learner on the other kind of action space (one line, with the env option that fixes it)."""
    want = ACTION_SPACE_OF[algo]
    have = "Discrete" if isinstance(action_space, spaces.Discrete) else "Box"
    if want != have:
        fix = ("--env-kwargs '{\"continuous\": true}' for Box actions" if algo == "sac"
               else "the default Discrete actions (drop continuous from --env-kwargs)")
        other = "sac" if algo == "dqn" else "dqn"
        raise OffPolicyError(f"{algo} learns {want} actions but this env's are {have}: use --algo {other}, or {fix}")


class DemoReplayBuffer(NStepReplayBuffer):
    """The demonstrations as an SB3 n-step replay buffer: filled once from a
    :class:`bc2rl.datasets.transitions.Transitions`, never added to, sampled uniformly."""

    def __init__(self, transitions, observation_space: spaces.Space, action_space: spaces.Space,
                 n_steps: int, gamma: float, device: str | th.device = "cpu", scale_action=None) -> None:
        n = len(transitions.obs)
        if n == 0:
            raise OffPolicyError("the demonstrations hold no transitions: record some first")
        super().__init__(n, observation_space, action_space, device=device, n_envs=1,
                         handle_timeout_termination=True, n_steps=n_steps, gamma=gamma)
        actions = np.asarray(transitions.actions)
        if isinstance(action_space, spaces.Box) and scale_action is not None:
            actions = scale_action(actions)  # SAC stores actions in [-1, 1]
        terminated = np.asarray(transitions.terminated, bool)
        truncated = np.asarray(transitions.truncated, bool)
        # every episode's last transition ends it: the n-step sums never run into the next episode
        ends = np.r_[np.diff(np.asarray(transitions.episodes)) != 0, True]
        truncated = truncated | (ends & ~terminated)
        self.observations[:, 0] = transitions.obs
        self.next_observations[:, 0] = transitions.next_obs
        self.actions[:, 0] = actions.reshape(n, *self.actions.shape[2:])
        self.rewards[:, 0] = transitions.rewards
        self.dones[:, 0] = terminated | truncated
        self.timeouts[:, 0] = truncated & ~terminated
        self.labelled = np.asarray(transitions.labelled, bool).copy()
        self.pos, self.full = 0, True
        self._frozen = True

    def add(self, *args, **kwargs) -> None:
        if getattr(self, "_frozen", False):
            raise RuntimeError("the demonstration buffer is fixed: online transitions go to the model's replay buffer")
        super().add(*args, **kwargs)

    def sample_labelled(self, batch_size: int) -> tuple[ReplayBufferSamples, np.ndarray]:
        """``batch_size`` transitions drawn uniformly, with which of them are an operator's (``labelled``)."""
        inds = np.random.randint(0, self.buffer_size, size=batch_size)
        return self._get_samples(inds), self.labelled[inds]


def _cat(parts: list[ReplayBufferSamples]) -> ReplayBufferSamples:
    if len(parts) == 1:
        return parts[0]
    return ReplayBufferSamples(*(None if parts[0][i] is None else th.cat([p[i] for p in parts])
                                 for i in range(len(parts[0]))))


class MixedReplayBuffer(NStepReplayBuffer):
    """SB3's n-step replay buffer of the online transitions; once :attr:`demos` is attached, every
    batch ``sample`` draws holds ``round(demo_share × batch_size)`` demonstration transitions."""

    demos: DemoReplayBuffer | None = None
    demo_share: float = 0.0
    _demo_only = False

    def demo_count(self, batch_size: int) -> int:
        if self.demos is None:
            return 0
        return batch_size if self._demo_only else int(round(self.demo_share * batch_size))

    def sample_mixed(self, batch_size: int, env=None) -> tuple[ReplayBufferSamples, th.Tensor]:
        """A batch (online transitions first, then demonstrations) and a boolean mask of its labelled
        demonstration transitions."""
        n_demo = self.demo_count(batch_size)
        parts, mask = [], [np.zeros(batch_size - n_demo, bool)]
        if batch_size > n_demo:
            parts.append(super().sample(batch_size - n_demo, env=env))
        if n_demo:
            demo, labelled = self.demos.sample_labelled(n_demo)
            parts.append(demo)
            mask.append(labelled)
        return _cat(parts), th.as_tensor(np.concatenate(mask), device=self.device)

    def sample(self, batch_size: int, env=None) -> ReplayBufferSamples:
        return self.sample_mixed(batch_size, env)[0]

    @contextmanager
    def demonstrations_only(self):
        """Batches of demonstrations alone (pre-training, before any online transition exists)."""
        if self.demos is None:
            raise OffPolicyError("pre-training needs demonstrations")
        self._demo_only = True
        try:
            yield
        finally:
            self._demo_only = False


def conservative_loss(q_values: th.Tensor, actions: th.Tensor) -> th.Tensor:
    """CQL(H)'s regulariser for discrete actions (Kumar et al. 2020, eq. 4): ``logsumexp_a Q(s, a) − Q(s, a_data)``,
    averaged over the batch. It pushes down the values of actions the data did not take, so online updates
    cannot raise an untried action above the demonstrated one on a guess."""
    return (th.logsumexp(q_values, dim=1) - q_values.gather(1, actions.long()).squeeze(1)).mean()


def large_margin_loss(q_values: th.Tensor, actions: th.Tensor, labelled: th.Tensor, margin: float) -> th.Tensor:
    """DQfD's supervised loss, ``max_a [Q(s, a) + margin·(a ≠ a_E)] − Q(s, a_E)``, averaged over the
    labelled rows (0 without any): zero once the demonstrated action's value leads every other's by
    ``margin``."""
    if not bool(labelled.any()):
        return q_values.sum() * 0.0
    q, a = q_values[labelled], actions[labelled].long().reshape(-1, 1)
    margins = th.full_like(q, margin).scatter(1, a, 0.0)
    return ((q + margins).max(dim=1).values - q.gather(1, a).squeeze(1)).mean()


def penalise_takeovers(transitions, penalty: float):
    """RLIF's signal in a correction session's transitions: ``penalty`` subtracted from the reward of
    each policy step the operator took over from (the step before a takeover began, same episode),
    so the learner is told where the policy went wrong; the operator's own steps keep their reward.
    Returns the transitions with new rewards (a demonstration dataset, all operator, is unchanged)."""
    from dataclasses import replace

    labelled, episodes = transitions.labelled, transitions.episodes
    before = np.zeros(len(labelled), bool)
    before[:-1] = ~labelled[:-1] & labelled[1:] & (episodes[:-1] == episodes[1:])
    return replace(transitions, rewards=(transitions.rewards - penalty * before).astype(np.float32))


def attach_demonstrations(model, transitions, demo_share: float) -> DemoReplayBuffer:
    """Give ``model`` (a :class:`DemoDQN` or :class:`DemoSAC`) its demonstration buffer."""
    buffer = model.replay_buffer
    if not isinstance(buffer, MixedReplayBuffer):
        raise OffPolicyError("the model's replay buffer is not a MixedReplayBuffer")
    scale = getattr(model.policy, "scale_action", None)
    buffer.demos = DemoReplayBuffer(transitions, model.observation_space, model.action_space, buffer.n_steps,
                                    buffer.gamma, device=model.device, scale_action=scale)
    buffer.demo_share = float(demo_share)
    return buffer.demos


def _buffer_kwargs(n_step: int, gamma: float) -> dict:
    return {"replay_buffer_class": MixedReplayBuffer, "replay_buffer_kwargs": {"n_steps": n_step, "gamma": gamma}}


class DemoDQN(WeightAveraging, DQN):
    """SB3's DQN with a demonstration share of every batch (:class:`MixedReplayBuffer`), double Q,
    DQfD's large-margin loss (weight ``margin_weight``) on the labelled demonstration transitions,
    :meth:`pretrain` on the demonstrations alone, and with ``average_last`` > 0 the uniform average of
    the Q network's weights after every online gradient step of the run's last ``average_last``
    (:class:`~bc2rl.rl.averaging.WeightAveraging`), which the Q network and its target take when
    ``learn`` ends. With ``anchor_weight`` > 0 the margin loss also holds the rows of every batch
    without a demonstrated action (the online ones) to the greedy action of the Q network as the
    first online update found it (the start, after any pre-training: no update comes between them),
    so the online TD updates must outweigh it to change what the start does; the anchor is not saved
    with the model."""

    def __init__(self, *args, margin: float = 0.8, margin_weight: float = 1.0, double_q: bool = True,
                 average_last: float = 0.0, conservative_weight: float = 0.0, anchor_weight: float = 0.0,
                 **kwargs) -> None:
        self.margin, self.margin_weight, self.double_q = float(margin), float(margin_weight), bool(double_q)
        self.conservative_weight, self.anchor_weight = float(conservative_weight), float(anchor_weight)
        self._anchor: th.nn.Module | None = None
        self._init_averaging(average_last)
        super().__init__(*args, **kwargs)

    def _averaged_networks(self):
        return self.q_net, [self.q_net, self.q_net_target]

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_anchor"]

    def take_anchor(self) -> None:
        """Hold the online rows to the Q network as it is now (the first online update takes it; a resumed
        run, from its start model)."""
        import copy

        self._anchor = copy.deepcopy(self.q_net).eval().requires_grad_(False)

    def _anchor_actions(self, observations: th.Tensor) -> th.Tensor:
        """The start's greedy actions on ``observations`` (the anchor taken on the first online update)."""
        if self._anchor is None:
            self.take_anchor()
        with th.no_grad():
            return self._anchor(observations).argmax(dim=1, keepdim=True)

    def train(self, gradient_steps: int, batch_size: int = 100) -> None:
        self.policy.set_training_mode(True)
        self._update_learning_rate(self.policy.optimizer)
        td_losses, margin_losses, conservative_losses, anchor_losses = [], [], [], []
        pretraining = getattr(self.replay_buffer, "_demo_only", False)  # the anchor is the start: taken after it
        for _ in range(gradient_steps):
            if isinstance(self.replay_buffer, MixedReplayBuffer):
                data, labelled = self.replay_buffer.sample_mixed(batch_size, env=self._vec_normalize_env)
            else:
                data = self.replay_buffer.sample(batch_size, env=self._vec_normalize_env)
                labelled = th.zeros(batch_size, dtype=th.bool)
            discounts = data.discounts if data.discounts is not None else self.gamma
            with th.no_grad():
                next_target = self.q_net_target(data.next_observations)
                if self.double_q:  # the online network picks the action, the target values it
                    best = self.q_net(data.next_observations).argmax(dim=1, keepdim=True)
                    next_q = next_target.gather(1, best)
                else:
                    next_q = next_target.max(dim=1, keepdim=True).values
                target = data.rewards + (1 - data.dones) * discounts * next_q
            q_all = self.q_net(data.observations)
            q = q_all.gather(1, data.actions.long())
            td = F.smooth_l1_loss(q, target)
            loss = td
            if self.margin_weight > 0:
                supervised = large_margin_loss(q_all, data.actions, labelled, self.margin)
                loss = loss + self.margin_weight * supervised
                margin_losses.append(supervised.item())
            if self.conservative_weight > 0:
                gap = conservative_loss(q_all, data.actions)
                loss = loss + self.conservative_weight * gap
                conservative_losses.append(gap.item())
            if self.anchor_weight > 0 and not pretraining and bool((~labelled).any()):
                held = large_margin_loss(q_all, self._anchor_actions(data.observations), ~labelled, self.margin)
                loss = loss + self.anchor_weight * held
                anchor_losses.append(held.item())
            td_losses.append(td.item())
            self.policy.optimizer.zero_grad()
            loss.backward()
            th.nn.utils.clip_grad_norm_(self.policy.parameters(), self.max_grad_norm)
            self.policy.optimizer.step()
            self._after_update()
        self._n_updates += gradient_steps
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/loss", float(np.mean(td_losses)))
        if margin_losses:
            self.logger.record("train/margin_loss", float(np.mean(margin_losses)))
        if conservative_losses:
            self.logger.record("train/conservative_loss", float(np.mean(conservative_losses)))
        if anchor_losses:
            self.logger.record("train/anchor_loss", float(np.mean(anchor_losses)))

    def pretrain(self, steps: int) -> dict:
        """``steps`` gradient steps on batches of demonstrations alone, the target network following
        as it does online (every ``target_update_interval`` steps, by ``tau``)."""
        before = self._n_updates
        with self.replay_buffer.demonstrations_only():
            interval = max(1, self.target_update_interval)
            done = 0
            while done < steps:
                chunk = min(interval, steps - done)
                self.train(chunk, self.batch_size)
                polyak_update(self.q_net.parameters(), self.q_net_target.parameters(), self.tau)
                done += chunk
        self._n_updates = before  # SB3's counter counts online updates
        self.act_from_start = True
        return {"pretrain_steps": steps}

    def _sample_action(self, learning_starts: int, action_noise=None, n_envs: int = 1):
        # SB3 acts uniformly at random until learning_starts; a pre-trained Q network acts (ε-greedy) from the start
        return super()._sample_action(0 if getattr(self, "act_from_start", False) else learning_starts, action_noise, n_envs)


#: The BC actor's (the PPO actor's) parameter names: its hidden layers' prefix and its output layer.
BC_HIDDEN, BC_OUTPUT = "mlp_extractor.policy_net.", ["action_net.weight", "action_net.bias"]


def _layers_for(module: th.nn.Module, actor: dict, source: list[str], problem: str) -> dict:
    """``module``'s state dict made of the BC ``actor``'s parameters ``source``, in order; refused
    (``problem``) when the count or a shape differs."""
    own = module.state_dict()
    if len(source) != len(own) or any(actor[s].shape != v.shape for s, v in zip(source, own.values())):
        raise OffPolicyError(problem)
    return {t: actor[s] for s, t in zip(source, own)}


def load_q_from_bc(model: DemoDQN, bc_policy) -> list[str]:
    """Copy the BC actor's layers (the PPO actor's: hidden layers and the logits layer) into the Q
    network and its target, so the greedy action starts as BC's; refused when the shapes differ."""
    from bc2rl.policy.network import actor_state_dict

    actor = actor_state_dict(bc_policy)
    state = _layers_for(model.q_net.q_net, actor, [k for k in actor if k.startswith(BC_HIDDEN)] + BC_OUTPUT,
                        "the BC actor's layers do not match the Q network's: drop --q-from-bc")
    model.q_net.q_net.load_state_dict(state)
    model.q_net_target.q_net.load_state_dict(state)
    return list(state)


#: The option that starts each algorithm's network from a BC run's actor (:func:`load_from_bc`).
FROM_BC = {"dqn": "q_from_bc", "sac": "actor_from_bc"}


def starts_from_bc(algo: str, params: dict) -> bool:
    """Whether these settings start ``algo``'s network from a BC run (so a run needs one)."""
    return bool(params.get(FROM_BC[algo]))


def load_actor_from_bc(model: "DemoSAC", bc_policy) -> list[str]:
    """Copy a Box BC actor into SAC's: its hidden layers into ``latent_pi``, its Gaussian mean layer
    into ``mu`` and its (state-independent) log std into ``log_std``'s bias, with that layer's
    weights zeroed; SAC squashes the mean, so its greedy action starts as tanh of BC's mean."""
    from bc2rl.policy.network import actor_state_dict

    actor = actor_state_dict(bc_policy)
    if "log_std" not in actor:
        raise OffPolicyError("--actor-from-bc needs a BC run of Box actions (bc --continuous): this one's are Discrete")
    sac, problem = model.actor, "the BC actor's layers do not match SAC's actor: drop --actor-from-bc"
    hidden = _layers_for(sac.latent_pi, actor, [k for k in actor if k.startswith(BC_HIDDEN)], problem)
    mean = _layers_for(sac.mu, actor, BC_OUTPUT, problem)
    with th.no_grad():
        sac.latent_pi.load_state_dict(hidden)
        sac.mu.load_state_dict(mean)
        sac.log_std.weight.zero_()
        sac.log_std.bias.copy_(actor["log_std"])
    return [f"latent_pi.{t}" for t in hidden] + [f"mu.{t}" for t in mean] + ["log_std.bias"]


def load_from_bc(model, algo: str, bc_policy) -> list[str]:
    """Start ``model``'s network from the BC actor (DQN: the Q network; SAC: the actor)."""
    return load_q_from_bc(model, bc_policy) if algo == "dqn" else load_actor_from_bc(model, bc_policy)


class LayerNormCritic(ContinuousCritic):
    """SB3's SAC critic ensemble with LayerNorm after every hidden linear layer (RLPD). With
    ``target_subset`` set (on the target critic), it returns a random subset of that many critics'
    values, so SAC's minimum over them is RLPD's subset minimum."""

    def __init__(self, *args, layer_norm: bool = True, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.target_subset: int | None = None
        if not layer_norm:
            return
        net_arch, activation_fn = kwargs["net_arch"], kwargs.get("activation_fn", th.nn.ReLU)
        in_dim = self.q_networks[0][0].in_features
        self.q_networks = []
        for idx in range(self.n_critics):
            q_net = th.nn.Sequential(*create_mlp(in_dim, 1, net_arch, activation_fn, post_linear_modules=[th.nn.LayerNorm]))
            self.add_module(f"qf{idx}", q_net)  # replaces the plain critic of that name
            self.q_networks.append(q_net)

    def forward(self, obs: th.Tensor, actions: th.Tensor) -> tuple[th.Tensor, ...]:
        values = super().forward(obs, actions)
        if self.target_subset is None or self.target_subset >= len(values):
            return values
        pick = th.randperm(len(values))[: self.target_subset].tolist()
        return tuple(values[i] for i in pick)


class LayerNormSACPolicy(SACPolicy):
    """SB3's SAC policy whose critics are :class:`LayerNormCritic`, of activation ``critic_activation``
    (a name of :data:`bc2rl.policy.network.ACTIVATIONS`; None: the actor's)."""

    def __init__(self, *args, layer_norm: bool = True, critic_activation: str | None = None, **kwargs) -> None:
        self.layer_norm, self.critic_activation = layer_norm, critic_activation
        super().__init__(*args, **kwargs)

    def make_critic(self, features_extractor=None) -> LayerNormCritic:
        critic_kwargs = self._update_features_extractor(self.critic_kwargs, features_extractor)
        if self.critic_activation is not None:
            critic_kwargs = {**critic_kwargs, "activation_fn": ACTIVATIONS[self.critic_activation]}
        return LayerNormCritic(**critic_kwargs, layer_norm=self.layer_norm).to(self.device)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        return {**super()._get_constructor_parameters(), "layer_norm": self.layer_norm,
                "critic_activation": self.critic_activation}


class DemoSAC(SAC):
    """SB3's SAC with a demonstration share of every batch (:class:`MixedReplayBuffer`, so SAC's
    own ``train`` runs unchanged) and RLPD's ensemble target (``target_subset`` of ``n_critics``)."""

    def __init__(self, *args, target_subset: int | None = 2, **kwargs) -> None:
        self.target_subset = target_subset
        super().__init__(*args, **kwargs)

    def _setup_model(self) -> None:
        super()._setup_model()
        if isinstance(self.critic_target, LayerNormCritic):
            self.critic_target.target_subset = self.target_subset

    def pretrain(self, steps: int) -> dict:
        """``steps`` of SAC's own updates on batches of demonstrations alone."""
        before = self._n_updates
        if steps:
            with self.replay_buffer.demonstrations_only():
                self.train(steps, self.batch_size)
        self._n_updates = before
        return {"pretrain_steps": steps}


def build_offpolicy(algo: str, params: dict, env, arch: dict | None, seed: int):
    """The :class:`DemoDQN` or :class:`DemoSAC` of these hyper-parameters (:func:`resolve_offpolicy`)
    on ``env``, its networks of architecture ``arch`` (:func:`bc2rl.policy.network.architecture`)."""
    check_action_space(algo, env.action_space)
    arch = architecture(**(arch or {}))
    p = params
    lr = LinearSchedule(p["learning_rate"], p["learning_rate_end"], 1.0)
    common = dict(learning_rate=lr, buffer_size=p["buffer_size"], learning_starts=p["learning_starts"],
                  batch_size=p["batch_size"], tau=p["tau"], gamma=p["gamma"], train_freq=p["train_freq"],
                  gradient_steps=p["gradient_steps"], seed=seed, device="cpu", verbose=0,
                  **_buffer_kwargs(p["n_step"], p["gamma"]))
    net = {"net_arch": list(arch["hidden"]), "activation_fn": ACTIVATIONS[arch["activation"]]}
    if algo == "dqn":
        return DemoDQN("MlpPolicy", env, target_update_interval=p["target_update_interval"],
                       exploration_fraction=p["exploration_fraction"],
                       exploration_initial_eps=p["exploration_initial_eps"],
                       exploration_final_eps=p["exploration_final_eps"], max_grad_norm=p["max_grad_norm"],
                       policy_kwargs=net, margin=p["margin"], margin_weight=p["margin_weight"],
                       double_q=p["double_q"], average_last=p["average_last"],
                       conservative_weight=p["conservative_weight"], anchor_weight=p["anchor_weight"], **common)
    arch_of = {"pi": list(arch["hidden"]), "qf": list(p["critic_hidden"] or arch["hidden"])}
    return DemoSAC(LayerNormSACPolicy, env, ent_coef=p["ent_coef"], target_subset=p["target_subset"],
                   policy_kwargs={**net, "net_arch": arch_of, "n_critics": p["n_critics"], "layer_norm": p["layer_norm"],
                                  "critic_activation": p["critic_activation"]}, **common)


#: The SB3 class that opens each algorithm's saved model.
MODEL_CLASSES = {"dqn": DemoDQN, "sac": DemoSAC}
