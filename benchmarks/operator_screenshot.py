"""A screenshot of a recording session: the PyBullet GUI beside the operator's panel, on a virtual
X display, keys sent to the GUI window as a person types them.

    python benchmarks/operator_screenshot.py [--out docs/operator.png]

Needs Xvfb, xdotool, xterm and ImageMagick (Debian/Ubuntu: ``apt install xvfb xdotool xterm
imagemagick``). Records one reach-valve episode into a temporary dataset, presses a few keys, and
captures the screen before the last one.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
TOOLS = ("Xvfb", "xdotool", "xterm", "import")


def wait_for_window(name: str, env: dict, timeout: float = 60.0) -> str:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = subprocess.run(["xdotool", "search", "--name", name], env=env, capture_output=True, text=True)
        if found.stdout.split():
            return found.stdout.split()[0]
        time.sleep(0.5)
    raise SystemExit(f"no window named {name!r} appeared within {timeout:.0f} s")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "docs" / "operator.png")
    ap.add_argument("--display", default=":93")
    args = ap.parse_args()
    missing = [t for t in TOOLS if shutil.which(t) is None]
    if missing:
        raise SystemExit(f"needs {', '.join(missing)}: apt install xvfb xdotool xterm imagemagick")
    env = {**os.environ, "DISPLAY": args.display, "MPLBACKEND": "Agg", "HF_HUB_OFFLINE": "1", "LP_NUM_THREADS": "1"}
    xvfb = subprocess.Popen(["Xvfb", args.display, "-screen", "0", "2260x790x24"], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    term = None
    try:
        time.sleep(1.0)
        with tempfile.TemporaryDirectory() as tmp:
            record = (f"cd {REPO} && {sys.executable} cli.py record --task reach-valve --variant random --dataset "
                      f"{tmp}/ds --episodes 1 --keyboard gui --gui --seed 3")
            term = subprocess.Popen(["xterm", "-geometry", "128x46+1030+0", "-fa", "Monospace", "-fs", "9",
                                     "-bg", "black", "-fg", "grey90", "-T", "operator panel", "-e", "bash", "-c", record],
                                    env=env)
            window = wait_for_window("Bullet", env)
            subprocess.run(["xdotool", "windowmove", window, "0", "0"], env=env, check=True)
            time.sleep(3.0)  # the panel says it is ready once the window draws
            for key in ("u", "u", "u", "i", "i", "u", "i"):
                subprocess.run(["xdotool", "windowfocus", "--sync", window, "key", key], env=env, check=True)
                time.sleep(0.5)
            time.sleep(1.0)
            args.out.parent.mkdir(parents=True, exist_ok=True)
            subprocess.run(["import", "-window", "root", str(args.out)], env=env, check=True)
            subprocess.run(["xdotool", "windowfocus", "--sync", window, "key", "Escape"], env=env, check=False)
            time.sleep(1.0)
    finally:
        if term is not None and term.poll() is None:
            term.kill()
        xvfb.terminate()
    print("wrote", args.out)


if __name__ == "__main__":
    main()
