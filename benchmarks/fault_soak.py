"""Faults soaked: recording on the emulated arm for a set time under a random fault schedule, a new
session whenever one ends, then every saved episode checked.

    python benchmarks/fault_soak.py --minutes 30 --seed 0

The emulated OpenManipulator-X (reach-valve physics, the nominal omx servo model) serves its bus on a
pseudo-terminal while :class:`bc2rl.hardware.faults.FaultInjector` draws faults of every kind
(corrupt, truncated, stray and late answers, a silent servo, an overload, a brown-out, the port
vanishing) about every ``--every`` seconds. Each session is what ``record --robot SETUP --source expert
--resume`` runs (the real arm's env, the scripted expert, the dataset writer resuming the dataset), with
the emulator's hands as the operator (setting the valve, confirming). A session ends when its episodes
are saved or a fault stops it: a documented stop (one line: RobotFault, SensorFault) or anything else,
counted as a traceback; a vanished port comes back under the same name (the emulator restarts) and
the next session connects as a user's would. Afterwards the dataset is opened with LeRobot and read frame
for frame, and its episodes are compared with the log of those the sessions saved. Writes its table
into docs/BENCHMARKS.md.
Targets: ≥ 100 faults in 30 minutes, 0 tracebacks, 0 saved episodes lost or unreadable, every
recoverable fault recovered.
"""

from __future__ import annotations

import argparse
import builtins
import tempfile
import time
import traceback
from collections import Counter
from dataclasses import replace
from pathlib import Path

from report import machine, rerun_command, write_section

TASK = "reach-valve"
#: Episodes a session asks for (it ends sooner where a fault stops it).
SESSION_EPISODES = 3
#: The operator's pause between a session's end and the next (s).
OPERATOR_PAUSE = 1.0


def power_cycle(emu) -> None:
    """The operator switches the arm's 12 V off and on, as a hardware error's line asks: every servo reboots
    (its error cleared, torque off, RAM at its power-on values)."""
    with emu.bus.lock:
        for servo in emu.bus.servos.values():
            servo.reboot()
            emu.bus.torque_lost(servo)


#: The serial valve sensor of ``--sensor serial``: a potentiometer read through an ADC, two calibration points.
SERIAL_SENSOR = {"type": "serial", "calibration": [[100.0, 0.0], [700.0, 60.0]], "timeout": 0.5, "baudrate": 115200}
#: The stops' lines, by the faults that end a session that way (the first whose words a line holds).
STOPPED_BY = (("reports overload", ("overload",)), ("torque off", ("brownout",)), ("is gone", ("vanish",)),
              ("valve sensor", ("sensor_stop", "sensor_garbage", "sensor_jump")),
              ("answer", ("corrupt", "truncate", "stray", "late", "silent")))


def stopped_by(line: str) -> tuple[str, ...]:
    """The fault kinds a documented stop's line is the end of (none for another line)."""
    return next((kinds for words, kinds in STOPPED_BY if words in line), ())


def _setup(root: Path, sensor: str = "none"):
    import yaml

    from bc2rl.hardware.setup import load_setup

    data = {"arm": {"port": str(root / "omx"), "calibration_dir": str(root / "cal"), "latency_timer_ms": 50}}
    if sensor == "serial":
        data["valve"] = {"sensor": {**SERIAL_SENSOR, "port": str(root / "valve")}}
    (root / "omx.yaml").write_text(yaml.safe_dump(data))
    return load_setup(root / "omx.yaml")


def _emulator(setup, root: Path):
    from bc2rl.envs.actuator import reality_options
    from bc2rl.hardware.emulated_arm import EmulatedSetup

    emu = EmulatedSetup(setup, task=TASK, link=str(root / "omx"), reality=reality_options("omx"),
                        valve_link=str(root / "valve") if setup.valve.sensor.type == "serial" else None)
    emu.start()
    return emu


