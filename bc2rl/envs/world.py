"""The seam below :class:`~bc2rl.envs.valve_env.ValveEnv`: where the arm's and the valve's state
come from, and where commands go.

A :class:`World` is the arm and the valve, simulated or real. The env and its task compute
observations, rewards, success and terminations from what a world measures, with the same code
for both; only a world knows how joints are read and moved. :class:`PyBulletWorld` is the
simulated one (this module is the only one here that steps PyBullet); the real OpenManipulator-X
is :class:`bc2rl.hardware.world.RealWorld`, which knows Dynamixel and nothing of PyBullet (as in
panda-gym, where the sim, the robot and the task are kept apart).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from bc2rl.envs.actuator import (BUS_READ, GRIP_CLOSE_WAIT, GRIPPER_M_PER_RAD, RESET_MAX_STEP, RESET_WAYPOINT, SETTLE_POLL,
                                 SETTLE_TIMEOUT, VELOCITY_UNIT, ActuatorParams, ServoChain, ServoSettings, Settler, capped,
                                 reset_path)
from bc2rl.envs.bullet import connect, p, pybullet_data
from bc2rl.envs.kinematics import arm_geometry, tool_position
from bc2rl.envs.robot import GRASP_PHYSICS, GRIPPER_OPEN, OpenManipulatorX, Valve, ValveShape, axle_half_length, generated_file
from bc2rl.envs.tasks import VALVE_CENTRE

if TYPE_CHECKING:
    from bc2rl.envs.markers import CameraModel, MarkerLayout, SimCamera

#: The world names that ``info["world"]`` and the datasets record.
WORLDS: tuple[str, ...] = ("sim", "real")


class World(ABC):
    """The arm (four joints and the gripper) and the valve, as the env sees them.

    Joint angles are radians in the URDF's convention (0 at the middle tick, positive tips the arm
    forward and down), positions are metres in the robot base's frame, the valve angle is radians
    about +y (0 upright, + away from the robot).
    """

    #: "sim" or "real": ``info["world"]``, and what a dataset records beside its robot type.
    name: str = "sim"

    @property
    @abstractmethod
    def targets(self) -> np.ndarray:
        """The four arm joints' commanded positions, rad."""

    @property
    @abstractmethod
    def gripper_target(self) -> float | None:
        """The gripper's commanded finger position (GRIPPER_CLOSED .. GRIPPER_OPEN, m), None before any."""

    def configuration(self, config: dict) -> dict:
        """The episode's start as this world can have it: the simulated world takes the sampled one;
        the real one replaces what a setup file fixes (the valve's place) and what it cannot set."""
        return config

    @abstractmethod
    def reset(self, config: dict, q0: np.ndarray, gripper: float, finger_start: float | None = None,
              settle_steps: int = 0) -> None:
        """Put the valve as ``config`` says and the arm at ``q0`` (at rest), the gripper commanded to
        ``gripper`` (its fingers starting at ``finger_start``), then let it settle ``settle_steps`` steps."""

    @abstractmethod
    def command(self, targets: np.ndarray) -> np.ndarray:
        """Command the four arm joints to ``targets`` (clamped to the joint limits); returns them."""

    @abstractmethod
    def set_gripper(self, target: float) -> None:
        """Command the gripper's fingers to ``target`` (GRIPPER_CLOSED .. GRIPPER_OPEN)."""

    @abstractmethod
    def settle(self) -> dict[str, Any]:
        """Let the arm carry out the last commands before the next observation; returns what the
        world reports of it for ``info`` (the real world: the settle time)."""

    @abstractmethod
    def joint_and_gripper_positions(self) -> tuple[np.ndarray, float]:
        """Measured joint1..joint4 (rad) and the gripper's opening (m)."""

    def joint_positions(self) -> np.ndarray:
        """Measured joint1..joint4, rad."""
        return self.joint_and_gripper_positions()[0]

    def gripper_opening(self) -> float:
        """The fingers' position, m (GRIPPER_CLOSED: closed on nothing; GRIPPER_OPEN: open)."""
        return self.joint_and_gripper_positions()[1]

    @abstractmethod
    def tool_and_pinch_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """Positions (x, y, z, m) of the tool point and of the pinch point between the finger pads."""

    def tool_position(self) -> np.ndarray:
        return self.tool_and_pinch_positions()[0]

    def pinch_position(self) -> np.ndarray:
        return self.tool_and_pinch_positions()[1]

    @abstractmethod
    def valve_angle(self) -> float:
        """The handle's angle, rad."""

    @abstractmethod
    def finger_forces(self) -> tuple[float, float]:
        """Each finger's normal force on the handle (N), as the task's grip monitor reads it."""

    @abstractmethod
    def forbidden_contact(self) -> bool:
        """Whether a link other than the gripper touches the valve."""

    def camera_image(self, width: int, height: int) -> np.ndarray:
        """An RGB image (height, width, 3): the valve camera's frame where the world has one, else the arm's
        plane from the side."""
        raise NotImplementedError(f"the {self.name} world has no camera")

    def close(self) -> None:
        """Release the world (a physics server, a bus)."""


