"""The operator beside the real arm: prompts on the panel, the confirmation key, the emergency stop.

:class:`WatchedKeys` wraps the session's key source so that the emergency-stop key is seen even
while the arm settles between two key presses, without losing the keys pressed meanwhile.
"""

from __future__ import annotations

from rich.console import Console

from bc2rl.hardware.world import Operator
from bc2rl.teleop.keys import CONFIRM_KEYS, ESTOP_KEY, KeySource


class WatchedKeys(KeySource):
    """A key source whose emergency-stop key is noticed by :meth:`poll_estop` at any time; every other
    key waits, in order, for the next :meth:`read`."""

    def __init__(self, keys: KeySource) -> None:
        self.keys = keys
        self.name = keys.name
        self._pending: list[str] = []
        self.estop = False

    def poll_estop(self) -> bool:
        """Take the keys pressed so far; True once the emergency-stop key was among them. A key file is
        not read ahead: a script's keys are all there at once, and its stop counts where it stands."""
        while not self.estop and self.keys.name != "file":
            key = self.keys.read(0)
            if key is None:
                break
            if key == ESTOP_KEY:
                self.estop = True
            else:
                self._pending.append(key)
        return self.estop

    def read(self, timeout: float | None = None) -> str | None:
        if self.estop:
            return ESTOP_KEY
        if self._pending:
            return self._pending.pop(0)
        return self.keys.read(timeout)

    def close(self) -> None:
        self.keys.close()


class PanelOperator(Operator):
    """Asks on the console, answers with the session's keys (Enter or ``c`` confirms, Esc or ``q``
    stops, ``y``/``n`` judge an episode, space is the emergency stop)."""

    def __init__(self, keys: WatchedKeys, console: Console | None = None) -> None:
        self.keys, self.console = keys, console or Console(stderr=True)

    def set_valve(self, angle_deg: float, reading_deg: float | None) -> bool:
        reads = "" if reading_deg is None else f" (the sensor reads {reading_deg:+.1f}°)"
        self.console.print(f"[bold]set the valve's handle to {angle_deg:+.1f}°[/] (0 upright, + away from the arm)"
                           f"{reads}, then press Enter or c; Esc or q stops")
        while True:
            key = self.keys.read(0.2)
            if key in CONFIRM_KEYS:
                return True
            if key in ("esc", "q", ESTOP_KEY):
                return False

    def emergency_stop(self) -> bool:
        return self.keys.poll_estop()

    def judge_success(self, computed: bool) -> bool:
        self.console.print(f"episode over; the env computes {'success' if computed else 'failure'}: was it a success? "
                           "y or n")
        while True:
            key = self.keys.read(0.2)
            if key in ("y", "n"):
                return key == "y"
