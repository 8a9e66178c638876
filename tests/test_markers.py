"""The valve read by a camera: fiducial markers rendered in the simulated world and read back."""

from __future__ import annotations

import math

import numpy as np
import pytest

from bc2rl.envs.markers import (CameraModel, MarkerError, MarkerLayout, MarkerReader, marker_sheet, view_of_valve,
                                webcam_frame)


@pytest.fixture(scope="module")
def scene():
    """A world with the default layout's markers, the arm drawn back, a 640×480 camera where the docs put it."""
    from bc2rl.envs.robot import axle_half_length, valve_shape
    from bc2rl.envs.valve_env import SUBSTEPS, TIME_STEP
    from bc2rl.envs.world import PyBulletWorld

    layout = MarkerLayout()
    world = PyBulletWorld(valve_shape(), grasps=False, locked=False, time_step=TIME_STEP, substeps=SUBSTEPS,
                          markers=layout)
    world.robot.reset(np.array([0.0, -1.2, 0.3, 0.9]), 0.0)
    camera = CameraModel.from_fov(640, 480, 50.0)
    yield world, layout, camera, MarkerReader(layout, camera), (-axle_half_length())
    world.close()


def test_the_rendered_valve_reads_within_a_degree_and_its_axle_within_5_mm(scene):
    from bc2rl.envs.tasks import VALVE_CENTRE

    world, layout, camera, reader, hub = scene
    eye, target = view_of_valve(VALVE_CENTRE, hub, layout)
    rng = np.random.default_rng(0)
    errors, axles = [], []
    for degrees in np.linspace(-95, 95, 9):
        world.set_valve_angle(math.radians(degrees))
        r = reader.read(webcam_frame(world.marker_camera_image(camera, eye, target), rng))
        assert r.valid, r.problem
        errors.append(abs(math.degrees(r.angle) - degrees))
        axles.append(1000 * math.dist(r.axle, VALVE_CENTRE))
    assert np.percentile(errors, 95) <= 1.0 and max(axles) <= 5.0


def test_a_frame_without_the_handle_marker_is_refused_and_says_which(scene):
    import cv2

    from bc2rl.envs.tasks import VALVE_CENTRE

    world, layout, camera, reader, hub = scene
    world.set_valve_angle(0.3)
    image = world.marker_camera_image(camera, *view_of_valve(VALVE_CENTRE, hub, layout)).copy()
    corners = reader.detect(image)[layout.handle_id]
    cv2.fillConvexPoly(image, corners.astype(np.int32), (255, 255, 255))  # a hand over the handle marker
    r = reader.read(image)
    assert not r.valid and r.angle is None and "handle marker not seen" in r.problem
    assert layout.handle_id not in r.seen and layout.reference_id in r.seen


def test_a_face_on_camera_is_refused_where_its_pose_flips_and_told_to_turn(scene):
    """Seen face-on, IPPE's two poses of each square are alike and flip with the noise: such frames
    are refused with the fix, and those it does read are still right."""
    from bc2rl.envs.tasks import VALVE_CENTRE

    world, layout, camera, reader, hub = scene
    eye, target = view_of_valve(VALVE_CENTRE, hub, layout, off_axis=0.0, elevation=0.0)
    rng = np.random.default_rng(1)
    refused = 0
    for degrees in np.linspace(-90, 90, 7):
        world.set_valve_angle(math.radians(degrees))
        r = reader.read(webcam_frame(world.marker_camera_image(camera, eye, target), rng))
        if r.valid:
            assert abs(math.degrees(r.angle) - degrees) < 1.5
        else:
            refused += 1
            assert "face-on" in r.problem and "turn it 20-40°" in r.problem
    assert refused >= 1


@pytest.mark.parametrize("bad, words", [
    ({"dictionary": "7x7"}, "not one of"),
    ({"handle_id": 1}, "three different ids"),
    ({"size": 0.5}, "printable size"),
    ({"size": float("nan")}, "printable size"),
    ({"reference_offset": (0.0, -0.01)}, "over the handle marker"),
])
def test_a_layout_that_cannot_work_is_refused_in_one_line(bad, words):
    with pytest.raises(MarkerError, match=words) as e:
        MarkerLayout(**bad)
    assert "\n" not in str(e.value)


