"""MkDocs hook: the command reference page, generated at build time from the CLI's own help, so it never drifts."""

from __future__ import annotations

import os

from mkdocs.structure.files import File

PAGE = "reference/cli.md"


def _commands(group, prefix: tuple[str, ...] = ()):
    """(path, click command) of every command, groups' subcommands after their group."""
    for name, command in group.commands.items():
        path = (*prefix, name)
        yield path, command
        if hasattr(command, "commands"):  # a group (typer's own click: not click.Group)
            yield from _commands(command, path)


def reference() -> str:
    import typer.main
    from typer.testing import CliRunner

    from bc2rl.cli import app

    runner, root = CliRunner(), typer.main.get_command(app)
    env = {"COLUMNS": "100", "NO_COLOR": "1", "TERM": "dumb"}
    parts = ["# Command reference", "",
             "Every command's `--help`, as `python cli.py COMMAND --help` prints it (generated when the docs are built).", ""]
    for path, _ in _commands(root):
        out = runner.invoke(app, [*path, "--help"], env=env, terminal_width=100, prog_name="cli.py")
        if out.exit_code != 0:
            raise RuntimeError(f"`python cli.py {' '.join(path)} --help` failed: {out.output[-500:]}")
        parts += [f"## `{' '.join(path)}`", "", "```text", out.output.rstrip(), "```", ""]
    return "\n".join(parts)


def on_files(files, config):
    os.environ.setdefault("MPLBACKEND", "Agg")
    files.append(File.generated(config, PAGE, content=reference()))
    return files
