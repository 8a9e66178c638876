"""The bc2rl command line (typer). ``python cli.py --help`` from a checkout, or ``bc2rl --help``."""

from __future__ import annotations

import sys

import typer
from rich.console import Console
from rich.table import Table

from bc2rl.envs import TASKS, get_task
from bc2rl.envs.tasks import VARIANTS

app = typer.Typer(
    help="From keyboard demonstrations to a fine-tuned PPO policy on OpenManipulator-X valve tasks.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
console = Console()
err_console = Console(stderr=True)

TASK_HELP = f"Task: {' | '.join(TASKS)}."
VARIANT_HELP = f"Task variant: {' | '.join(VARIANTS)} (random: valve position, handle angle, joint noise)."


class UserError(Exception):
    """A problem with the user's input: printed as one line, exit code 2."""


@app.callback()
def _root() -> None:
    """From keyboard demonstrations to a fine-tuned PPO policy on OpenManipulator-X valve tasks."""


def _check_task(task: str, variant: str = "thesis") -> dict:
    try:
        return get_task(task).env_kwargs(variant)
    except ValueError as e:
        raise UserError(str(e)) from None


@app.command()
def experts(
    episodes: int = typer.Option(200, help="Seeded episodes per task."),
    task: list[str] = typer.Option(list(TASKS), help=TASK_HELP),
    variant: str = typer.Option("thesis", help=VARIANT_HELP),
    seed: int = typer.Option(0, help="First episode seed."),
) -> None:
    """Roll out the scripted experts and print their success table."""
    from rich.progress import Progress

    from bc2rl.envs import make_env
    from bc2rl.envs.experts import make_expert
    from bc2rl.envs.rollout import run_episode, summarise

    table = Table(title=f"Scripted experts ({variant} variant, {episodes} seeded episodes each)")
    for col in ("task", "success", "95 % CI", "mean return", "mean length"):
        table.add_column(col, justify="left" if col == "task" else "right")
    with Progress(console=console, transient=True) as progress:
        for name in task:
            env = make_env(name, **_check_task(name, variant))
            expert = make_expert(env)
            bar = progress.add_task(name, total=episodes)
            results = []
            for s in range(seed, seed + episodes):
                results.append(run_episode(env, expert, s))
                progress.advance(bar)
            env.close()
            m = summarise(results)
            lo, hi = m["success_ci95"]
            table.add_row(name, f"{m['success_rate']:.1%}", f"{lo:.1%}–{hi:.1%}",
                          f"{m['mean_return']:.2f}", f"{m['mean_length']:.1f}")
    console.print(table)


def main() -> None:
    """Console-script entry point: user errors become one line on stderr and exit code 2."""
    try:
        app()
    except UserError as e:
        err_console.print(f"[bold red]error:[/] {e}")
        sys.exit(2)


if __name__ == "__main__":
    main()
