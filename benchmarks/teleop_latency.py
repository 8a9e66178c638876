"""Key-to-panel latency of a keyboard recording, as an operator in a terminal feels it.

    python benchmarks/teleop_latency.py [--presses 10]

Runs ``cli.py record --keyboard terminal --no-gui`` in a pseudo-terminal (its controlling
terminal, as tmux or SSH give it), waits until the panel says it is ready, then presses a joint key
every 0.3 s and times each press until the panel shows the step it made. Reports the start-up time
(launch to ready) and the latency of the first press and of the others, for a state-only recording
and for one with ``--camera``. Target: ≤ 100 ms for every press, the first included. Writes its
table into docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import pty
import re
import select
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from report import REPO, machine, write_section

ANSI = re.compile(rb"\x1b\[[0-9;?]*[A-Za-z]|\x1b[()][0-9A-Za-z]")


class PanelSession:
    """``cli.py record`` in a pseudo-terminal: press keys, read what the panel shows."""

    def __init__(self, args: list[str]) -> None:
        self.started = time.perf_counter()
        self.pid, self.fd = pty.fork()
        if self.pid == 0:  # the child: its controlling terminal is the pty
            os.chdir(REPO)
            os.environ.update(MPLBACKEND="Agg", HF_HUB_OFFLINE="1", COLUMNS="200", LINES="50", TERM="xterm")
            os.execv(sys.executable, [sys.executable, str(REPO / "cli.py"), "record", *args])
        self.buffer = b""  # what the panel printed, without its terminal control sequences
        self._raw = b""

    def wait_for(self, pattern: re.Pattern, timeout: float = 120.0, after: int = 0) -> tuple[re.Match, float]:
        """The first match of ``pattern`` in the output past offset ``after``, and when it came."""
        deadline = time.perf_counter() + timeout
        while True:
            m = pattern.search(self.buffer, after)
            if m:
                return m, time.perf_counter()
            if time.perf_counter() > deadline:
                raise TimeoutError(f"the panel never showed {pattern.pattern!r}; it printed: {self.buffer[-500:]!r}")
            if select.select([self.fd], [], [], 0.005)[0]:
                try:
                    self._raw += os.read(self.fd, 65536)
                except OSError:  # the child exited
                    raise TimeoutError(f"record exited: {self.buffer[-500:]!r}") from None
                cut = self._raw.rfind(b"\x1b")  # a control sequence may be split across reads
                done, self._raw = (self._raw, b"") if cut < 0 or len(self._raw) - cut > 16 else (self._raw[:cut], self._raw[cut:])
                self.buffer += ANSI.sub(b"", done)

    def press(self, key: str, step: int) -> float:
        """Press ``key`` and wait until the panel shows ``step``; the seconds that took."""
        mark = len(self.buffer)
        t = time.perf_counter()
        os.write(self.fd, key.encode())
        self.wait_for(re.compile(rb"step\s+%d\b" % step), after=mark)
        return time.perf_counter() - t

    def close(self) -> None:
        os.write(self.fd, b"q")
        try:
            while True:
                if select.select([self.fd], [], [], 5.0)[0]:
                    if not os.read(self.fd, 65536):
                        break
                else:
                    break
        except OSError:
            pass
        os.waitpid(self.pid, 0)


def session(presses: int, camera: bool) -> dict:
    folder = Path(tempfile.mkdtemp(prefix="bc2rl_latency_"))
    args = ["--task", "reach-valve", "--dataset", str(folder / "ds"), "--episodes", "1", "--keyboard", "terminal",
            "--no-gui"] + (["--camera"] if camera else [])
    s = PanelSession(args)
    try:
        _, ready = s.wait_for(re.compile(rb"ready"))
        startup = ready - s.started
        latencies = []
        for k in range(presses):
            time.sleep(0.3)  # a person's pace
            latencies.append(s.press("u" if k % 2 == 0 else "j", k + 1))
    finally:
        s.close()
        shutil.rmtree(folder, ignore_errors=True)
    return {"startup": startup, "first": latencies[0], "rest": latencies[1:]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--presses", type=int, default=10)
    args = ap.parse_args()
    lines = ["## Teleop latency (`benchmarks/teleop_latency.py`)", "",
             f"Command: `python benchmarks/teleop_latency.py --presses {args.presses}`. Machine: {machine()}.", "",
             "| recording | start-up to ready, s | first press, ms | other presses: median / max, ms | target ≤ 100 ms |",
             "|---|---:|---:|---:|---|"]
    for camera in (False, True):
        r = session(args.presses, camera)
        worst = max([r["first"], *r["rest"]])
        lines.append(f"| {'--camera' if camera else 'state only'} | {r['startup']:.1f} | {r['first'] * 1e3:.0f} "
                     f"| {np.median(r['rest']) * 1e3:.0f} / {max(r['rest']) * 1e3:.0f} "
                     f"| {'met' if worst <= 0.1 else 'missed'} |")
        print(lines[-1])
    lines += ["", "Latency: from writing the key into the terminal to the panel showing the step it made "
              "(rich redraws the panel after each step; the env steps 8 physics substeps)."]
    write_section("teleop_latency", "\n".join(lines))
    print("wrote", REPO / "docs" / "BENCHMARKS.md")


if __name__ == "__main__":
    main()
