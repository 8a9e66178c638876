"""Crash safety of `record`: SIGKILL a recording at random moments, again and again, and check the dataset.

    python benchmarks/kill_stress.py [--trials 25] [--camera] [--task reach-valve]

Each trial starts `python cli.py record --source expert` (with `--resume` after the first), waits
until it has saved at least one new episode, kills it with SIGKILL after a further random delay
(0–1 s, so the kill lands anywhere: stepping, LeRobot's save_episode/finalize, or publishing),
and then checks that LeRobot opens the dataset and that it is consistent: frames loaded = frames
in meta/info.json = rows read, episode-metadata rows = episodes = bc2rl's episode log. The next
trial's `--resume` must then repair whatever the kill cut off. Writes a table into docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from report import machine, write_section

from bc2rl.datasets.lerobot_io import load_arrays, open_dataset, read_sidecar

REPO = Path(__file__).resolve().parent.parent


def committed_episodes(root: Path) -> int:
    try:
        side = read_sidecar(root)
    except Exception:  # noqa: BLE001  (a check mid-write may read nothing yet)
        return 0
    return len(side["episodes"]) if side else 0


def check(root: Path) -> tuple[bool, int, str]:
    """(consistent, episodes, what is wrong) for the dataset at ``root``."""
    try:
        ds = open_dataset(root)
        episodes = len(read_sidecar(root)["episodes"])
        rows = len(load_arrays(ds)["action"])
    except Exception as e:  # noqa: BLE001  (any failure to read is the finding)
        return False, 0, f"{type(e).__name__}: {e}"
    problems = []
    if not ds.num_frames == ds.meta.total_frames == rows:
        problems.append(f"frames {ds.num_frames} / info {ds.meta.total_frames} / rows {rows}")
    if not len(ds.meta.episodes) == ds.num_episodes == episodes:
        problems.append(f"episode rows {len(ds.meta.episodes)} / info {ds.num_episodes} / log {episodes}")
    return not problems, ds.num_episodes, "; ".join(problems)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=25)
    ap.add_argument("--camera", action="store_true")
    ap.add_argument("--task", default="reach-valve")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    tmp = Path(tempfile.mkdtemp(prefix="kill_stress_"))
    root = tmp / "ds"
    failures = []
    try:
        for t in range(args.trials):
            cmd = [sys.executable, str(REPO / "cli.py"), "record", "--task", args.task, "--dataset", str(root),
                   "--episodes", "100000", "--source", "expert", "--no-display"]
            cmd += ["--resume"] if root.exists() else []
            cmd += ["--camera"] if args.camera else []
            before = committed_episodes(root) if root.exists() else 0
            proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + 180
            while time.monotonic() < deadline and proc.poll() is None:
                if root.exists() and committed_episodes(root) > before:
                    break
                time.sleep(0.05)
            if proc.poll() is not None:
                raise SystemExit(f"trial {t}: record exited by itself: {proc.stderr.read().strip()}")
            time.sleep(rng.uniform(0.0, 1.0))
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()
            ok, episodes, why = check(root)
            print(f"trial {t}: {episodes} episodes, {'consistent' if ok else 'BROKEN: ' + why}", flush=True)
            if not ok:
                failures.append((t, why))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    kind = "128×128 camera" if args.camera else "state only"
    camera = " --camera" if args.camera else ""
    lines = [f"## Crash safety, {kind} (`benchmarks/kill_stress.py`)", "",
             f"Command: `python benchmarks/kill_stress.py --trials {args.trials}{camera} --task {args.task} --seed "
             f"{args.seed}`. Machine: {machine()}.",
             "Each trial SIGKILLs a `record --source expert` (resuming the previous trial's dataset) 0–1 s after it saved",
             "a new episode, then opens the dataset with LeRobot and checks frames, episodes and bc2rl's episode log.", "",
             "| trials | episodes at the end | consistent after every kill |", "|---:|---:|---|",
             f"| {args.trials} | {episodes} | {'yes' if not failures else f'no: {len(failures)} trials broken'} |"]
    print("wrote", write_section(f"kill_stress{'_camera' if args.camera else ''}", "\n".join(lines)))
    if failures:
        raise SystemExit(f"{len(failures)} of {args.trials} kills left a broken dataset")


if __name__ == "__main__":
    main()