def session(setup, emu, dataset: Path, seed: int, episodes: int = SESSION_EPISODES) -> dict:
    """One recording session; its outcome: saved episodes, and how it ended."""
    from bc2rl.datasets.lerobot_io import DatasetWriter
    from bc2rl.hardware import make_real_env
    from bc2rl.hardware.emulated_arm import EmulatorHands
    from bc2rl.hardware.openmanipulator_x import RobotFault
    from bc2rl.hardware.valve_sensor import SensorFault
    from bc2rl.hardware.world import EmergencyStop
    from bc2rl.teleop.recorder import ExpertCommands, RecordingStats, record

    stats, env, out = RecordingStats(), None, {"saved": 0, "end": "completed", "line": "", "hold_gap": 0.0}
    answer, builtins.input = builtins.input, lambda *a: "y"  # the operator confirms a calibration
    try:
        env = make_real_env(TASK, setup, EmulatorHands(emu), calibrate=True)
        kwargs = {k: v for k, v in (env.unwrapped.spec.kwargs if env.unwrapped.spec else {}).items() if k != "world"}
        writer = DatasetWriter(dataset, TASK, env, kwargs, resume=(dataset / "meta" / "info.json").exists(),
                               source={"source": "expert", "noise": 0.0, "style": "precise", "seed": seed})
        record(env, ExpertCommands(env, seed=seed), writer, episodes, seed=seed, stats=stats)
    except (RobotFault, SensorFault, EmergencyStop) as e:
        out.update(end="fault", line=str(e))
    except Exception:  # not a documented stop: what a user would see as a traceback
        out.update(end="traceback", line=traceback.format_exc())
    finally:
        builtins.input = answer
        if env is not None:
            t0 = time.monotonic()
            try:
                env.close()
            except Exception:
                out.update(end="traceback", line="in the clean-up: " + traceback.format_exc())
            out["hold_gap"] = time.monotonic() - t0
    out["saved"] = len(stats.saved)
    out["lines"] = out["line"].count("\n") + 1 if out["line"] and out["end"] != "traceback" else 0
    return out


