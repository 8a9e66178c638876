"""``robot markers``, ``robot calibrate-camera``, ``robot locate``: a camera that reads the valve's markers."""

from __future__ import annotations

import math
import time
from pathlib import Path

import typer

from bc2rl.cli.common import UserError, console
from bc2rl.cli.robot import load, robot_app

#: How long calibrate-camera and locate wait for what they need before giving up (s).
CAMERA_PATIENCE = 120.0


@robot_app.command("markers")
def markers(out: Path = typer.Option(..., help="The page to write (.png)."),
            setup: str | None = typer.Option(None, help="Setup file whose camera markers to print (default: the "
                                                        "default layout)."),
            board: bool = typer.Option(False, "--board", help="Print the camera calibration board instead "
                                                              "(`robot calibrate-camera`)."),
            dpi: int = typer.Option(300, min=72, max=1200, help="The printer's resolution."),
            overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing page.")) -> None:
    """Write a printable A4 page of the valve's markers (or the calibration board) at their true size."""
    import cv2

    from bc2rl.envs.markers import MarkerLayout, board_sheet, marker_sheet

    if out.suffix.lower() != ".png":
        raise UserError(f"{out}: name the page .png")
    if out.exists() and not overwrite:
        raise UserError(f"{out} already exists: give another name, or --overwrite")
    layout = load(setup).valve.sensor.layout if setup else MarkerLayout()
    page = board_sheet(dpi) if board else marker_sheet(layout, dpi)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), page):
        raise UserError(f"{out}: could not be written: check the folder")
    what = "the calibration board" if board else f"markers {layout.handle_id}, {layout.reference_id}, {layout.base_id}"
    console.print(f"wrote {out} ({what}, A4 at {dpi} dpi): print it at 100 % and check the 100 mm bar")


def _camera_setup(setup: str):
    s = load(setup)
    if s.valve.sensor.type != "camera" or s.path is None:
        raise UserError(f"{setup}: its valve.sensor is not a camera: set `type: camera` in a setup file "
                        "(docs/REAL.md, \"A camera for the valve\")")
    return s


def _frames(camera, keep, patience: float = CAMERA_PATIENCE):
    """Read frames until ``keep(frame)`` says enough (True) or ``patience`` s pass (then False)."""
    end = time.monotonic() + patience
    while time.monotonic() < end:
        try:
            frame = camera.async_read(timeout_ms=1000)
        except TimeoutError:
            continue
        except RuntimeError:  # a video file at its end, or the camera gone
            return False
        if keep(frame):
            return True
    return False


@robot_app.command("calibrate-camera")
def calibrate_camera_cmd(setup: str = typer.Argument(..., help="Setup file with a camera sensor."),
                         frames: int = typer.Option(20, min=6, help="Frames of the board to fit on."),
                         every: float = typer.Option(0.5, min=0.0, help="Seconds at least between two frames kept "
                                                                        "(move the board meanwhile).")) -> None:
    """Fit the camera's intrinsics and distortion to frames of the ChArUco board (`robot markers --board`)
    and write them into the setup file (the old one kept as .bak)."""
    import cv2

    from bc2rl.envs.markers import MarkerError, calibrate_camera, charuco_board
    from bc2rl.hardware.setup import SetupError, update_setup_file
    from bc2rl.hardware.valve_sensor import SensorFault, open_camera

    s = _camera_setup(setup)
    try:
        camera = open_camera(s.valve.sensor)
    except SensorFault as e:
        raise UserError(str(e)) from None
    detector, kept, last = cv2.aruco.CharucoDetector(charuco_board()), [], [-math.inf]
    console.print(f"hold the board flat and whole in view; tilt and move it between frames ({frames} to take)")

    def keep(frame) -> bool:
        if time.monotonic() - last[0] >= every:
            _, ids, _, _ = detector.detectBoard(cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))
            if ids is not None and len(ids) >= 10:
                kept.append(frame)
                last[0] = time.monotonic()
                console.print(f"  frame {len(kept)}/{frames}: {len(ids)} corners")
        return len(kept) >= frames

    try:
        _frames(camera, keep)
    finally:
        camera.disconnect()
    try:
        model, rms, used = calibrate_camera(kept, min_frames=min(frames, 6))
        update_setup_file(s.path, ("valve", "sensor"), {
            "intrinsics": [round(v, 2) for v in (model.fx, model.fy, model.cx, model.cy)],
            "distortion": [round(v, 6) for v in model.distortion]})
    except (MarkerError, SetupError) as e:
        raise UserError(str(e)) from None
    console.print(f"reprojection error {rms:.2f} px over {used} frames (below 1 px is good); wrote the intrinsics "
                  f"fx {model.fx:.1f}, fy {model.fy:.1f}, cx {model.cx:.1f}, cy {model.cy:.1f} px and the distortion "
                  f"into {s.path} (the old file: {s.path}.bak)")


