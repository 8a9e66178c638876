"""PyBullet models of the OpenManipulator-X arm and the T valve (no task logic here)."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from bc2rl.envs.bullet import p
from bc2rl.envs.kinematics import ARM_JOINTS, PINCH_POINT, URDF_PATH, arm_geometry

VALVE_URDF_PATH = Path(__file__).parent / "assets" / "valve.urdf"

#: Gripper finger joint values closed and open (URDF stroke -0.010 .. 0.019 m).
GRIPPER_CLOSED = -0.010
GRIPPER_OPEN = 0.019
#: Finger force (N) of the reach and push tasks, whose closed gripper only pushes.
PUSH_GRIPPER_FORCE = 10.0


@dataclass(frozen=True)
class GraspPhysics:
    """The contact model that lets the closed fingers hold the handle and turn it (grasp tasks).

    Each value was checked by changing it alone and playing the scripted experts on the grasp
    tasks' random variants (``python benchmarks/grasp_physics.py``, docs/results/grasp.md, "What made
    the grasp hold"):

    - ``lateral_friction`` of the finger pads and the handle: the pads' friction carries the
      turning force. At PyBullet's default 0.5 the stem slips out in about 1 episode in 12;
    - ``spinning_friction``: torsion about the pinch axis. The stem must pivot between the pads as
      the arm moves the pinch point round the axle, since the wrist cannot keep its angle to the
      handle over a quarter turn; at 0.01 the pads hold the stem's angle and the turn fails in
      more than 9 episodes in 10;
    - ``solver_iterations``: at 10 the contacts never converge and every turn fails; 50 holds;
    - ``friction_anchor`` (Bullet's maintainers' advice against a still grip's drift) and
      ``gripper_force`` (moderate, so the pads do not sink into the stem) matter little here:
      without the anchor, and with 2 N or 20 N, the experts do as well;
    - ``contact_force``: the least normal force on a finger, summed over its contact points, that
      counts as contact (N); the closed fingers press with about 2.3 N each.

    The reach and push tasks keep PyBullet's defaults: with these pads the reach expert's success
    on the thesis variant falls from 100 % to 71 % (the fingers catch on the handle).
    """

    lateral_friction: float = 1.0
    spinning_friction: float = 0.001
    friction_anchor: bool = True
    gripper_force: float = 5.0
    solver_iterations: int = 50
    contact_force: float = 0.5


GRASP_PHYSICS = GraspPhysics()
#: Position-control gain: with it the arm settles a 0.03 rad step to ~1e-4 rad within 8 substeps.
POSITION_GAIN = 0.5
#: Links of the arm allowed to touch the valve: the gripper and its fingers.
TOOL_LINKS = ("link5", "gripper_link", "gripper_link_sub", "end_effector_link")


@lru_cache(maxsize=None)
def grasp_urdf() -> Path:
    """The arm's URDF with the grasp tasks' pinch frame: a ``pinch_link`` fixed to link5 at
    :data:`~bc2rl.envs.kinematics.PINCH_POINT` (0.1 g, as the tool point's frame).

    Only the grasp tasks load it: a frame is a link to PyBullet, and its mass, small as it is,
    changes the dynamics, which would change the reach and push tasks' published results.
    """
    text = URDF_PATH.read_text()
    frame = (f'  <joint name="pinch_joint" type="fixed">\n'
             f'    <parent link="link5"/><child link="pinch_link"/>\n'
             f'    <origin xyz="{PINCH_POINT[0]} {PINCH_POINT[1]} {PINCH_POINT[2]}" rpy="0 0 0"/>\n  </joint>\n\n'
             f'  <link name="pinch_link">\n'
             f'    <inertial><mass value="0.0001"/><inertia ixx="1e-9" ixy="0" ixz="0" iyy="1e-9" iyz="0" izz="1e-9"/></inertial>\n'
             f'  </link>\n')
    return _generated_urdf("open_manipulator_x_pinch", text.replace("</robot>", frame + "</robot>"))


def _generated_urdf(stem: str, text: str) -> Path:
    """A generated URDF's file (:func:`generated_file`)."""
    return generated_file(stem, ".urdf", text.encode())


def generated_file(stem: str, suffix: str, data: bytes) -> Path:
    """A generated asset's file: one per content (``<stem>_<hash><suffix>`` in the temp directory),
    shared by every process, written whole and then renamed in."""
    import hashlib
    import os
    import tempfile

    digest = hashlib.sha256(data).hexdigest()[:12]
    path = Path(tempfile.gettempdir()) / "bc2rl" / f"{stem}_{digest}{suffix}"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        part = path.with_name(f"{path.name}.{os.getpid()}.part")
        part.write_bytes(data)
        os.replace(part, path)
    return path


class OpenManipulatorX:
    """The arm in a PyBullet client: joint commands under position control and state read-out.

    ``pinch``: load the arm with the grasp tasks' pinch frame (:func:`grasp_urdf`)."""

    def __init__(self, client, pinch: bool = False) -> None:
        self.client = client
        self.geometry = arm_geometry()
        self.body = client.loadURDF(
            str(grasp_urdf() if pinch else URDF_PATH), basePosition=[0, 0, 0], useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
        )
        joints = {}
        for j in range(client.getNumJoints(self.body)):
            info = client.getJointInfo(self.body, j)
            joints[info[1].decode()] = j
            joints["link:" + info[12].decode()] = j  # a link's index equals its parent joint's
        self.arm_ids = [joints[name] for name in ARM_JOINTS]
        self.finger_ids = [joints["gripper"], joints["gripper_sub"]]
        self.tool_link = joints["link:end_effector_link"]
        self.pinch_link = joints.get("link:pinch_link")  # None without the pinch frame
        self.gripper_force = PUSH_GRIPPER_FORCE
        self.tool_link_ids = {joints["link:" + name] for name in TOOL_LINKS}
        self.targets = np.zeros(4)
        self._commanded = False  # whether the motors hold ``targets`` (false after a reset)

    def use_grasp_physics(self, physics: GraspPhysics = GRASP_PHYSICS) -> None:
        """Give the finger pads the grasp tasks' contact model and the gripper its force."""
        for j in self.finger_ids:
            self.client.changeDynamics(self.body, j, lateralFriction=physics.lateral_friction,
                                       spinningFriction=physics.spinning_friction,
                                       frictionAnchor=int(physics.friction_anchor))
        self.gripper_force = physics.gripper_force

    def reset(self, q: np.ndarray, gripper: float = GRIPPER_CLOSED, finger_start: float | None = None) -> None:
        """Put the four arm joints at ``q`` (at rest) and hold them there, the gripper commanded to
        ``gripper`` (its fingers start at ``finger_start``, default the same)."""
        self.targets = np.clip(np.asarray(q, dtype=float), self.geometry.lower, self.geometry.upper)
        for j, qj in zip(self.arm_ids, self.targets):
            self.client.resetJointState(self.body, j, qj, 0.0)
        for j in self.finger_ids:
            self.client.resetJointState(self.body, j, gripper if finger_start is None else finger_start, 0.0)
        self.gripper_target = None
        self.set_gripper(gripper)
        self._commanded = False
        self.command(self.targets)

    def set_gripper(self, target: float) -> None:
        """Command both fingers to ``target`` (GRIPPER_CLOSED .. GRIPPER_OPEN) with the gripper's force."""
        if target == self.gripper_target:
            return
        self.gripper_target = float(target)
        self.client.setJointMotorControlArray(
            self.body, self.finger_ids, p.POSITION_CONTROL,
            targetPositions=[target] * 2, forces=[self.gripper_force] * 2,
        )

    def gripper_opening(self) -> float:
        """The fingers' mean joint value, m (GRIPPER_CLOSED: closed on nothing; GRIPPER_OPEN: open)."""
        return float(np.mean([s[0] for s in self.client.getJointStates(self.body, self.finger_ids)]))

    def finger_forces(self, body: int, link: int, contacts: tuple | None = None) -> tuple[float, float]:
        """Normal force (N) of each finger on ``link`` of ``body``, summed over its contact points
        (from ``contacts``, the arm's contact points with ``body``, when the caller has them)."""
        if contacts is None:
            contacts = self.client.getContactPoints(bodyA=self.body, bodyB=body)
        return tuple(float(sum(c[9] for c in contacts if c[3] == f and c[4] == link))  # type: ignore[return-value]
                     for f in self.finger_ids)

    def pinch_position(self) -> np.ndarray:
        """World position of the pinch point between the finger pads (pinch_link), m."""
        return np.array(self.client.getLinkState(self.body, self.pinch_link, computeForwardKinematics=1)[4])

    def command(self, targets: np.ndarray) -> np.ndarray:
        """Set position targets (clamped to the joint limits) for the four arm joints; returns them."""
        g = self.geometry
        new = np.clip(np.asarray(targets, dtype=float), g.lower, g.upper)
        changed = np.flatnonzero(new != self.targets) if self._commanded else range(4)
        self.targets, self._commanded = new, True
        for i in changed:  # a motor keeps its target: re-command only the joints that moved
            j, qj, vmax, force = self.arm_ids[i], new[i], g.max_velocity[i], g.max_effort[i]
            self.client.setJointMotorControl2(
                self.body, j, p.POSITION_CONTROL, targetPosition=qj, force=force, maxVelocity=vmax,
                positionGain=POSITION_GAIN,
            )
        return self.targets

    def joint_positions(self) -> np.ndarray:
        """Measured positions of joint1..joint4, rad."""
        return np.array([s[0] for s in self.client.getJointStates(self.body, self.arm_ids)])

    def joint_and_gripper_positions(self) -> tuple[np.ndarray, float]:
        """Measured positions of joint1..joint4 (rad) and the gripper's opening (m), in one query."""
        states = self.client.getJointStates(self.body, self.arm_ids + self.finger_ids)
        return np.array([s[0] for s in states[:4]]), float(np.mean([s[0] for s in states[4:]]))

    def tool_position(self) -> np.ndarray:
        """World position of the tool point (end_effector_link), m."""
        return np.array(self.client.getLinkState(self.body, self.tool_link, computeForwardKinematics=1)[4])

    def tool_and_pinch_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions of the tool point and the pinch point, m, in one query."""
        tool, pinch = self.client.getLinkStates(self.body, [self.tool_link, self.pinch_link], computeForwardKinematics=1)
        return np.array(tool[4]), np.array(pinch[4])


@dataclass(frozen=True)
class ValveShape:
    """The handle's shape, m: the axle and the stem (the handle proper) are cylinders; the stem
    starts on the axle's centre line."""

    axle_radius: float
    stem_radius: float
    stem_length: float  # from the axle's centre line to the stem's tip


@lru_cache(maxsize=None)
def valve_shape() -> ValveShape:
    """The handle's shape as valve.urdf declares it (the default valve)."""
    cylinders = [(z, r, length) for z, r, length, _ in _handle_cylinders(ET.parse(VALVE_URDF_PATH).getroot())]
    (_, axle_r, _), (stem_z, stem_r, stem_len) = sorted(cylinders)
    return ValveShape(axle_radius=axle_r, stem_radius=stem_r, stem_length=stem_z + stem_len / 2)


@lru_cache(maxsize=None)
def axle_half_length() -> float:
    """Half the axle's length as valve.urdf declares it (m): its ends, the hub faces, lie this far either
    side of the arm's plane."""
    return min(_handle_cylinders(ET.parse(VALVE_URDF_PATH).getroot()), key=lambda c: c[0])[2] / 2


def sized_valve(handle_length: float | None = None, handle_radius: float | None = None,
                axle_radius: float | None = None, scale: float = 1.0) -> ValveShape:
    """The valve's shape from the env's size options (None: valve.urdf's), all scaled by ``scale``."""
    default = valve_shape()
    shape = ValveShape(axle_radius=scale * (default.axle_radius if axle_radius is None else float(axle_radius)),
                       stem_radius=scale * (default.stem_radius if handle_radius is None else float(handle_radius)),
                       stem_length=scale * (default.stem_length if handle_length is None else float(handle_length)))
    if min(shape.axle_radius, shape.stem_radius, shape.stem_length) <= 0:
        raise ValueError("handle_length, handle_radius, axle_radius and valve_scale must be positive")
    if shape.stem_length <= shape.axle_radius:
        raise ValueError(f"a handle {shape.stem_length:.3f} m long ends inside the axle of radius "
                         f"{shape.axle_radius:.3f} m: lengthen handle_length or shrink axle_radius")
    return shape


def _handle_cylinders(root: ET.Element) -> list[tuple[float, float, float, ET.Element]]:
    """(height of the origin, radius, length, element) of each of the handle's collision cylinders."""
    out = []
    for collision in root.find("link[@name='handle']").findall("collision"):
        cyl, origin = collision.find("geometry/cylinder"), collision.find("origin")
        z = float(origin.get("xyz").split()[2]) if origin is not None else 0.0
        out.append((z, float(cyl.get("radius")), float(cyl.get("length")), collision))
    return out


def valve_urdf(shape: ValveShape) -> Path:
    """valve.urdf itself for the default shape, otherwise a copy with the handle's cylinders (visual
    and collision) resized to ``shape``: the same mass and inertia, the stem still from the axle."""
    if shape == valve_shape():
        return VALVE_URDF_PATH
    root = ET.parse(VALVE_URDF_PATH).getroot()
    handle = root.find("link[@name='handle']")
    for element in handle.findall("visual") + handle.findall("collision"):
        cyl, origin = element.find("geometry/cylinder"), element.find("origin")
        if origin.get("rpy"):  # the axle, turned to lie along y
            cyl.set("radius", f"{shape.axle_radius:.6g}")
        else:
            cyl.set("radius", f"{shape.stem_radius:.6g}")
            cyl.set("length", f"{shape.stem_length:.6g}")
            origin.set("xyz", f"0 0 {shape.stem_length / 2:.6g}")
    return _generated_urdf("valve", ET.tostring(root, encoding="unicode"))


@lru_cache(maxsize=None)
def finger_half_height() -> float:
    """How far the closed fingers reach above and below the tool point, m (their box's half height)."""
    link = ET.parse(URDF_PATH).getroot().find("link[@name='gripper_link']")
    return float(link.find("collision/geometry/box").get("size").split()[2]) / 2


class Valve:
    """The T valve: a fixed stand and a handle turning about the world Y axis through the axle
    centre; ``shape`` sizes the handle (default: valve.urdf's)."""

    def __init__(self, client, centre_xz: tuple[float, float], shape: ValveShape | None = None) -> None:
        self.client = client
        self.shape = shape or valve_shape()
        self.body = client.loadURDF(
            str(valve_urdf(self.shape)), basePosition=[centre_xz[0], 0.0, centre_xz[1]], useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
        )
        self.joint = 0
        client.changeDynamics(self.body, self.joint, linearDamping=0.0, angularDamping=0.0)

    def use_grasp_physics(self, physics: GraspPhysics = GRASP_PHYSICS) -> None:
        """Give the handle the grasp tasks' contact model (see :class:`GraspPhysics`)."""
        self.client.changeDynamics(self.body, self.joint, lateralFriction=physics.lateral_friction,
                                   spinningFriction=physics.spinning_friction,
                                   frictionAnchor=int(physics.friction_anchor))

    def reset(self, centre_xz: tuple[float, float], angle: float, friction: float, damping: float,
              locked: bool) -> None:
        """Place the axle at ``centre_xz``, set the handle angle, and set how freely it turns.

        ``friction`` is a Coulomb torque (N·m) applied by a zero-velocity motor; a locked valve gets a
        motor strong enough that the arm cannot turn it.
        """
        self.client.resetBasePositionAndOrientation(self.body, [centre_xz[0], 0.0, centre_xz[1]], [0, 0, 0, 1])
        self.client.resetJointState(self.body, self.joint, angle, 0.0)
        self.client.changeDynamics(self.body, self.joint, jointDamping=damping)
        self.client.setJointMotorControl2(
            self.body, self.joint, p.VELOCITY_CONTROL, targetVelocity=0.0, force=100.0 if locked else friction
        )

    def angle(self) -> float:
        """Handle angle about +y, rad: 0 is upright, positive turns it away from the robot."""
        return float(self.client.getJointState(self.body, self.joint)[0])
