"""The valve read by a camera: the marker reader (:mod:`bc2rl.envs.markers`) on rendered images.

    python benchmarks/camera_markers.py [--angles 40]

The simulated world renders the layout's markers (textured quads, PyBullet's TinyRenderer, evenly lit),
the valve's handle turned to ``--angles`` angles drawn over its range (±100°), seen by an ideal pinhole
camera from the recommended direction (25° off the axle's line, 8° above it) at several distances,
image sizes and marker sizes. Each frame is then made like a webcam's: a Gaussian blur (σ 0.8 px),
noise (σ 3 grey levels) and JPEG compression (quality 80). Reported per cell: the share of frames
read as valid, the angle's error against the true angle (mean, 95th percentile, over the valid
frames), its jitter (the standard deviation over 10 frames of a still valve, fresh noise each), the
located axle's error (mm, mean and 95th percentile, from the base marker), and the reader's
milliseconds per frame on one core (its thread's CPU time, OpenCV on one thread; the rendering is not
counted). These are
figures on rendered images: a real webcam's lens, focus and light are worse (docs/REAL.md,
"A camera for the valve"). Writes its table into docs/BENCHMARKS.md.
Targets (the recommended layout: 3 cm markers, 640×480, 0.28 m): angle error ≤ 1° p95, axle ≤ 5 mm,
≥ 30 frames per second of reading on one core.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
from report import machine, rerun_command, write_section

RESOLUTIONS = ((320, 240), (640, 480), (1280, 720))
DISTANCES = (0.2, 0.28, 0.4, 0.6)
SIZES = (0.02, 0.03, 0.04)
JITTER_FRAMES = 10


def measure(size: float, angles: np.ndarray, seed: int) -> list[dict]:
    """Every (resolution, distance) cell for markers of ``size`` m."""
    import cv2

    from bc2rl.envs.markers import CameraModel, MarkerLayout, MarkerReader, view_of_valve, webcam_frame
    from bc2rl.envs.robot import axle_half_length, valve_shape
    from bc2rl.envs.tasks import VALVE_CENTRE
    from bc2rl.envs.valve_env import SUBSTEPS, TIME_STEP
    from bc2rl.envs.world import PyBulletWorld

    cv2.setNumThreads(1)
    layout = MarkerLayout(size=size, reference_offset=(0.0, -1.5 * size))
    world = PyBulletWorld(valve_shape(), grasps=False, locked=False, time_step=TIME_STEP, substeps=SUBSTEPS,
                          markers=layout)
    x, z = VALVE_CENTRE
    world.valve.reset((x, z), 0.0, 0.0, 0.0, locked=True)
    world.robot.reset(np.array([0.0, -1.2, 0.3, 0.9]), 0.0)  # the arm drawn back, clear of the view
    rng = np.random.default_rng(seed)
    rows = []
    for w, h in RESOLUTIONS:
        camera = CameraModel.from_fov(w, h, 50.0)
        reader = MarkerReader(layout, camera)
        for d in DISTANCES:
            eye, target = view_of_valve((x, z), -axle_half_length(), layout, distance=d)
            errors, axle_errors, valid, seconds, jitter = [], [], 0, 0.0, []
            for a in angles:
                world.set_valve_angle(float(a))
                clean = world.marker_camera_image(camera, eye, target)
                frames = [webcam_frame(clean, rng) for _ in range(JITTER_FRAMES if a == angles[0] else 1)]
                reads = []
                for frame in frames:
                    t = time.thread_time()  # this thread's CPU time: one core's cost, whatever else runs
                    r = reader.read(frame)
                    seconds += time.thread_time() - t
                    reads.append(r)
                r = reads[0]
                if r.valid:
                    valid += 1
                    errors.append(abs(math.degrees(r.angle - a)))
                    if r.axle is not None:
                        axle_errors.append(1000 * math.hypot(r.axle[0] - x, r.axle[1] - z))
                jitter = [math.degrees(q.angle) for q in reads if q.valid] if a == angles[0] else jitter
            n_reads = len(angles) + JITTER_FRAMES - 1
            rows.append({"size": size, "resolution": f"{w}×{h}", "distance": d, "valid": valid / len(angles),
                         "error": errors, "axle": axle_errors, "jitter": float(np.std(jitter)) if len(jitter) > 1 else None,
                         "ms": 1000 * seconds / n_reads})
    world.close()
    return rows


def _stat(values: list[float], digits: int = 2) -> str:
    if not values:
        return "–"
    return f"{np.mean(values):.{digits}f} / {np.percentile(values, 95):.{digits}f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--angles", type=int, default=40, help="Valve angles per cell, drawn over ±100°.")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    from bc2rl.envs.markers import WEBCAM_BLUR, WEBCAM_JPEG, WEBCAM_NOISE

    angles = np.radians(np.random.default_rng(args.seed).uniform(-100, 100, args.angles))
    rows = [row for size in SIZES for row in measure(size, angles, args.seed)]
    lines = ["| marker | image | distance, m | valid | angle error, ° (mean / p95) | jitter, ° (sd) | "
             "axle error, mm (mean / p95) | ms per frame |", "|---|---|---:|---:|---|---:|---|---:|"]
    for r in rows:
        jitter = "–" if r["jitter"] is None else f"{r['jitter']:.2f}"
        lines.append(f"| {r['size'] * 100:.0f} cm | {r['resolution']} | {r['distance']:.2f} | {100 * r['valid']:.0f} % | "
                     f"{_stat(r['error'])} | {jitter} | {_stat(r['axle'], 1)} | {r['ms']:.1f} |")
    body = (f"Command: `{rerun_command('camera_markers.py', args)}`. Machine: {machine()}; the reader on one "
            f"core (OpenCV {__import__('cv2').__version__}). {args.angles} valve angles per cell over ±100°, each "
            f"frame blurred (σ {WEBCAM_BLUR} px), noised (σ {WEBCAM_NOISE:g}) and JPEG-compressed (quality {WEBCAM_JPEG}); jitter "
            f"over {JITTER_FRAMES} frames of a still valve. Rendered images, not a real webcam's.\n\n" + "\n".join(lines))
    print(body)
    write_section("camera_markers", body)


if __name__ == "__main__":
    main()
