"""The emulated valve camera: the simulated arm's scene with the setup's markers, rendered and served as
LeRobot's ZMQ camera reads frames (the JSON messages of ``lerobot.cameras.zmq.image_server``), so a
setup whose ``valve.sensor.camera`` is ``zmq://HOST:PORT`` reads the emulated valve through LeRobot's
own camera class, as it would read a webcam's frames served over the network.

The camera sits where docs/REAL.md recommends (:func:`bc2rl.envs.markers.view_of_valve`) with the
setup's intrinsics (an ideal 50° camera where it has none yet), and each frame is made like a
webcam's (:func:`bc2rl.envs.markers.webcam_frame`). Rendered images, not a real camera's.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np

from bc2rl.envs.markers import CameraModel, view_of_valve, webcam_frame
from bc2rl.envs.robot import axle_half_length
from bc2rl.hardware.emulator import Periodic
from bc2rl.hardware.setup import SensorSetup, Setup, zmq_address

#: How often the emulated camera renders a frame, at most (frames per second); the setup's fps caps it.
FRAME_RATE = 15


def render_model(sensor: SensorSetup) -> CameraModel:
    """The camera the emulator renders with: the setup's intrinsics (no distortion), or an ideal one."""
    if sensor.intrinsics is None:
        return CameraModel.from_fov(sensor.width, sensor.height, 50.0)
    return replace(sensor.camera_model(), distortion=(0.0,) * 5)  # the renderer draws a pinhole image


class FrameServer(Periodic):
    """Renders ``arm``'s world (a :class:`bc2rl.hardware.emulated_arm.SimulatedArm` built with the
    setup's markers) and publishes each frame on the setup's ``zmq://`` address, in a thread."""

    def __init__(self, arm, setup: Setup, seed: int = 0) -> None:
        import zmq

        sensor = setup.valve.sensor
        self.host, self.port, self.name = zmq_address(str(sensor.camera))
        self.arm, self.model = arm, render_model(sensor)
        self.view = view_of_valve(setup.valve.axle, -axle_half_length(), sensor.layout)
        self.period, self.thread_name = 1.0 / min(FRAME_RATE, sensor.fps), "emulated-camera"
        self.frames = 0
        self._rng = np.random.default_rng(seed)
        self._context = zmq.Context()
        self._socket = self._context.socket(zmq.PUB)
        self._socket.setsockopt(zmq.SNDHWM, 2)
        try:
            self._socket.bind(f"tcp://{self.host}:{self.port}")
        except zmq.ZMQError as e:
            self._context.destroy(linger=0)
            raise ValueError(f"the emulated camera cannot serve on {sensor.camera} ({e}): give valve.sensor.camera "
                             "another port") from None

    @property
    def address(self) -> str:
        return f"zmq://{self.host}:{self.port}/{self.name}"

    def frame(self) -> np.ndarray:
        """One frame as the camera sees the emulated valve now (RGB)."""
        with self.arm.lock:
            image = self.arm.world.marker_camera_image(self.model, *self.view)
        return webcam_frame(image, self._rng)

    def tick(self) -> None:
        from lerobot.cameras.zmq.image_server import encode_image

        self._socket.send_string(json.dumps({"timestamps": {self.name: time.time()},
                                             "images": {self.name: encode_image(self.frame())}}))
        self.frames += 1

    def close(self) -> None:
        self.stop_ticking()
        self._socket.close(linger=0)
        self._context.term()