def soak(minutes: float, seed: int, every: float, root: Path, episodes: int = SESSION_EPISODES,
         sensor: str = "none") -> dict:
    from bc2rl.datasets.lerobot_io import load_arrays, open_dataset
    from bc2rl.hardware.faults import FAULT_KINDS, SENSOR_FAULTS, FaultInjector, random_schedule

    setup = _setup(root, sensor)
    dataset = root / "soak"
    kinds = (*FAULT_KINDS, *SENSOR_FAULTS) if sensor == "serial" else FAULT_KINDS
    schedule = random_schedule(seed, 60 * minutes, kinds=kinds, every=every)
    planned = Counter(f.kind for f in schedule)
    emu = _emulator(setup, root)
    emu.calibrate(setup)
    vanished = []
    injector = FaultInjector(emu.bus, schedule, seed=seed, on_vanish=lambda: vanished.append(time.monotonic()),
                             sensor=emu.sensor).start()
    injected = Counter()
    sessions, end = [], time.monotonic() + 60 * minutes
    k = 0
    while time.monotonic() < end:
        before = Counter(injector.injected)
        sessions.append(session(setup, emu, dataset, seed + 1000 * k, episodes))
        sessions[-1]["hit"] = sorted(kind for kind, n in (Counter(injector.injected) - before).items() if n)
        k += 1
        if vanished:  # the adapter plugged back in: the port comes back under its name, the schedule goes on
            injected.update(injector.injected)
            elapsed = injector._now()
            injector.stop()
            emu.close()
            emu = _emulator(setup, root)
            schedule = [replace(f, at=round(f.at - elapsed, 3)) for f in schedule if f.at > elapsed and f.kind != "vanish"]
            injector = FaultInjector(emu.bus, schedule, seed=seed + k, sensor=emu.sensor).start()
            vanished.clear()
        elif sessions[-1]["end"] == "fault" and "power-cycle" in sessions[-1]["line"].lower():
            power_cycle(emu)  # as the line asks; after a brown-out the next session sets the servos up again itself
        time.sleep(OPERATOR_PAUSE)
    injected.update(injector.injected)
    injector.stop()
    emu.close()
    saved = sum(s["saved"] for s in sessions)
    readable, frames, problem = 0, 0, ""
    if saved == 0 and not (dataset / "meta" / "info.json").exists():
        return {"schedule": planned, "injected": injected, "sessions": sessions, "saved": 0, "readable": 0,
                "frames": 0, "problem": ""}
    try:
        ds = open_dataset(dataset)
        arrays = load_arrays(ds)
        readable, frames = ds.num_episodes, len(arrays["action"])
        for i in range(len(ds)):
            ds[i]  # every frame through LeRobot's own reader
    except Exception as e:  # noqa: BLE001  (reported, not raised: the table says what broke)
        problem = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    return {"schedule": planned, "injected": injected, "sessions": sessions,
            "saved": saved, "readable": readable, "frames": frames, "problem": problem}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=30.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--every", type=float, default=10.0, help="Seconds between faults, on average.")
    ap.add_argument("--sensor", default="none", choices=("none", "serial"),
                    help="serial: the setup has a serial valve sensor, and its faults join the schedule")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = soak(args.minutes, args.seed, args.every, Path(tmp), sensor=args.sensor)
    ends = Counter(s["end"] for s in r["sessions"])
    lines = ["| fault | injected | sessions it hit | sessions ended by its kind of stop | sessions that rode it out |",
             "|---|---:|---:|---:|---:|"]
    for kind, n in sorted(r["injected"].items()):
        if not n:
            continue
        hit = [s for s in r["sessions"] if kind in s.get("hit", ())]
        ended = [s for s in hit if s["end"] == "fault" and kind in stopped_by(s["line"])]
        lines.append(f"| {kind} | {n} | {len(hit)} | {len(ended)} | {len(hit) - len(ended)} |")
    lines += ["", "| sessions | ended by a documented stop | tracebacks | episodes saved | readable in the dataset "
              "| frames read | longest clean-up (s) |", "|---:|---:|---:|---:|---:|---:|---:|",
              f"| {len(r['sessions'])} | {ends['fault']} | {ends['traceback']} | {r['saved']} | {r['readable']} "
              f"| {r['frames']} | {max(s['hold_gap'] for s in r['sessions']):.2f} |"]
    stops = Counter(s["line"].split(":")[0][:80] for s in r["sessions"] if s["end"] == "fault")
    lines += ["", "The documented stops, by their first words: "
              + "; ".join(f"{n}× “{what}”" for what, n in stops.most_common()) if stops else ""]
    tracebacks = [s["line"] for s in r["sessions"] if s["end"] == "traceback"]
    if tracebacks:
        lines += ["", "Tracebacks (first lines): " + "; ".join(t.strip().splitlines()[-1][:120] for t in tracebacks)]
    if r["problem"]:
        lines += ["", f"The dataset could not be read: {r['problem']}"]
    body = (f"Command: `{rerun_command('fault_soak.py', args)}`. Machine: {machine()}. The emulated omx arm, "
            f"reach-valve{', a serial valve sensor' if args.sensor == 'serial' else ''}, sessions of {SESSION_EPISODES} "
            "expert episodes each resuming one dataset. A session a fault hit ended by its kind of stop where its "
            "one line is the one that kind ends in (the answers' faults and a silent servo share theirs: "
            "\"stopped answering\"); a session that went on past it, or ended by another fault, rode it out.\n\n"
            + "\n".join(lines))
    print(body)
    write_section("fault_soak" if args.sensor == "none" else f"fault_soak {args.sensor}", body)


if __name__ == "__main__":
    main()
