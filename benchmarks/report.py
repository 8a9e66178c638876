"""What the benchmarks share: the machine line, writing a section of docs/BENCHMARKS.md or
docs/RESULTS.md (leaving the other sections as they are), and running `cli.py compare`."""

from __future__ import annotations

import json
import platform
import re
import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "BENCHMARKS.md"
HEADER = "# Benchmarks\n\nEach section is written by the script it names; rerun the command beside it to refresh it.\n"


def machine() -> str:
    import os

    return f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}, torch {torch.__version__}"


def write_section(name: str, body: str, doc: Path = DOC, header: str = HEADER) -> Path:
    """Replace (or append) the section between this benchmark's markers in ``doc``."""
    text = doc.read_text() if doc.exists() else header
    begin, end = f"<!-- begin {name} -->", f"<!-- end {name} -->"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    pattern = re.compile(re.escape(begin) + ".*?" + re.escape(end), re.S)
    text = pattern.sub(lambda _: block, text) if pattern.search(text) else text.rstrip() + "\n\n" + block + "\n"
    doc.parent.mkdir(parents=True, exist_ok=True)
    doc.write_text(text)
    return doc


def rerun_command(script: str, args) -> str:
    """The command that reruns ``benchmarks/<script>`` with every option of ``args`` spelled out."""
    parts = [f"python benchmarks/{script}"]
    for key, value in vars(args).items():
        value = " ".join(map(str, value)) if isinstance(value, (list, tuple)) else value
        parts.append(f"--{key.replace('_', '-')} {value}")
    return " ".join(parts)


def run_compare(cmd: list[str]) -> dict:
    """Run (or resume) ``python cli.py compare …`` with these arguments; its results.json."""
    subprocess.run([sys.executable, str(REPO / "cli.py"), *cmd], check=True, cwd=REPO)
    return json.loads((Path(cmd[cmd.index("--out") + 1]) / "results.json").read_text())


def heldout_iqm(results: dict, method: str, mode: str) -> str:
    """A compare's held-out success of ``method`` in ``mode`` over its seeds: IQM [95 % CI]."""
    from bc2rl.experiments.compare import fmt_interval
    from bc2rl.experiments.stats import iqm_interval

    i = iqm_interval([seed[method]["final"][mode]["success_rate"] for seed in results["curves"].values()])
    return fmt_interval(i["iqm"], i["ci95"])
