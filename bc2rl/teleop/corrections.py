"""Correcting a running policy: the policy drives, the operator takes over with the keys.

Every step the policy proposes a command; a movement key pressed by the operator replaces it for
that step (a takeover), and the hold key (``t``) keeps control with the operator until it is
pressed again. Each frame records whether it was a takeover (``is_intervention``, HIL-SERL's name)
and what the policy proposed (``policy_action``), as LeRobot columns.

:class:`ExpertCorrections` is a reproducible stand-in for the operator: the scripted expert
watches the policy and takes over after :data:`DEPARTURES` consecutive steps on which the
policy's command differs from the expert's own, for :data:`TAKEOVER_STEPS` steps (or until the
policy's proposals agree with the expert's again, whichever is later), then hands back.
"""

from __future__ import annotations

import numpy as np

from bc2rl.envs.experts import make_expert
from bc2rl.teleop.keys import KeyMap, KeySource
from bc2rl.teleop.recorder import Command, CommandSource

#: The key that keeps control with the operator until pressed again.
HOLD_KEY = "t"
#: In a key file: no key this step, so the policy acts (a person's silence for ``pace`` seconds).
WAIT_KEY = "."
#: The stand-in operator: consecutive departures of the policy from the expert's command that make it
#: take over, and the steps it then drives at least.
DEPARTURES = 2
TAKEOVER_STEPS = 3


class PolicyProposer:
    """A trained model's proposed command for the env's present state (BC, PPO, residual or LeRobot,
    through :func:`bc2rl.rl.models.load_model`), in its greedy mode where it has one."""

    def __init__(self, loaded, env) -> None:
        from bc2rl.lerobot_env.adapter import LeRobotEnv

        self.loaded, self.env, self.u = loaded, env, env.unwrapped
        self.view = loaded.wrap(env)
        self._lerobot = isinstance(self.view, LeRobotEnv)
        self.deterministic = loaded.modes[0] == "deterministic"

    def reset(self) -> None:
        """A new episode: a policy with memory starts afresh."""
        reset = getattr(self.loaded.policy, "reset", None)
        if callable(reset):
            reset()

    def __call__(self, obs: np.ndarray, info: dict) -> np.ndarray:
        if self._lerobot:
            action = self.view.env_action(self.loaded.policy.predict(self.view._observation(info))[0])
        else:
            seen = self.view.observation(obs) if self.view is not self.env else obs
            action = self.loaded.policy.predict(seen, deterministic=self.deterministic)[0]
        return np.asarray(self.u.command_of(action), dtype=np.float32)


class _Corrections(CommandSource):
    """What both kinds of correcting operator share: the proposal, the frame's columns, the count."""

    def __init__(self, proposer: PolicyProposer) -> None:
        self.proposer = proposer
        self.takeovers = 0  # steps the operator drove, this session
        self.proposed: np.ndarray | None = None
        self.intervened = False

    @property
    def driver(self) -> str:
        return "operator" if self.intervened else "policy"

    def start_episode(self) -> None:
        self.proposer.reset()

    def frame_extras(self) -> dict:
        return {"is_intervention": self.intervened, "policy_action": self.proposed}

    def _step(self, command: np.ndarray, intervened: bool) -> np.ndarray:
        self.intervened = intervened
        self.takeovers += intervened
        return command


class KeyboardCorrections(_Corrections):
    """The policy acts every ``pace`` seconds unless the operator presses a key in that time."""

    def __init__(self, proposer: PolicyProposer, keys: KeySource, keymap: KeyMap, delta: float,
                 pace: float = 0.5) -> None:
        super().__init__(proposer)
        from bc2rl.teleop.recorder import KeyboardCommands

        self.keys = KeyboardCommands(keys, keymap, delta)
        self.pace = pace
        self.holding = False

    def next(self, obs, info) -> Command:
        self.proposed = self.proposer(obs, info)
        while True:
            key = self.keys.keys.read(None if self.holding else self.pace)
            if key == HOLD_KEY:
                self.holding = not self.holding
                continue
            if key is None or (key == WAIT_KEY and not self.holding):  # no key in time: the policy's step
                return self._step(self.proposed, False)
            cmd = self.keys.command(key)
            if cmd is None:  # an unmapped key
                continue
            if isinstance(cmd, str):
                return cmd
            return self._step(cmd, True)


class ExpertCorrections(_Corrections):
    """The scripted expert as the correcting operator (see the module's docstring); deterministic."""

    def __init__(self, proposer: PolicyProposer, env, departures: int = DEPARTURES,
                 takeover_steps: int = TAKEOVER_STEPS) -> None:
        super().__init__(proposer)
        self.env, self.expert = env.unwrapped, make_expert(env)
        self.departures, self.takeover_steps = departures, takeover_steps
        self._run = 0  # consecutive departures
        self._left = 0  # steps of the present takeover still to drive

    def start_episode(self) -> None:
        super().start_episode()
        self._run = self._left = 0

    def next(self, obs, info) -> Command:
        self.proposed = self.proposer(obs, info)
        own = np.asarray(self.env.command_of(self.expert(obs, info)), dtype=np.float32)
        departs = not np.allclose(own, self.proposed)
        self._run = self._run + 1 if departs else 0
        if self._left == 0 and self._run >= self.departures:
            self._left = self.takeover_steps
        if self._left > 0:
            self._left -= 1
            if self._left == 0 and departs:  # the policy still disagrees: keep driving
                self._left = 1
            return self._step(own, True)
        return self._step(self.proposed, False)


def watch(env, operator: ExpertCorrections, seeds) -> tuple[int, int]:
    """The stand-in operator watching the policy on the episodes ``env.reset(seed=s)`` for ``s`` in
    ``seeds``, taking over as it does in a session, nothing recorded: (takeover steps, steps).

    A session's takeover rate measures a few episodes that change every round; this measures a policy
    on fixed episodes (``bc2rl.experiments.dagger`` probes each round's policy on held-out ones)."""
    from bc2rl.envs.rollout import run_episodes

    u = env.unwrapped

    class Driving:  # the operator as a policy of bc2rl's one rollout loop
        def reset(self) -> None:
            operator.start_episode()

        def __call__(self, obs, info):
            return u.action_for(operator.next(obs, info))

    took = operator.takeovers
    steps = sum(r.length for r in run_episodes(env, Driving(), (int(s) for s in seeds)))
    return operator.takeovers - took, steps
