"""The operator's display: a rich live panel showing what the agent sees."""

from __future__ import annotations

import numpy as np
from rich.console import Console
from rich.live import Live
from rich.panel import Panel
from rich.table import Table

from bc2rl.teleop.sideview import LEGEND, SideView


class OperatorDisplay:
    """Live panel: observation (scaled and raw), reward, step, success, episode count, key help,
    and beside them the arm and the valve seen from the side (:class:`SideView`) when ``env`` is given."""

    def __init__(self, task: str, help_text: str, console: Console | None = None, env=None, corrections=None) -> None:
        self.task, self.help_text, self.env = task, help_text, env
        self.corrections = corrections  # a correction session's source: who drives, the proposal, the takeovers
        self.view = SideView() if env is not None else None
        self.console = console or Console()
        self.live = Live(console=self.console, auto_refresh=False, transient=False)

    def __enter__(self):
        self.live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.live.__exit__(*exc)

    def update(self, obs, info, reward: float, step: int, saved: int, episodes: int, ret: float) -> None:
        t = Table.grid(padding=(0, 2))
        t.add_column(style="bold cyan")
        t.add_column()
        t.add_row("observation", np.array2string(np.asarray(obs), precision=3, suppress_small=True))
        t.add_row("joints (rad)", np.array2string(info["joint_positions"], precision=3))
        if len(info["robot_state"]) > len(info["joint_positions"]):  # the task drives the gripper
            t.add_row("gripper (m)", f"{info['robot_state'][-1]:+.4f}" + ("  [green]gripping[/]" if info.get("grip_held") else ""))
        t.add_row("task state", np.array2string(info["environment_state"], precision=4))
        t.add_row("reward / return", f"{reward:+.3f} / {ret:+.2f}")
        t.add_row("step", str(step) + ("  [green]ready[/]" if step == 0 else ""))
        t.add_row("success", "[green]yes[/]" if info.get("is_success") else "no")
        t.add_row("episodes saved", f"{saved} / {episodes}")
        c = self.corrections
        if c is not None and c.proposed is not None:
            who = "[yellow]operator[/]" + (" (holding: t hands back)" if getattr(c, "holding", False) else "")
            t.add_row("driving", who if c.intervened else "policy")
            t.add_row("policy proposes", np.array2string(c.proposed, precision=3))
            t.add_row("takeovers", str(c.takeovers))
        t.add_row("keys", self.help_text)
        body = t
        if self.view is not None:
            t.add_row("side view", LEGEND)
            body = Table.grid(padding=(0, 3))
            body.add_row(self.view.draw(self.env).text(), t)
        self.live.update(Panel(body, title=f"bc2rl record — {self.task}"), refresh=True)
