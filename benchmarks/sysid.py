"""System identification on the emulated arm: does `sysid` recover an arm it was not told?

    python benchmarks/sysid.py --reality-seeds 5 --episodes 8 --budget 600

For each omx arm (drawn with reality seeds 0..N-1), ``robot identify`` records ``--episodes`` excitation
episodes, and ``record --source expert`` as many demonstrations, on the emulated arm through the whole
bus in real time; ``sysid`` then fits each set from the nominal omx arm. The table gives the replay
deviation in the ideal simulator, in the nominal arm and in the fitted one, and each fitted parameter's
error against the emulator's truth. Resumable: datasets and fits are kept under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from report import REPO, machine, rerun_command, write_section

DOC = REPO / "docs" / "results" / "sysid.md"
#: How close (relative) a fitted parameter must come to the truth, and how much the deviation must fall.
TARGET_ERROR, TARGET_REDUCTION = 0.20, 5.0


def record_on_emulator(task: str, reality: dict, dataset: Path, episodes: int, source: str) -> None:
    """``robot identify`` (source "excitation") or ``record --source expert`` on an emulated arm."""
    from reality_gap import PLAIN, emulated_setup

    from bc2rl.hardware.emulated_arm import EmulatedSetup

    if (dataset / "meta" / "info.json").exists():
        return
    with tempfile.TemporaryDirectory() as tmp:
        setup = emulated_setup(task, Path(tmp))
        setup_file = setup.path
        keys = Path(tmp) / "keys.txt"
        keys.write_text(" ".join(["enter"] * episodes))
        with EmulatedSetup(setup, task=task, link=setup.arm.port, reality=reality) as emu:
            emu.calibrate(setup)
            if source == "excitation":
                cmd = ["robot", "identify", str(setup_file), "--task", task, "--out", str(dataset)]
            else:
                # as the expert's episodes here were first recorded: the simulator's settle rule, not the arm's default
                cmd = ["record", "--task", task, "--dataset", str(dataset), "--source", "expert", "--robot",
                       str(setup_file), "--variant", "random", "--env-kwargs", json.dumps(PLAIN)]
            subprocess.run([sys.executable, str(REPO / "cli.py"), *cmd, "--episodes", str(episodes), "--keys-file",
                            str(keys), "--no-display"], check=True, cwd=REPO)


def fit(dataset: Path, truth_file: Path, out: Path, budget: int) -> dict:
    from bc2rl.experiments.sysid import report_path

    report = report_path(out)
    if not report.exists():
        subprocess.run([sys.executable, str(REPO / "cli.py"), "sysid", str(dataset), "--out", str(out), "--budget",
                        str(budget), "--truth", str(truth_file)], check=True, cwd=REPO)
    return json.loads(report.read_text())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--task", default="reach-valve")
    ap.add_argument("--reality-seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=8, help="Episodes per dataset (the issue's limit: 10).")
    ap.add_argument("--budget", type=int, default=600, help="sysid's replays.")
    ap.add_argument("--out", default="runs/sysid")
    args = ap.parse_args()
    from bc2rl.envs.actuator import reality_options

    out = Path(args.out)
    rows, errors = [], {}
    for seed in range(args.reality_seeds):
        truth = reality_options("omx", seed)
        folder = out / f"omx_{seed}"
        folder.mkdir(parents=True, exist_ok=True)
        truth_file = folder / "truth.json"
        truth_file.write_text(json.dumps(truth, indent=1))
        for source in ("excitation", "expert"):
            dataset = folder / source
            record_on_emulator(args.task, truth, dataset, args.episodes, source)
            r = fit(dataset, truth_file, folder / f"fit_{source}.json", args.budget)
            ideal, base, after = (r["before"]["ideal"]["joint_deviation"], r["before"]["base"]["joint_deviation"],
                                  r["after"]["joint_deviation"])
            params = "; ".join(f"{p['parameter']} {100 * p['error']:.0f} %" for p in r["parameters"])
            within = sum(p["error"] <= TARGET_ERROR for p in r["parameters"])
            for p in r["parameters"]:
                errors.setdefault((source, p["parameter"]), []).append(p["error"])
            rows.append(f"| {seed} | {'robot identify' if source == 'excitation' else 'expert demonstrations'} | "
                        f"{r['episodes']} ({r['frames']}) | {ideal:.4f} | {base:.4f} | {after:.4f} | "
                        f"{ideal / after:.1f}× | {params} | {within} of {len(r['parameters'])} | {r['seconds']:.0f} s |")
    summary = []
    for (source, name), errs in sorted(errors.items()):
        errs = sorted(errs)
        summary.append(f"{'robot identify' if source == 'excitation' else 'demonstrations'} {name}: median "
                       f"{100 * errs[len(errs) // 2]:.0f} %, worst {100 * errs[-1]:.0f} %")
    body = "\n".join([
        "## System identification on the emulated arm (`benchmarks/sysid.py`)", "",
        f"Command: `{rerun_command('sysid.py', args)}`. Machine: {machine()}.", "",
        f"Each omx arm drawn by its reality seed; {args.episodes} episodes recorded on it through the emulated bus "
        f"({args.task}); `sysid` fitted from the nominal omx arm with {args.budget} replays. Deviation: the mean per-step "
        "joint deviation (rad) of the recorded episodes replayed with their actions from their starts. Targets: each "
        f"identifiable parameter within {TARGET_ERROR:.0%} of the truth, the deviation {TARGET_REDUCTION:g}× below the "
        "ideal simulator's, ≤ 5 minutes. These are the emulator's figures, not a real arm's.", "",
        "| arm (seed) | data | episodes (frames) | deviation, ideal sim | nominal omx | fitted | ideal ÷ fitted | "
        "error per parameter | within 20 % | time |",
        "|---|---|---:|---:|---:|---:|---:|---|---|---:|", *rows, "", "Per parameter over the arms: " + "; ".join(summary) + "."])
    write_section("sysid", body, DOC)
    print(body)


if __name__ == "__main__":
    main()
