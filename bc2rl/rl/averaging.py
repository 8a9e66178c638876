"""Weight averaging over a run's last updates (stochastic weight averaging, as Nikishin et al. 2018
do for RL), a mixin for SB3's algorithms.

An algorithm that mixes in :class:`WeightAveraging` keeps, over the run's last ``average_last``
share of env steps, the uniform mean of one network's weights after each of its updates, and loads
it when ``learn`` ends (an interrupted run too), so the saved model is the average. The curve's
evaluations during training see the live weights, as SB3's callbacks do.
"""

from __future__ import annotations

from typing import Any

import torch as th


def schedule_problem(learning_rate: float, learning_rate_end: float, average_last: float) -> str | None:
    """What is wrong with a learning rate decaying to ``learning_rate_end`` and an averaged share
    ``average_last`` (a one-line message naming the flag), or None."""
    if not 0 <= learning_rate_end <= learning_rate:
        return (f"--learning-rate-end {learning_rate_end} must lie in 0..--learning-rate ({learning_rate}): "
                "the rate decays to it")
    if not 0.0 <= average_last <= 1.0:
        return f"--average-last {average_last} is outside [0, 1]: it is a share of the run"
    return None


class WeightAveraging:
    """Mixin: set ``average_last`` (a share of the run in [0, 1], 0: off) before ``super().__init__``,
    call :meth:`_after_update` after each update, and name the averaged network and the copies that
    take the mean in :meth:`_averaged_networks`."""

    average_last: float = 0.0

    def _init_averaging(self, average_last: float) -> None:
        self.average_last = float(average_last)  # checked where the hyper-parameters are resolved
        self._average: list[th.Tensor] | None = None
        self.averaged_updates, self._averaging = 0, False

    def _averaged_networks(self) -> tuple[th.nn.Module, list[th.nn.Module]]:
        """(the network whose weights are averaged, every network that takes the mean at the end)."""
        raise NotImplementedError

    def learn(self, *args: Any, **kwargs: Any):
        # a resumed run goes on with the mean its resume point kept (bc2rl.rl.resume)
        self._average, self.averaged_updates = getattr(self, "_restored_average", None) or (None, 0)
        self._restored_average, self._averaging = None, True
        try:
            return super().learn(*args, **kwargs)
        finally:  # an interrupted run keeps what it averaged too
            self._averaging = False
            self.use_average()

    def _after_update(self) -> None:
        """Add the network's weights to the mean if the run is in its last ``average_last`` share."""
        if not (self._averaging and self.average_last > 0 and self._current_progress_remaining <= self.average_last):
            return
        params = [p.detach() for p in self._averaged_networks()[0].parameters()]
        self.averaged_updates += 1
        if self._average is None:
            self._average = [p.clone() for p in params]
            return
        for mean, p in zip(self._average, params, strict=True):
            mean.add_(p - mean, alpha=1.0 / self.averaged_updates)

    def use_average(self) -> None:
        """Load the averaged weights (if any were averaged) into every network that takes them."""
        if self._average is None:
            return
        with th.no_grad():
            for net in self._averaged_networks()[1]:
                for p, mean in zip(net.parameters(), self._average, strict=True):
                    p.copy_(mean)
        self._average = None

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "_average", "_restored_average"]