@robot_app.command("locate")
def locate(setup: str = typer.Argument(..., help="Setup file with a camera sensor."),
           frames: int = typer.Option(30, min=3, help="Valid frames to average."),
           write: bool = typer.Option(False, "--write", help="Write the located axle into the setup file "
                                                              "(valve.axle; the old file kept as .bak)."),
           upright: bool = typer.Option(False, "--upright", help="The handle is upright now: with --write, also "
                                        "write valve.sensor.markers.handle_zero so that this pose reads 0° (a "
                                        "handle marker glued turned).")) -> None:
    """Measure the valve's axle in the robot base's frame (and the handle's angle) from the base and valve
    markers, in place of a tape measure."""
    import numpy as np

    from bc2rl.envs.markers import MarkerReader
    from bc2rl.hardware.setup import SetupError, update_setup_file
    from bc2rl.hardware.valve_sensor import SensorFault, open_camera

    s = _camera_setup(setup)
    try:
        reader = MarkerReader(s.valve.sensor.layout, s.valve.sensor.camera_model())
        camera = open_camera(s.valve.sensor)
    except (SetupError, SensorFault) as e:
        raise UserError(str(e)) from None
    axles, angles, problems = [], [], {}

    def keep(frame) -> bool:
        r = reader.read(frame)
        if r.valid and r.axle is not None:
            axles.append(r.axle)
            angles.append(r.angle)
        else:
            problem = r.problem or "the base marker not seen"
            problems[problem] = problems.get(problem, 0) + 1
        return len(axles) >= frames

    try:
        enough = _frames(camera, keep)
    finally:
        camera.disconnect()
    if not enough:
        worst = max(problems, key=problems.get) if problems else "no frames"
        raise UserError(f"located the axle in {len(axles)} of {frames} frames ({worst}): put the base and valve "
                        "markers in view")
    x, z = np.median(np.array(axles), axis=0)
    spread = 1000 * np.max(np.abs(np.array(axles) - (x, z)))
    console.print(f"axle at X {x:.4f}, Z {z:.4f} m from the robot base (frames within {spread:.1f} mm of it); handle at "
                  f"{math.degrees(float(np.median(angles))):+.1f}° (0 upright, + away from the arm)")
    # the reading is the marker's turn less handle_zero: this pose reads 0 once handle_zero takes the rest of it
    zero = round(s.valve.sensor.layout.handle_zero + float(np.median(angles)), 4)
    if upright and not write:
        console.print(f"with --write: valve.sensor.markers.handle_zero: {zero} (rad), so that this pose reads 0°")
    if write:
        try:
            update_setup_file(s.path, ("valve",), {"axle": [round(float(x), 4), round(float(z), 4)]})
            if upright:
                update_setup_file(s.path, ("valve", "sensor", "markers"), {"handle_zero": zero})
        except SetupError as e:
            raise UserError(str(e)) from None
        console.print(f"wrote valve.axle{' and valve.sensor.markers.handle_zero' if upright else ''} into {s.path} "
                      f"(the old file: {s.path}.bak)")
