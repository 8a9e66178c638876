"""The bc2rl command line (typer). ``python cli.py --help`` from a checkout, or ``bc2rl --help``.

One module per area, each adding its commands to the one app (``common.app``); importing them here
registers the commands in the order ``--help`` lists them.
"""

from __future__ import annotations

import sys

from rich.markup import escape

from bc2rl.cli import collect, learn, experiments, data, robot, camera, sysid  # noqa: F401, I001  (register the commands, in --help's order)
from bc2rl.cli.common import UserError, app, err_console

__all__ = ["app", "main"]


def main(args: list[str] | None = None) -> None:
    """Console-script entry point: user errors become one line on stderr and exit code 2. ``args``:
    the command line (default: ``sys.argv[1:]``)."""
    try:
        app(args)
    except UserError as e:
        # escaped: rich would drop a "[lo, hi]" in a message as an unknown markup tag
        err_console.print(f"[bold red]error:[/] {escape(str(e))}", soft_wrap=True, highlight=False, emoji=False)
        sys.exit(2)