#: How the simulated links follow the servo chain: PyBullet's position motor, at full gain, with up to
#: this many times the stall torque (the gearbox, not the motor, limits what it transmits).
FOLLOW_GAIN, FOLLOW_FORCE = 1.0, 2.0

#: How long (s) a reset with the servo model holds the arm at its waypoint before it drives to the start
#: (the operator sets the valve meanwhile on the real arm), or at a start that holds the handle.
RESET_HOLD = 0.25

#: The side view both the GUI window and camera images take: the arm's plane, the arm and the valve framed.
CAMERA_TARGET, CAMERA_DISTANCE, CAMERA_YAW, CAMERA_PITCH = (0.16, 0.0, 0.15), 0.55, 0.0, -15.0


def _marker_quad(cells: int = 12) -> Path:
    """A unit square in its x-y plane facing +z, its texture spanning it, split into ``cells`` × ``cells``
    squares: PyBullet's TinyRenderer maps a texture affinely across each triangle, so a marker seen at an
    angle bends along a coarse mesh's diagonal."""
    n = cells
    lines = [f"v {i / n - 0.5:.6f} {j / n - 0.5:.6f} 0" for j in range(n + 1) for i in range(n + 1)]
    lines += [f"vt {i / n:.6f} {j / n:.6f}" for j in range(n + 1) for i in range(n + 1)]
    lines.append("vn 0 0 1")
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i + 1
            lines += [f"f {a}/{a}/1 {a + 1}/{a + 1}/1 {a + n + 2}/{a + n + 2}/1",
                      f"f {a}/{a}/1 {a + n + 2}/{a + n + 2}/1 {a + n + 1}/{a + n + 1}/1"]
    return generated_file("marker_quad", ".obj", ("\n".join(lines) + "\n").encode())


