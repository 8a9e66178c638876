"""What the benchmarks share: the machine line, writing a section of docs/BENCHMARKS.md or of a results page
under docs/results/ (leaving the other sections as they are), and running `cli.py compare`."""

from __future__ import annotations

import json
import os
import platform
import re
import shutil
import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
DOC = REPO / "docs" / "BENCHMARKS.md"
HEADER = "# Benchmarks\n\nEach section is written by the script it names; rerun the command beside it to refresh it.\n"
#: BC where a rare key decides (docs/results/few-demos.md, "BC that keeps the rare keys"), as BCConfig fields:
#: the demonstrated key's log-likelihood, every demonstration trained on (no validation split).
NLL_BC = {"loss": "nll", "val_fraction": 0}


def bc_text(config: dict) -> str:
    """How a BC run trained, from its BCConfig fields: the loss, and the episodes held out."""
    split = (f"{config['val_fraction']:.0%} of the episodes held out" if config["val_fraction"]
             else "every episode trained on")
    return f"{config['loss'].upper()}, {split}"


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


def doc_link(target: Path, doc: Path) -> str:
    """A link from the page ``doc`` to the file ``target`` (a plot under docs/), relative as MkDocs resolves it."""
    return Path(os.path.relpath(target, doc.parent)).as_posix()


#: Options that choose where jobs run, not what they compute: left out of the rerun command.
BACKEND_OPTIONS = ("backend", "ray_address")


def add_backend_options(ap) -> None:
    """``--backend local|ray`` and ``--ray-address``, passed on to every ``cli.py compare`` / ``map``."""
    ap.add_argument("--backend", default="local", choices=("local", "ray"),
                    help="where the compares' jobs run (cli.py compare --backend)")
    ap.add_argument("--ray-address", default=None, help="with --backend ray: the cluster to join")


def backend_args(args) -> list[str]:
    """The ``--backend`` (and ``--ray-address``) arguments of ``cli.py compare`` / ``map`` for ``args``."""
    if args is None or getattr(args, "backend", "local") == "local":
        return []
    return ["--backend", args.backend, *(["--ray-address", args.ray_address] if args.ray_address else [])]


def rerun_command(script: str, args) -> str:
    """The command that reruns ``benchmarks/<script>`` with every option of ``args`` spelled out
    (but where its jobs ran)."""
    parts = [f"python benchmarks/{script}"]
    for key, value in vars(args).items():
        if key in BACKEND_OPTIONS:
            continue
        if value is None:  # an option left at its default of none
            continue
        if isinstance(value, bool):  # a flag: given or not
            parts += [f"--{key.replace('_', '-')}"] if value else []
            continue
        value = " ".join(map(str, value)) if isinstance(value, (list, tuple)) else value
        parts.append(f"--{key.replace('_', '-')} {value}")
    return " ".join(parts)


def run_compare(cmd: list[str], args=None) -> dict:
    """Run (or resume) ``python cli.py compare …`` with these arguments (on ``args``'s backend, with its
    ``demo_draw`` if it has one, else the fixed draw, which the tables in docs/ were measured with);
    its results.json."""
    draw = [] if "--demo-draw" in cmd else ["--demo-draw", getattr(args, "demo_draw", None) or "fixed"]
    subprocess.run([sys.executable, str(REPO / "cli.py"), *cmd, *draw, *backend_args(args)], check=True, cwd=REPO)
    return json.loads((Path(cmd[cmd.index("--out") + 1]) / "results.json").read_text())


def heldout_iqm(results: dict, method: str, mode: str) -> str:
    """A compare's held-out success of ``method`` in ``mode`` over its seeds: IQM [95 % CI]."""
    from bc2rl.experiments.compare import fmt_interval
    from bc2rl.experiments.stats import iqm_interval

    i = iqm_interval([seed[method]["final"][mode]["success_rate"] for seed in results["curves"].values()])
    return fmt_interval(i["iqm"], i["ci95"])


def steps(v: dict) -> str:
    """A compare's steps to a success level over seeds: the mean over the seeds that reached it."""
    if v["reached"] == 0:
        return "not reached"
    n = len(v["per_seed"])
    return f"{v['mean']:,.0f}" + ("" if v["reached"] == n else f" ({v['reached']}/{n} seeds)")


def copy_finished_runs(source: Path, target: Path, seeds: int, methods) -> None:
    """Copy a compare's dataset and the finished runs of ``methods`` on its first ``seeds`` seeds into
    another compare's folder (once: what ``target`` holds already is kept)."""
    if (source / "dataset").exists() and not (target / "dataset").exists():
        shutil.copytree(source / "dataset", target / "dataset")
    for seed in range(seeds):
        own = source / f"seed_{seed}" / "dataset"  # a per-seed draw's
        if own.exists() and not (target / f"seed_{seed}" / "dataset").exists():
            shutil.copytree(own, target / f"seed_{seed}" / "dataset")
        for method in methods:
            run = source / f"seed_{seed}" / method
            if (run / "done.json").exists() and not (target / f"seed_{seed}" / method).exists():
                shutil.copytree(run, target / f"seed_{seed}" / method)
