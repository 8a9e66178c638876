"""Every command in the README's and the docs pages' shell blocks is checked against what it names: each
``python cli.py`` line is parsed by the command line itself (its command, every flag, every value's type and
choices, without running it), each ``make`` target and benchmark script exists and takes the flags given, and
each other program is installed. The README's tour runs end to end with small budgets substituted, every other
flag as written. The test prints what it checked and how; a line it cannot place fails it."""

from __future__ import annotations

import functools
import os
import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").rglob("*.md"))]
#: The README's tour, run for real in a scratch folder with these budgets in place of its own.
SMALL = {"--episodes": "2", "--timesteps": "256"}
#: Programs other packages install, checked to be on the venv's path.
EXTERNAL = ("lerobot-", "echo ", "sudo ", ".venv/bin/python -m pip", "python3.11 -m venv")


def shell_lines(text: str) -> list[str]:
    """The commands of a page's ```bash blocks: continuation lines joined, comments dropped."""
    out, block = [], None
    for line in text.splitlines():
        if line.strip().startswith("```"):
            block = [] if block is None and line.strip() == "```bash" else None
            continue
        if block is None:
            continue
        text = line.split(" # ")[0].rstrip() if not line.lstrip().startswith("#") else ""
        if out and out[-1].endswith("\\"):
            out[-1] = out[-1][:-1].rstrip() + " " + text.strip()
        elif text.strip():
            out.append(text.strip())
    return out


@functools.cache
def _commands():
    import typer.main

    from bc2rl.cli import app

    return typer.main.get_command(app)


def check_cli(args: list[str]) -> str:
    """Parse ``python cli.py ARGS`` as the CLI would (the values' types and ranges too), without running it;
    returns the command's name."""
    group, path = _commands(), []
    while hasattr(group, "commands") and args and not args[0].startswith("-"):
        name = args.pop(0)
        if name not in group.commands:
            raise AssertionError(f"no command `{' '.join([*path, name])}`")
        group, path = group.commands[name], [*path, name]
    names = {opt for p in group.params for opt in (*p.opts, *p.secondary_opts)}
    for arg in args:
        flag = arg.split("=")[0]
        if flag.startswith("--") and flag not in names:
            raise AssertionError(f"`{' '.join(path)}` has no option {flag}")
    group.make_context(" ".join(path), list(args), resilient_parsing=False)
    return " ".join(path)


def check_script(words: list[str]) -> None:
    script = REPO / words[0]
    assert script.exists(), f"no script {words[0]}"
    source = script.read_text()
    for flag in (w.split("=")[0] for w in words[1:] if w.startswith("--")):
        assert f'"{flag}"' in source or flag in ("--help",), f"{words[0]} takes no {flag}"


def check_make(target: str) -> None:
    assert re.search(rf"^{re.escape(target)}:", (REPO / "Makefile").read_text(), re.M), f"no make target {target}"


@pytest.fixture(scope="module")
def checked():
    """Every page's shell lines, each checked: [(page, line, how)]."""
    rows = []
    for page in PAGES:
        for line in shell_lines(page.read_text()):
            words = shlex.split(line.replace(" &", ""))
            where = page.relative_to(REPO)
            try:
                if words[0] == "python" and words[1] == "cli.py":
                    how = f"parsed: {check_cli(words[2:])}"
                elif words[0] in ("python", ".venv-peers/bin/python", ".venv/bin/python") and words[1].startswith("benchmarks/"):
                    check_script(words[1:])
                    how = "script and flags found"
                elif words[0] == "make":
                    check_make(words[1])
                    how = "make target found"
                elif line.startswith(EXTERNAL):
                    program = words[0]
                    assert program in ("echo", "sudo", "python3.11", ".venv/bin/python") or shutil.which(
                        program, path=str(Path(sys.executable).parent)), f"{program} is not installed"
                    how = "external program"
                else:
                    raise AssertionError("a line this test cannot place: teach it, or write it as one of the kinds above")
            except Exception as e:  # noqa: BLE001  (a parse error is the CLI's own message)
                raise AssertionError(f"{where}: `{line}`: {e}") from None
            rows.append((str(where), line, how))
    return rows


def test_every_command_in_the_docs_names_what_exists(checked, capsys):
    assert len(checked) > 50
    for wrong, said in ((["bc", "--bogus", "1"], "no option --bogus"), (["robot", "nope"], "no command `robot nope`"),
                        (["finetune", "--task", "reach-valve", "--out", "x", "--timesteps", "many"], "valid integer")):
        with pytest.raises(Exception, match=said):  # what the check catches
            check_cli(wrong)
    with capsys.disabled():
        kinds: dict[str, int] = {}
        pages: dict[str, dict[str, int]] = {}
        for page, _, how in checked:
            kind = how.split(":")[0]
            kinds[kind] = kinds.get(kind, 0) + 1
            pages.setdefault(page, {})[kind] = pages.setdefault(page, {}).get(kind, 0) + 1
        print(f"\ndocs commands: {len(checked)} lines checked ({', '.join(f'{k} {v}' for k, v in sorted(kinds.items()))}); "
              "the README's tour also runs (test_the_readme_tour_runs_with_small_budgets)")
        for page, counts in pages.items():  # what was checked where, page by page: nothing skipped silently
            print(f"  {page}: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))


def test_the_readme_tour_runs_with_small_budgets(tmp_path):
    text = (REPO / "README.md").read_text()
    tour = text[text.index("## A five-minute tour"):text.index("## The real arm")]
    lines = shell_lines(tour)
    assert [line.split()[2] for line in lines] == ["record", "bc", "finetune", "eval"]
    env = {**os.environ, "MPLBACKEND": "Agg", "HF_HUB_OFFLINE": "1"}
    for line in lines:
        words = shlex.split(line)
        for flag, value in SMALL.items():  # the budgets, smaller; every other flag as written
            if flag in words:
                words[words.index(flag) + 1] = value
        if words[2] == "bc":
            words += ["--epochs", "1", "--eval-episodes", "2"]
        if words[2] == "eval":
            words += ["--episodes", "2"]
        r = subprocess.run([sys.executable, str(REPO / "cli.py"), *words[2:]], cwd=tmp_path, env=env,
                           capture_output=True, text=True)
        assert r.returncode == 0, f"`{' '.join(words)}`: {r.stderr[-2000:]}"
    assert (tmp_path / "runs" / "reach_ft" / "config.yaml").exists()