class PyBulletWorld(World):
    """The simulated arm and valve: one PyBullet client, stepped in simulated time.

    ``substeps`` physics steps of ``time_step`` make one env step; ``grasps`` gives the fingers
    and the handle the grasp tasks' contact model and loads the arm with its pinch frame.

    ``actuator``: drive the arm joints through the servo model (:class:`~bc2rl.envs.actuator.ServoChain`)
    instead of PyBullet's ideal position motors. The joints then read as the servos' encoders do
    (offset and quantised), the tool and pinch points are where those readings put them (as the
    real arm's world computes them), and a step waits, as the real arm's does, until no joint is Moving.

    ``markers``: a :class:`~bc2rl.envs.markers.MarkerLayout` whose fiducial markers the scene shows
    (:meth:`marker_camera_image`); they change no physics. ``camera``: a
    :class:`~bc2rl.envs.markers.SimCamera` that measures the valve's angle as the real camera sensor
    does: :meth:`valve_angle` is then its reading of a rendered frame (the last good one where a frame
    cannot be read), and :meth:`true_valve_angle` the physics'.
    """

    name = "sim"

    def __init__(self, valve_shape: ValveShape, grasps: bool, locked: bool, time_step: float, substeps: int,
                 gui: bool = False, actuator: ActuatorParams | None = None, settle: str = "moving",
                 markers: MarkerLayout | None = None, camera: SimCamera | None = None) -> None:
        self.grasps, self.locked, self.substeps = grasps, locked, int(substeps)
        self.time_step = float(time_step)
        self.servos = ServoChain(actuator) if actuator is not None else None
        self.settler = Settler(settle)
        self.client = connect(gui=gui)
        if gui:
            self.client.configureDebugVisualizer(p.COV_ENABLE_GUI, 0)
            self.client.resetDebugVisualizerCamera(CAMERA_DISTANCE, CAMERA_YAW, CAMERA_PITCH, list(CAMERA_TARGET))
        self.client.setTimeStep(time_step)
        self.client.setGravity(0, 0, -9.81)
        self.client.setAdditionalSearchPath(pybullet_data.getDataPath())
        self.plane = self.client.loadURDF("plane.urdf", useFixedBase=True)
        self.robot = OpenManipulatorX(self.client, pinch=grasps)
        self.valve = Valve(self.client, tuple(VALVE_CENTRE), valve_shape)
        if grasps:
            self.client.setPhysicsEngineParameter(numSolverIterations=GRASP_PHYSICS.solver_iterations)
            self.robot.use_grasp_physics(GRASP_PHYSICS)
            self.valve.use_grasp_physics(GRASP_PHYSICS)
        self._markers: dict | None = None  # the fiducial markers' layout and bodies (markers)
        self.camera = camera
        if camera is not None:
            from bc2rl.envs.markers import MarkerReader

            markers = camera.layout
            self._reader = MarkerReader(markers, camera.model)
        self._camera_state: dict = {"reading": None, "good": None, "rng": None, "frame": None}
        #: the simulated camera's frames and the ones it could not read (held the last good reading)
        self.camera_frames = self.camera_misses = 0
        if markers is not None:
            self._add_markers(markers)
        self._initial_state = self.client.saveState()
        self._contacts: tuple | None = None  # the arm's contacts with the valve since the last step
        self._servos_ran = False  # whether an episode has run (the servos then carry their state into the next)
        self._owed = 0.0  # the arm's time (s) waited but not yet stepped: less than one time step

    @property
    def targets(self) -> np.ndarray:
        return self.robot.targets

    @property
    def gripper_target(self) -> float | None:
        target = self.robot.gripper_target
        return None if target is None else target / self._travel_ratio()

    def reset(self, config: dict, q0: np.ndarray, gripper: float, finger_start: float | None = None,
              settle_steps: int = 0) -> None:
        # With the servo model, a start that holds the handle (turn-valve) is reached as the real arm's reset
        # reaches it: driven to with the gripper open, which then closes on the stem. Without it, the fingers
        # are put round the stem.
        grasp_start = finger_start is not None and self.servos is not None
        approach = GRIPPER_OPEN if grasp_start else gripper
        carried = self._retreat(approach) if self.servos is not None and self._servos_ran else None
        self.client.restoreState(self._initial_state)
        if self.grasps:  # drop the last episode's contacts (their order would carry over into this one's)
            self.client.performCollisionDetection()
        self.valve.reset((config["valve_x"], config["valve_z"]), float(config["handle_angle"]),
                         config["valve_friction"], config["valve_damping"], self.locked)
        if self.camera is not None:  # the camera's noise: one stream per episode's configuration, so it replays
            import hashlib
            import json

            digest = hashlib.sha256(json.dumps(config, sort_keys=True, default=str).encode()).digest()
            self._camera_state = {"reading": None, "good": None, "frame": None,
                                  "rng": np.random.default_rng(int.from_bytes(digest[:8], "little"))}
        if self.servos is None:
            self.robot.reset(q0, gripper, finger_start=finger_start)
            for _ in range(settle_steps * self.substeps):
                self.client.stepSimulation()
        else:
            self.robot.reset(q0, approach)
            if "actuator" in config:
                self.servos.set_params(ActuatorParams.from_dict(config["actuator"]))
            self._reset_servos(np.asarray(q0, dtype=float), carried)
            if grasp_start:  # close on the handle, then wait until neither the arm nor the gripper moves
                self.set_gripper(gripper)
                self.wait(GRIP_CLOSE_WAIT)
                self._settle_servos(gripper=True)
            self._servos_ran = True
        self._contacts = None

    def _retreat(self, gripper: float) -> tuple[np.ndarray, np.ndarray]:
        """As the real arm's reset begins: from where the last episode left the arm, up and back to the
        waypoint (joint1 kept) in settled moves, the valve as it was; returns the arm's targets and joint
        states (angles, velocities) there."""
        self.set_gripper(gripper)
        waypoint = np.array(RESET_WAYPOINT)
        waypoint[0] = self.robot.targets[0]
        self._drive(waypoint)
        states = self.client.getJointStates(self.robot.body, self.robot.arm_ids)
        return self.robot.targets.copy(), np.array([[s[0], s[1]] for s in states])

    def _drive(self, goal: np.ndarray) -> None:
        """As the real arm's reset moves: from the joints' readings to ``goal`` in settled moves of at most
        RESET_MAX_STEP, each capped at that from the readings as the driver caps it, until ``goal`` is sent."""
        for q in reset_path(self.joint_positions(), goal, RESET_MAX_STEP):
            sent = self.command(capped(q, self.joint_positions(), RESET_MAX_STEP))
            self.settle()
            if np.array_equal(sent, goal):
                return

    def _reset_servos(self, q0: np.ndarray, carried: tuple[np.ndarray, np.ndarray] | None) -> None:
        """As the real arm's reset: the servos hold the waypoint, then drive to ``q0`` in settled moves of at
        most RESET_MAX_STEP, so the start is reached as on the arm (its approach, its sag). The servos keep
        their state from one episode to the next, as a real arm's do (their integrals, their plays):
        ``carried`` is where the retreat from the last episode left the arm; the env's first episode
        starts at the waypoint with the servos fresh, as after power-on."""
        if carried is None:
            self._owed = 0.0
            waypoint = np.array(RESET_WAYPOINT)
            waypoint[0] = q0[0]
            for j, qj in zip(self.robot.arm_ids, waypoint):
                self.client.resetJointState(self.robot.body, j, float(qj), 0.0)
            self.servos.reset(waypoint)
            self._goals(waypoint, range(4))
        else:
            waypoint, states = carried
            for j, (qj, vj) in zip(self.robot.arm_ids, states):
                self.client.resetJointState(self.robot.body, j, float(qj), float(vj))
        self.robot.targets = waypoint
        self.wait(RESET_HOLD)  # the operator sets the valve
        self._drive(q0)

    def command(self, targets: np.ndarray) -> np.ndarray:
        if self.servos is None:
            return self.robot.command(targets)
        # the arm moves on between the last reading and this command (the observation, the policy, the write)
        self.wait(BUS_READ)
        g = self.robot.geometry
        new = np.clip(np.asarray(targets, dtype=float), g.lower, g.upper)
        self._goals(new, np.flatnonzero(new != self.robot.targets))
        self.robot.targets = new
        return new

    def _goals(self, targets: np.ndarray, joints) -> None:
        """Goal Position writes to the servos of ``joints`` (the chain's frame is the measured one)."""
        for i in joints:
            self.servos.command(int(i), float(targets[i]))

    def _actuate(self) -> None:
        """One physics step of the servo chain: read the joints and the torque their links took, step the
        chain, and drive the links where the transmission puts them."""
        arm = self.robot.arm_ids
        states = self.client.getJointStates(self.robot.body, arm)
        xs, vs = self.servos.step(self.time_step, [s[0] for s in states], [s[1] for s in states],
                                  [s[3] for s in states])
        on = self.servos.torque_on()
        if on:
            force = FOLLOW_FORCE * self.servos.params.stall_torque
            self.client.setJointMotorControlArray(
                self.robot.body, [arm[i] for i in on], p.POSITION_CONTROL, targetPositions=[xs[i] for i in on],
                targetVelocities=[vs[i] for i in on], forces=[force] * len(on), positionGains=[FOLLOW_GAIN] * len(on),
                velocityGains=[1.0] * len(on))

    def set_gripper(self, target: float) -> None:
        self.robot.set_gripper(target * self._travel_ratio())

    def _travel_ratio(self) -> float:
        """The gripper's true finger travel over the driver's assumed one (1 without the actuator model)."""
        return 1.0 if self.servos is None else self.servos.params.gripper_m_per_rad / GRIPPER_M_PER_RAD

    def settle(self) -> dict[str, Any]:
        if self.servos is not None:
            return self._settle_servos()
        for _ in range(self.substeps):
            self.client.stepSimulation()
        self._contacts = None
        self._camera_state["reading"] = None
        return {}

    def _settle_servos(self, gripper: bool = False) -> dict[str, Any]:
        """As the real arm's world: a poll every SETTLE_POLL plus a bus read, until the settle rule says
        (:class:`~bc2rl.envs.actuator.Settler`) or SETTLE_TIMEOUT; ``gripper``: the gripper too must not
        be Moving (its speed over its servo's default Moving_Threshold)."""
        poll = SETTLE_POLL + BUS_READ  # a poll: the sleep and a bus read
        self.wait(poll)
        elapsed = poll
        settler = self.settler
        settler.start()
        chain = self.servos
        if gripper:
            threshold = ServoSettings().moving_threshold * VELOCITY_UNIT * chain.params.gripper_m_per_rad  # finger m/s
            moving = lambda: chain.any_moving() or abs(self.gripper_velocity()) > threshold  # noqa: E731
        else:
            moving = chain.any_moving
        while elapsed < SETTLE_TIMEOUT - 1e-9 and not settler.done(elapsed, moving(),
                                                                   chain.measured() if settler.wants_readings else None):
            self.wait(poll)
            elapsed += poll
        return {"settle_time": elapsed, "settle_timeout": elapsed >= SETTLE_TIMEOUT - 1e-9}

    def wait(self, seconds: float) -> None:
        """Let ``seconds`` of the arm's time pass (the servo model's polls and bus exchanges): the physics
        runs on in whole time steps and a reading sees the last whole one, as the emulated bus's physics
        thread steps on the clock; the remainder is carried into the next wait."""
        self._owed += seconds
        steps = int(self._owed / self.time_step + 1e-9)
        self._owed -= steps * self.time_step
        self.step_physics(steps)

    def step_physics(self, steps: int = 1) -> None:
        """Advance the physics ``steps`` time steps (the emulated servo bus runs it in real time)."""
        if steps > 0:
            self._camera_state["reading"] = None
        for _ in range(steps):
            if self.servos is not None:
                self._actuate()
            self.client.stepSimulation()
        self._contacts = None

    def command_joint(self, index: int, target: float) -> None:
        """Command one arm joint (0..3) to ``target``, re-applying its motor even at the same target
        (a servo whose torque comes back on)."""
        targets = self.robot.targets.copy()
        targets[index] = target
        if self.servos is not None:
            self.servos.enable(index, True)
            self.robot.targets = targets
            self._goals(targets, [index])
            return
        self.robot._commanded = False
        self.robot.command(targets)

    def command_gripper(self, target: float, force: float) -> None:
        """Command the fingers to ``target`` with ``force`` (N), re-applying the motors."""
        self.robot.gripper_force, self.robot.gripper_target = float(force), None
        self.robot.set_gripper(target)

    def release(self, index: int | None, friction: float = 0.0) -> None:
        """Switch arm joint ``index``'s motor off (None: the fingers'): gravity and contacts move it,
        against ``friction`` (N·m; a gearbox's resistance to being back-driven)."""
        joints = self.robot.finger_ids if index is None else [self.robot.arm_ids[index]]
        if index is not None and self.servos is not None:
            self.servos.enable(index, False)
        for j in joints:
            self.client.setJointMotorControl2(self.robot.body, j, p.VELOCITY_CONTROL, targetVelocity=0.0, force=friction)

    def joint_and_gripper_positions(self) -> tuple[np.ndarray, float]:
        q, opening = self.robot.joint_and_gripper_positions()
        if self.servos is None:
            return q, opening
        return self.servos.measured(q), opening / self._travel_ratio()

    def joint_positions(self) -> np.ndarray:
        q = self.robot.joint_positions()
        return q if self.servos is None else self.servos.measured(q)

    def true_joint_positions(self) -> np.ndarray:
        """The joints' true angles, rad (what the encoders would read with no offset and no quantisation)."""
        return self.robot.joint_positions()

    def gripper_opening(self) -> float:
        return self.robot.gripper_opening() / self._travel_ratio()

    def tool_and_pinch_positions(self) -> tuple[np.ndarray, np.ndarray]:
        if self.servos is not None:  # as the real arm's world: the points where the joints' readings put them
            q = self.joint_positions()
            return tool_position(q), tool_position(q, hand=arm_geometry().pinch)
        return self.robot.tool_and_pinch_positions()

    def tool_position(self) -> np.ndarray:
        if self.servos is not None:
            return tool_position(self.joint_positions())
        return self.robot.tool_position()

    def pinch_position(self) -> np.ndarray:
        if self.servos is not None:
            return tool_position(self.joint_positions(), hand=arm_geometry().pinch)
        return self.robot.pinch_position()

    def true_tool_position(self) -> np.ndarray:
        """Where the simulated tool point is, m (with the actuator, the tool position is the readings')."""
        return self.robot.tool_position()

    def valve_angle(self) -> float:
        return self.valve.angle() if self.camera is None else self._camera_reading()

    def true_valve_angle(self) -> float:
        """The valve's angle in the physics, whatever the camera reads."""
        return self.valve.angle()

    def _camera_reading(self) -> float:
        """The simulated camera's reading of the valve now (one frame per physics state), or the last good
        one where this frame cannot be read; an episode's first frame must be read."""
        state = self._camera_state
        if state["reading"] is None:
            from bc2rl.envs.markers import view_of_valve, webcam_frame

            cam = self.camera
            (x, _, z), _ = self.client.getBasePositionAndOrientation(self.valve.body)
            view = view_of_valve((x, z), -axle_half_length(), cam.layout, cam.distance, cam.off_axis, cam.elevation)
            for attempt in range(1 if state["good"] is not None else 5):  # a start must be seen: fresh frames
                frame = self.marker_camera_image(cam.model, *view)
                state["frame"] = frame = webcam_frame(frame, state["rng"]) if cam.noise else frame
                r = self._reader.read(frame)
                self.camera_frames += 1
                if r.valid:
                    break
            if r.valid:
                state["good"] = r.angle
            else:
                self.camera_misses += 1
                if state["good"] is None:
                    raise ValueError(f"valve_camera: the simulated camera cannot read the valve at the episode's start "
                                     f"({r.problem}): move it (distance, off_axis, elevation) or enlarge the markers (size)")
            state["reading"] = state["good"]
        return state["reading"]

    def set_valve_angle(self, angle: float) -> None:
        """Turn the handle to ``angle`` at rest (what an operator does by hand before an episode)."""
        self.client.resetJointState(self.valve.body, self.valve.joint, float(angle), 0.0)
        self._contacts = None
        self._camera_state["reading"] = None

    def contacts(self) -> tuple:
        """The arm's contact points with the valve (computed once per physics step)."""
        if self._contacts is None:
            self._contacts = self.client.getContactPoints(bodyA=self.robot.body, bodyB=self.valve.body)
        return self._contacts

    def finger_forces(self) -> tuple[float, float]:
        return self.robot.finger_forces(self.valve.body, self.valve.joint, self.contacts())

    def finger_motor_forces(self) -> tuple[float, float]:
        """The force (N) each finger's motor applies now (what a current-based gripper's current reads)."""
        return tuple(float(s[3]) for s in self.client.getJointStates(self.robot.body, self.robot.finger_ids))  # type: ignore[return-value]

    def joint_velocities(self) -> np.ndarray:
        """Measured velocities of joint1..joint4, rad/s."""
        return np.array([s[1] for s in self.client.getJointStates(self.robot.body, self.robot.arm_ids)])

    def gripper_velocity(self) -> float:
        """The fingers' mean velocity, m/s."""
        return float(np.mean([s[1] for s in self.client.getJointStates(self.robot.body, self.robot.finger_ids)]))

    def forbidden_contact(self) -> bool:
        return any(c[3] not in self.robot.tool_link_ids for c in self.contacts())

    def camera_image(self, width: int, height: int) -> np.ndarray:
        if self.camera is not None:  # the valve camera's frame the reading came from, as the real arm records it
            import cv2

            self._camera_reading()
            return cv2.resize(self._camera_state["frame"], (width, height), interpolation=cv2.INTER_AREA)
        view = self.client.computeViewMatrixFromYawPitchRoll(
            cameraTargetPosition=list(CAMERA_TARGET), distance=CAMERA_DISTANCE, yaw=CAMERA_YAW, pitch=CAMERA_PITCH,
            roll=0.0, upAxisIndex=2)
        proj = self.client.computeProjectionMatrixFOV(fov=50.0, aspect=width / height, nearVal=0.05, farVal=3.0)
        _, _, rgba, _, _ = self.client.getCameraImage(
            width, height, view, proj, renderer=p.ER_TINY_RENDERER, flags=p.ER_NO_SEGMENTATION_MASK
        )
        return np.asarray(rgba, dtype=np.uint8).reshape(height, width, 4)[:, :, :3]

    # ------------------------------------------------------------------ fiducial markers
    def _add_markers(self, layout: MarkerLayout) -> None:
        """Put ``layout``'s markers (:class:`bc2rl.envs.markers.MarkerLayout`) in the scene, visual only: the
        handle marker on the hub face turning with the handle, the reference marker beside it, the base
        marker upright beside the arm (:meth:`marker_camera_image` renders them)."""
        import cv2

        from bc2rl.envs.markers import marker_image, printed_scale

        self._markers = {"layout": layout, "bodies": {}}
        for role, marker_id, size in (("handle", layout.handle_id, layout.size),
                                      ("reference", layout.reference_id, layout.size),
                                      ("base", layout.base_id, layout.base_size)):
            _, png = cv2.imencode(".png", cv2.cvtColor(marker_image(layout, marker_id, 24), cv2.COLOR_GRAY2RGB))
            texture = self.client.loadTexture(str(generated_file(f"marker_{layout.dictionary}_{marker_id}", ".png",
                                                                 png.tobytes())))
            shape = self.client.createVisualShape(p.GEOM_MESH, fileName=str(_marker_quad()),
                                                  meshScale=[size * printed_scale(layout)] * 3)
            body = self.client.createMultiBody(0, -1, shape)
            self.client.changeVisualShape(body, -1, textureUniqueId=texture, rgbaColor=[1, 1, 1, 1])
            self._markers["bodies"][role] = body
        self._place_markers()

    def _place_markers(self) -> None:
        """The markers where the valve is now: the handle's turned by its angle about the axle (+y)."""
        layout, bodies = self._markers["layout"], self._markers["bodies"]
        (x, _, z), _ = self.client.getBasePositionAndOrientation(self.valve.body)
        hub = -axle_half_length() - 0.002  # on a 2 mm plate on the hub face, toward the camera's side
        facing = self.client.getQuaternionFromEuler([math.pi / 2, 0.0, 0.0])  # markers.MARKER_AXES
        turned = self.client.multiplyTransforms([0, 0, 0], self.client.getQuaternionFromAxisAngle(
            [0, 1, 0], self.valve.angle()), [0, 0, 0], facing)[1]
        dx, dz = layout.reference_offset
        poses = {"handle": ([x, hub, z], turned), "reference": ([x + dx, hub, z + dz], facing),
                 "base": (list(layout.base_position), facing)}
        for role, (position, orientation) in poses.items():
            self.client.resetBasePositionAndOrientation(bodies[role], position, orientation)

    def marker_camera_image(self, camera: CameraModel, eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
        """An RGB image of the scene with its markers (the world's ``markers``) by ``camera``
        (:class:`bc2rl.envs.markers.CameraModel`, no distortion) at ``eye`` looking at ``target`` (m), lit
        evenly (a printed marker's white is white)."""
        if self._markers is None:
            raise ValueError("this world has no markers: build it with markers=MarkerLayout(...)")
        self._place_markers()
        view = self.client.computeViewMatrix(list(map(float, eye)), list(map(float, target)), list(map(float, up)))
        _, _, rgba, _, _ = self.client.getCameraImage(
            camera.width, camera.height, view, camera.projection(), renderer=p.ER_TINY_RENDERER,
            flags=p.ER_NO_SEGMENTATION_MASK, lightAmbientCoeff=1.0, lightDiffuseCoeff=0.0, lightSpecularCoeff=0.0,
            shadow=0)
        return np.asarray(rgba, dtype=np.uint8).reshape(camera.height, camera.width, 4)[:, :, :3]

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            try:
                self.client.disconnect()
            except p.error:  # already disconnected
                pass
            self.client = None
