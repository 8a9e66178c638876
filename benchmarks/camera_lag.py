"""How late the camera sensor reads the valve on the emulated arm: the time from the valve's turn to the
camera sensor's reading of it, through everything a session has between them.

    python benchmarks/camera_lag.py --turns 40

The emulator (``robot emulate`` with a camera setup: ``zmq://``) renders the setup's markers and serves the
frames as LeRobot's ``ZMQCamera`` reads them; the camera sensor (:class:`bc2rl.hardware.valve_sensor.CameraSensor`)
reads them in its own thread, as on the arm. Each turn sets the emulated valve ``--step`` degrees on (as a
hand does, at once), then polls the sensor every millisecond until its reading is within 1° of the new angle:
the lag is that time (a frame period, the render, JPEG, the transport and the reading). Between turns the
valve rests ``--rest`` s, and the still valve's reading error is kept too. Rendered images on this machine,
not a real webcam's, whose own exposure and USB latency come on top. Writes its table into docs/BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import math
import socket
import tempfile
import time
from pathlib import Path

import numpy as np
from report import machine, rerun_command, write_section

#: The reading counts as arrived within this of the valve's new angle (degrees).
ARRIVED_DEG = 1.0


def _setup(root: Path, port: int):
    import yaml

    from bc2rl.envs.markers import CameraModel
    from bc2rl.hardware.setup import load_setup

    k = CameraModel.from_fov(640, 480)
    (root / "omx.yaml").write_text(yaml.safe_dump({
        "arm": {"port": str(root / "omx"), "calibration_dir": str(root / "cal")},
        "valve": {"sensor": {"type": "camera", "camera": f"zmq://127.0.0.1:{port}", "intrinsics": [k.fx, k.fy, k.cx, k.cy],
                             "timeout": 2.0}}}))
    return load_setup(root / "omx.yaml")


def measure(turns: int, step: float, rest: float, root: Path) -> dict:
    from bc2rl.hardware.emulated_arm import EmulatedSetup
    from bc2rl.hardware.valve_sensor import CameraSensor

    with socket.socket() as free:
        free.bind(("127.0.0.1", 0))
        port = free.getsockname()[1]
    setup = _setup(root, port)
    lags, still, missed = [], [], 0
    with EmulatedSetup(setup, task="turn-valve", link=str(root / "omx")) as emu:
        sensor = CameraSensor(setup.valve.sensor)
        try:
            angle = 0.0
            sensor.angle()  # the first frame in
            for k in range(turns):
                time.sleep(rest)
                still.append(abs(math.degrees(sensor.angle()) - angle))
                angle += step if (k // 4) % 2 == 0 else -step  # four turns one way, four back: within the handle's range
                emu.arm.set_valve_angle(math.radians(angle))
                t0 = time.perf_counter()
                while abs(math.degrees(sensor.angle()) - angle) > ARRIVED_DEG:
                    if time.perf_counter() - t0 > 2.0:
                        missed += 1
                        break
                    time.sleep(0.001)
                else:
                    lags.append(time.perf_counter() - t0)
            frames = emu.camera.frames
        finally:
            sensor.close()
    return {"lags": lags, "still": still, "missed": missed, "frames": frames, "period": emu.camera.period}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--turns", type=int, default=40)
    ap.add_argument("--step", type=float, default=10.0, help="Degrees per turn.")
    ap.add_argument("--rest", type=float, default=0.5, help="Seconds the valve rests before each turn.")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        r = measure(args.turns, args.step, args.rest, Path(tmp))
    lag = 1000 * np.array(r["lags"]) if r["lags"] else np.array([np.nan])
    body = (f"Command: `{rerun_command('camera_lag.py', args)}`. Machine: {machine()}.\n\n"
            f"The emulated arm's valve camera (rendered markers served at {1 / r['period']:.0f} frames/s as LeRobot's "
            f"ZMQ camera reads them, 640×480) read by the camera sensor in its own thread; {args.turns} turns of "
            f"{args.step:g}° at once, the lag from each turn to a reading within {ARRIVED_DEG:g}° of it. Rendered "
            "images on this machine: a real webcam's exposure and USB latency come on top.\n\n"
            "| turns | read within 2 s | lag, mean (ms) | lag, p95 (ms) | lag, max (ms) | a frame period (ms) | "
            "still valve's error, mean / max (°) |\n|---:|---:|---:|---:|---:|---:|---|\n"
            f"| {args.turns} | {len(r['lags'])} | {np.mean(lag):.0f} | {np.percentile(lag, 95):.0f} | {np.max(lag):.0f} "
            f"| {1000 * r['period']:.0f} | {np.mean(r['still']):.2f} / {np.max(r['still']):.2f} |")
    print(body)
    if not args.no_write:
        write_section("camera_lag", body)


if __name__ == "__main__":
    main()