def test_the_printed_sheet_holds_the_three_markers_at_their_true_size():
    layout = MarkerLayout()
    dpi = 150
    sheet = marker_sheet(layout, dpi=dpi)
    assert sheet.shape == (int(297 * dpi / 25.4), int(210 * dpi / 25.4))
    found = MarkerReader(layout, CameraModel.from_fov(sheet.shape[1], sheet.shape[0])).detect(sheet)
    assert set(found) == {layout.handle_id, layout.reference_id, layout.base_id}
    for marker_id, size in ((layout.handle_id, layout.size), (layout.base_id, layout.base_size)):
        side = np.mean(np.linalg.norm(np.diff(found[marker_id], axis=0, append=found[marker_id][:1]), axis=1))
        assert side == pytest.approx(size * 1000 * dpi / 25.4, abs=2.0)  # px of the black square


class FakeCamera:
    """A connected LeRobot camera serving ``frames`` as ``async_read`` does: then the last one again
    (``hold_last``), or a RuntimeError as a camera that has stopped."""

    def __init__(self, frames, hold_last: bool = True):
        self.frames, self.hold_last, self.disconnected = list(frames), hold_last, False

    def async_read(self, timeout_ms: float = 200):
        import time

        time.sleep(0.01)
        if len(self.frames) > 1 or (self.frames and not self.hold_last):
            return self.frames.pop(0)
        if self.frames:
            return self.frames[0]
        raise RuntimeError("read thread is not running")

    def disconnect(self):
        self.disconnected = True


def _camera_setup(camera: CameraModel, **extra):
    from bc2rl.hardware.setup import parse_setup

    sensor = {"type": "camera", "width": camera.width, "height": camera.height, "timeout": 0.3,
              "intrinsics": [camera.fx, camera.fy, camera.cx, camera.cy], **extra}
    return parse_setup({"valve": {"sensor": sensor}}).valve.sensor


def test_the_camera_sensor_reads_the_valve_holds_it_over_a_missed_frame_and_then_stops_in_one_line(scene):
    import time

    import cv2

    from bc2rl.envs.tasks import VALVE_CENTRE
    from bc2rl.hardware.valve_sensor import CameraSensor, SensorFault

    world, layout, camera, reader, hub = scene
    view = view_of_valve(VALVE_CENTRE, hub, layout)
    world.set_valve_angle(math.radians(-30))
    good = world.marker_camera_image(camera, *view)
    covered = good.copy()
    cv2.fillConvexPoly(covered, reader.detect(good)[layout.handle_id].astype(np.int32), (255, 255, 255))
    fake = FakeCamera([good, covered, covered], hold_last=False)
    sensor = CameraSensor(_camera_setup(camera), camera=fake)
    try:
        assert math.degrees(sensor.angle()) == pytest.approx(-30, abs=1.0)
        time.sleep(0.05)  # the covered frames come: the last good reading holds within the timeout
        assert math.degrees(sensor.angle()) == pytest.approx(-30, abs=1.0) and not sensor.last.valid
        time.sleep(0.4)
        with pytest.raises(SensorFault, match="no valve angle for 0.3 s") as e:
            sensor.angle()
        assert "\n" not in str(e.value)
    finally:
        sensor.close()
    assert fake.disconnected


def test_a_camera_reading_faster_than_the_valve_turns_is_refused():
    from bc2rl.envs.markers import MarkerReading
    from bc2rl.hardware.valve_sensor import CameraSensor

    sensor = CameraSensor(_camera_setup(CameraModel.from_fov(640, 480), max_turn_rate=90), camera=FakeCamera([], False))
    try:
        read = lambda degrees: MarkerReading(math.radians(degrees), None, True)  # noqa: E731
        sensor.take(read(10), 0.0)
        sensor.take(read(40), 0.1)  # 30° in 0.1 s, past 90°/s and the slack: a misread
        sensor.take(read(13), 0.2)  # 3° in 0.2 s: the valve turning
        assert sensor.refused == 1 and math.degrees(sensor._good[0]) == pytest.approx(13)
        for t, degrees in ((2.0, 170), (2.2, -175)):  # on past 180°: the marker wraps, the valve turns on
            sensor.take(read(degrees), t)
        assert sensor.refused == 1 and math.degrees(sensor._good[0]) == pytest.approx(185)
    finally:
        sensor.close()


