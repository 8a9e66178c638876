"""Test-suite time: the suite's wall time and its slowest tests, with their share of the total.

    python benchmarks/suite_time.py [--top 15] [--numprocesses N|auto|0]

Runs ``python -m pytest --durations=0 --durations-min=0 -q -p no:cacheprovider`` (with the ``addopts`` of
pyproject.toml: pytest-xdist's workers and distribution, unless ``--numprocesses`` says otherwise;
``0`` runs every test in one process) and writes the slowest tests (setup, call and teardown
summed) and the slowest test files into docs/BENCHMARKS.md. A test's share is of the summed test
time, which across xdist workers exceeds the wall time. The machine's load average before and
after says how much else ran beside the suite.
"""

from __future__ import annotations

import argparse
import os
import re
import resource
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

from report import REPO, machine, write_section

DURATION = re.compile(r"^\s*([\d.]+)s (setup|call|teardown)\s+(\S+)")
SUMMARY = re.compile(r"^=*\s*(.*?) in ([\d.]+)s")


def cpu_seconds() -> float:
    """User + system CPU of the processes this one has waited for (pytest, its workers and theirs)."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def run_suite(numprocesses: str | None) -> tuple[list[str], str, float, float]:
    """(pytest's command, its output, wall seconds, CPU seconds)."""
    cmd = [sys.executable, "-m", "pytest", "--durations=0", "--durations-min=0", "-q", "-p", "no:cacheprovider"]
    if numprocesses is not None:
        cmd += ["-n", numprocesses]
    t0, cpu0 = time.perf_counter(), cpu_seconds()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True,
                          env={**os.environ, "MPLBACKEND": "Agg", "HF_HUB_OFFLINE": "1"})
    wall, cpu = time.perf_counter() - t0, cpu_seconds() - cpu0
    if proc.returncode not in (0, 1):  # 1: some test failed (reported below); otherwise pytest could not run
        sys.exit(f"pytest exited with {proc.returncode}:\n{proc.stdout[-3000:]}{proc.stderr[-3000:]}")
    return cmd, proc.stdout, wall, cpu


def parse(output: str) -> tuple[dict[str, float], str, float]:
    """(seconds per test id, pytest's outcome line, pytest's own seconds)."""
    tests: dict[str, float] = defaultdict(float)
    outcome, seconds = "", float("nan")
    for line in output.splitlines():
        m = DURATION.match(line)
        if m:
            tests[m.group(3)] += float(m.group(1))
        m = SUMMARY.match(line)
        if m and ("passed" in m.group(1) or "failed" in m.group(1)):
            outcome, seconds = m.group(1).strip("= "), float(m.group(2))
    return dict(tests), outcome, seconds


def workers(numprocesses: str | None) -> int:
    """How many workers pytest-xdist starts for ``-n`` (None: pyproject.toml's addopts, ``-n auto``)."""
    n = numprocesses or "auto"
    if n in ("auto", "logical"):  # as xdist counts them on Python 3.11
        if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
            return int(os.environ["PYTEST_XDIST_AUTO_NUM_WORKERS"])
        import psutil

        return psutil.cpu_count(logical=n == "logical") or os.cpu_count() or 1
    return max(1, int(n))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=15, help="slowest tests to list")
    ap.add_argument("--numprocesses", default=None,
                    help="pytest-xdist's -n (default: pyproject.toml's addopts; 0: one process)")
    ap.add_argument("--log", default=None, help="also write pytest's output to this file")
    args = ap.parse_args()
    load_before = os.getloadavg()
    cmd, output, wall, cpu = run_suite(args.numprocesses)
    if args.log:
        Path(args.log).write_text(output)
    load_after = os.getloadavg()
    tests, outcome, pytest_s = parse(output)
    total = sum(tests.values())
    files: dict[str, float] = defaultdict(float)
    counts: dict[str, int] = defaultdict(int)
    for test, s in tests.items():
        files[test.split("::")[0]] += s
        counts[test.split("::")[0]] += 1
    print(f"{outcome} in {pytest_s:.0f} s (wall {wall:.0f} s, CPU {cpu:.0f} s); summed test time {total:.0f} s")
    for line in output.splitlines():  # pytest's short summary (-ra): what failed or errored, and why
        if line.startswith(("FAILED ", "ERROR ")):
            print(line)
    shown = " ".join(["python", "-m", "pytest", *cmd[3:]])
    rerun = "python benchmarks/suite_time.py" + (f" --top {args.top}" if args.top != 15 else "") + (
        f" --numprocesses {args.numprocesses}" if args.numprocesses is not None else "")
    lines = [
        "## Test-suite time (`benchmarks/suite_time.py`)",
        "",
        f"Command: `{rerun}` (it runs `{shown}`, with pyproject.toml's addopts). Machine: {machine()}; "
        f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after (other work on the machine slows the suite).",
        f"**{outcome} in {pytest_s:.0f} s** "
        f"{'in one process' if args.numprocesses == '0' else f'on {workers(args.numprocesses)} pytest-xdist workers'}, "
        f"{cpu:.0f} CPU seconds (user + system, pytest and the processes it started; on an idle machine the "
        f"wall time cannot fall below that ÷ {os.cpu_count()} cores). The tests' own times (setup + call + "
        f"teardown) sum to {total:.0f} s; a share is of that sum.",
        "",
        "| slowest tests | s | share |",
        "|---|---:|---:|",
    ]
    ranked = sorted(tests.items(), key=lambda kv: -kv[1])
    for test, s in ranked[:args.top]:
        lines.append(f"| `{test}` | {s:.1f} | {s / total:.1%} |")
    rest = ranked[args.top:]
    lines.append(f"| the other {len(rest)} | {sum(s for _, s in rest):.1f} | {sum(s for _, s in rest) / total:.1%} |")
    lines += ["", "| test files, slowest first | tests | s | share |", "|---|---:|---:|---:|"]
    for f, s in sorted(files.items(), key=lambda kv: -kv[1]):
        lines.append(f"| `{f}` | {counts[f]} | {s:.1f} | {s / total:.1%} |")
    print("wrote", write_section("suite_time", "\n".join(lines)))


if __name__ == "__main__":
    main()