def test_a_camera_setup_without_intrinsics_names_the_calibration_command():
    from bc2rl.hardware.setup import SetupError, parse_setup

    sensor = parse_setup({"valve": {"sensor": {"type": "camera"}}}).valve.sensor
    with pytest.raises(SetupError, match="robot calibrate-camera SETUP"):
        sensor.camera_model()


def _board_frames(camera: CameraModel, n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` webcam frames of the calibration board held at random tilts and places 0.5 m before ``camera``."""
    import cv2

    from bc2rl.envs.bullet import p
    from bc2rl.envs.markers import BOARD_SQUARE, BOARD_SQUARES, board_image
    from bc2rl.envs.robot import generated_file, valve_shape
    from bc2rl.envs.valve_env import SUBSTEPS, TIME_STEP
    from bc2rl.envs.world import PyBulletWorld, _marker_quad

    world = PyBulletWorld(valve_shape(), grasps=False, locked=False, time_step=TIME_STEP, substeps=SUBSTEPS)
    cl = world.client
    ok, png = cv2.imencode(".png", cv2.cvtColor(board_image(), cv2.COLOR_GRAY2RGB))
    shape = cl.createVisualShape(p.GEOM_MESH, fileName=str(_marker_quad(48)),
                                 meshScale=[BOARD_SQUARES[0] * BOARD_SQUARE, BOARD_SQUARES[1] * BOARD_SQUARE, 1])
    board = cl.createMultiBody(0, -1, shape)
    cl.changeVisualShape(board, -1, textureUniqueId=cl.loadTexture(str(generated_file("board", ".png", png.tobytes()))),
                         rgbaColor=[1, 1, 1, 1])
    target = np.array([0.0, -1.0, 1.0])
    view = cl.computeViewMatrix([0.0, -1.5, 1.0], target.tolist(), [0, 0, 1])
    facing = cl.getQuaternionFromEuler([math.pi / 2, 0, 0])
    rng, frames = np.random.default_rng(seed), []
    for _ in range(n):
        tilt = cl.getQuaternionFromEuler([*rng.uniform(-0.5, 0.5, 1), 0.0, *rng.uniform(-0.5, 0.5, 1)])
        cl.resetBasePositionAndOrientation(board, (target + rng.uniform(-1, 1, 3) * [0.12, 0.08, 0.08]).tolist(),
                                           cl.multiplyTransforms([0, 0, 0], tilt, [0, 0, 0], facing)[1])
        _, _, rgba, _, _ = cl.getCameraImage(camera.width, camera.height, view, camera.projection(),
                                             renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK,
                                             lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0, lightSpecularCoeff=0.0)
        frames.append(webcam_frame(np.asarray(rgba, np.uint8).reshape(camera.height, camera.width, 4)[:, :, :3], rng))
    world.close()
    return frames


def test_calibrate_camera_then_locate_write_the_camera_and_the_axle_into_the_setup_file(scene, tmp_path, monkeypatch):
    """The workflow on rendered frames: the board's frames give the camera's intrinsics, the markers'
    then give the axle's place, each written into the setup file (the old one kept as .bak)."""
    import yaml
    from typer.testing import CliRunner

    import bc2rl.hardware.valve_sensor as valve_sensor
    from bc2rl.cli import app
    from bc2rl.envs.tasks import VALVE_CENTRE
    from bc2rl.hardware.setup import load_setup, setup_template

    world, layout, camera, reader, hub = scene
    path = tmp_path / "omx.yaml"
    path.write_text(setup_template().replace("type: none ", "type: camera").replace(
        f"axle: [{VALVE_CENTRE[0]:.3f}, {VALVE_CENTRE[1]:.3f}]", "axle: [0.25, 0.15]"))
    frames = _board_frames(camera, 12)
    monkeypatch.setattr(valve_sensor, "open_camera", lambda sensor: FakeCamera(frames, hold_last=False))
    result = CliRunner().invoke(app, ["robot", "calibrate-camera", str(path), "--frames", "12", "--every", "0"])
    assert result.exit_code == 0, result.output
    fx, fy, cx, cy = load_setup(path).valve.sensor.intrinsics
    assert fx == pytest.approx(camera.fx, rel=0.015) and fy == pytest.approx(camera.fy, rel=0.015)
    # the principal point is the least determined (a dozen frames): within 3 % of the width; what matters is below,
    # the axle located through these intrinsics
    assert abs(cx - camera.cx) < 0.03 * camera.width and abs(cy - camera.cy) < 0.03 * camera.width
    assert "reprojection error 0." in result.output
    assert "# U2D2" in path.read_text() and (tmp_path / "omx.yaml.bak").exists()  # the comments stay

    rng = np.random.default_rng(2)
    world.set_valve_angle(math.radians(20))
    scene_frames = [webcam_frame(world.marker_camera_image(camera, *view_of_valve(VALVE_CENTRE, hub, layout)), rng)
                    for _ in range(6)]
    monkeypatch.setattr(valve_sensor, "open_camera", lambda sensor: FakeCamera(scene_frames, hold_last=False))
    result = CliRunner().invoke(app, ["robot", "locate", str(path), "--frames", "5", "--write"])
    assert result.exit_code == 0, result.output
    assert "+20." in result.output or "+19." in result.output  # the handle's angle, as the camera reads it
    axle = yaml.safe_load(path.read_text())["valve"]["axle"]
    assert 1000 * math.dist(axle, VALVE_CENTRE) < 5.0
    # a handle marker glued 20° turned: --upright takes this pose as upright, and it then reads 0°
    result = CliRunner().invoke(app, ["robot", "locate", str(path), "--frames", "5", "--write", "--upright"])
    assert result.exit_code == 0, result.output
    assert math.degrees(load_setup(path).valve.sensor.layout.handle_zero) == pytest.approx(20.0, abs=1.0)
    result = CliRunner().invoke(app, ["robot", "locate", str(path), "--frames", "5"])
    assert result.exit_code == 0 and ("+0.0°" in result.output or "-0.0°" in result.output), result.output


def test_the_valve_camera_option_observes_the_valve_through_rendered_markers_and_replays():
    """With ``valve_camera`` the env observes (and rewards) the camera's reading of rendered frames, as the
    real arm's camera sensor gives it: within a degree of the physics' angle, the same for the same seed."""
    from bc2rl.envs import make_env
    from bc2rl.envs.experts import make_expert

    env = make_env("turn-valve", valve_camera={"distance": 0.3})
    world, expert = env.unwrapped.world, make_expert(env)
    readings, errors = [], []
    for _ in range(2):
        obs, info = env.reset(seed=4)
        episode, done = [info["valve_angle"]], False
        while not done:
            obs, _, terminated, truncated, info = env.step(expert(obs, info))
            done = terminated or truncated
            episode.append(info["valve_angle"])
            errors.append(abs(math.degrees(info["valve_angle"] - world.true_valve_angle())))
        readings.append(episode)
    env.close()
    assert np.percentile(errors, 95) <= 1.0 and max(errors) < 2.0
    assert info["is_success"] and readings[0] == readings[1] and world.camera_misses == 0
    assert readings[0][0] != 0.0 and len(set(readings[0])) > 5  # measured, not the physics' exact values


@pytest.mark.parametrize("value, words", [({"zoom": 2}, "no setting 'zoom'"), ({"distance": 5}, "distance must be a number"),
                                          ("yes", "must be true, false or an object")])
def test_a_bad_valve_camera_is_refused_in_one_line(value, words):
    from bc2rl.envs import make_env

    with pytest.raises(ValueError, match=words) as e:
        make_env("turn-valve", valve_camera=value)
    assert "\n" not in str(e.value)


def test_with_the_valve_camera_the_env_records_the_frame_its_reading_came_from():
    from bc2rl.envs import make_env
    from bc2rl.envs.markers import SimCamera

    env = make_env("turn-valve", valve_camera=True)
    try:
        _, info = env.reset(seed=1)
        frame = env.unwrapped.camera_image(640, 480)  # what `record --camera` stores, at the camera's own size
        camera = SimCamera()
        assert MarkerReader(camera.layout, camera.model).read(frame).angle == info["valve_angle"]
        assert env.unwrapped.camera_image(64, 48).shape == (48, 64, 3)
    finally:
        env.close()

