"""Fiducial markers on the valve, and the valve's angle and place read from a camera image.

The layout (thesis, future work: a camera with AR markers), all ArUco markers of one dictionary:

- the **handle marker**, centred on the axle's end (the hub face), turning with the handle;
- the **reference marker**, fixed on the valve's body in the hub face's plane, at a known offset
  from the axle;
- the **base marker**, fixed upright beside the arm at a known place in the robot base's frame,
  facing the camera as the valve's markers do.

Every marker faces the camera's side of the valve (the world's -y): its image's right is the
world's +x and its image's up is +z, the handle marker's when the handle stands upright.

The **angle** is the handle marker's rotation in the plane relative to the reference marker
(OpenCV's ``solvePnP`` with ``SOLVEPNP_IPPE_SQUARE`` for each), which cancels most of the camera's
own pose error. IPPE gives each square two poses, one often a flip of the other's tilt; the pair of
poses of the two coplanar markers whose planes agree is taken, and a reading where a second pair
fits the corners about as well but gives another angle is refused (a camera nearly face-on, or
markers too small in the image). The **place** of the axle is the reference marker's centre, in the
robot base's frame through the base marker's pose, less the layout's offset.

This module knows OpenCV and the geometry, never PyBullet or the servos: the simulated world
renders the markers (:meth:`bc2rl.envs.world.PyBulletWorld.marker_camera_image`), and the real
camera sensor reads a webcam (:mod:`bc2rl.hardware.valve_sensor`); both measure with
:class:`MarkerReader`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np

#: The dictionaries a layout may use (OpenCV's names, lower case): small 4×4 codes read at the
#: smallest size in the image; AprilTag 36h11 has the fewest false detections.
DICTIONARIES = ("4x4_50", "5x5_50", "6x6_50", "apriltag_36h11")
#: The marker's frame in the robot base's (columns: its x, y and z in the world): facing -y, its
#: image's right +x, its image's up +z.
MARKER_AXES = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])
#: A marker printed with a white margin (its quiet zone) one module wide all round.
QUIET_MODULES = 1
#: How far (degrees) two coplanar markers' planes may disagree in a reading.
COPLANAR_DEG = 10.0
#: A second pair of poses fitting within this factor of the best pair's reprojection error, whose angle
#: differs by more than AMBIGUOUS_DEG, makes the reading ambiguous.
AMBIGUOUS_RATIO, AMBIGUOUS_DEG = 1.5, 1.0
#: A camera within this many degrees of the markers' normal sees them face-on, where IPPE's two poses
#: of a square are nearly alike and flip with the noise.
FACE_ON_DEG = 12.0
#: How far (share of the layout's) the handle marker's centre may sit from where the layout puts it
#: relative to the reference marker.
OFFSET_TOLERANCE = 0.2


class MarkerError(ValueError):
    """A marker layout or camera model that cannot work; one line."""


@dataclass(frozen=True)
class MarkerLayout:
    """Where the markers sit and how big they are (the black square's side, m)."""

    dictionary: str = "4x4_50"
    handle_id: int = 0
    reference_id: int = 1
    base_id: int = 2
    size: float = 0.03  # the handle and reference markers
    base_size: float = 0.05
    #: the reference marker's centre from the axle's centre line, in the hub face's plane (x, z), m
    reference_offset: tuple[float, float] = (0.0, -0.045)
    #: the base marker's centre in the robot base's frame (x, y, z), m
    base_position: tuple[float, float, float] = (0.10, -0.10, 0.05)
    #: the handle marker's reading with the handle upright (rad): a marker glued turned
    handle_zero: float = 0.0

    def __post_init__(self) -> None:
        if self.dictionary not in DICTIONARIES:
            raise MarkerError(f"marker dictionary {self.dictionary!r} is not one of {', '.join(DICTIONARIES)}")
        ids = (self.handle_id, self.reference_id, self.base_id)
        if len(set(ids)) < 3 or min(ids) < 0 or max(ids) >= 50 + 537 * (self.dictionary == "apriltag_36h11"):
            raise MarkerError(f"marker ids {ids} must be three different ids of {self.dictionary}")
        for name in ("size", "base_size"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.005 <= value <= 0.3):
                raise MarkerError(f"marker {name} {value!r} m is not a printable size (0.005-0.3 m)")
        if math.hypot(*self.reference_offset) < self.size:
            raise MarkerError(f"the reference marker's offset {self.reference_offset} m puts it over the handle "
                              f"marker: move it at least one marker's size ({self.size} m) from the axle")


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera: its image size (px), focal lengths and principal point (px), OpenCV's
    distortion coefficients (k1, k2, p1, p2, k3)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 0.0))

    @classmethod
    def from_fov(cls, width: int, height: int, vertical_fov_deg: float = 50.0) -> "CameraModel":
        """An ideal camera (square pixels, centred, no distortion) of this vertical field of view."""
        f = (height / 2) / math.tan(math.radians(vertical_fov_deg) / 2)
        return cls(int(width), int(height), f, f, width / 2, height / 2)

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def projection(self, near: float = 0.01, far: float = 3.0) -> list[float]:
        """The OpenGL projection matrix (column-major, as PyBullet takes it) that renders this camera."""
        w, h = self.width, self.height
        m = np.zeros((4, 4))
        m[0, 0], m[1, 1] = 2 * self.fx / w, 2 * self.fy / h
        m[0, 2], m[1, 2] = 1 - 2 * self.cx / w, 2 * self.cy / h - 1
        m[2, 2], m[2, 3] = -(far + near) / (far - near), -2 * far * near / (far - near)
        m[3, 2] = -1.0
        return m.T.ravel().tolist()


@dataclass(frozen=True)
class MarkerReading:
    """One image's measurement: the valve's angle (rad, the simulated valve's convention), the axle's
    place in the robot base's frame (x, z, m; None without the base marker), whether it may be used,
    and why not."""

    angle: float | None
    axle: tuple[float, float] | None
    valid: bool
    problem: str | None = None
    seen: tuple[int, ...] = ()


#: The camera's place the docs recommend: this far (m) from the hub face's centre, turned this far
#: (degrees) off the axle's line toward +x and raised this far above it, looking at a point between
#: the handle and reference markers.
VIEW_DISTANCE, VIEW_OFF_AXIS, VIEW_ELEVATION = 0.28, 25.0, 8.0


def view_of_valve(axle_xz: tuple[float, float], hub_y: float, layout: MarkerLayout, distance: float = VIEW_DISTANCE,
                  off_axis: float = VIEW_OFF_AXIS, elevation: float = VIEW_ELEVATION) -> tuple[np.ndarray, np.ndarray]:
    """(eye, target) of a camera looking at the valve's markers from the camera's side (-y), m."""
    target = np.array([axle_xz[0] + layout.reference_offset[0] / 2, hub_y, axle_xz[1] + layout.reference_offset[1] / 2])
    a, e = math.radians(off_axis), math.radians(elevation)
    direction = np.array([math.sin(a) * math.cos(e), -math.cos(a) * math.cos(e), math.sin(e)])
    return target + distance * direction, target


@dataclass(frozen=True)
class SimCamera:
    """The simulated world's camera on the valve's markers (the env option ``valve_camera``): its image
    (px, vertical field of view in degrees), its place (:func:`view_of_valve`), the markers' size (m),
    and whether its frames are made like a webcam's (:func:`webcam_frame`)."""

    width: int = 640
    height: int = 480
    fov: float = 50.0
    distance: float = VIEW_DISTANCE
    off_axis: float = VIEW_OFF_AXIS
    elevation: float = VIEW_ELEVATION
    size: float = 0.03
    noise: bool = True

    def __post_init__(self) -> None:
        for name, lo, hi in (("width", 64, 4096), ("height", 48, 4096), ("fov", 10.0, 120.0), ("distance", 0.05, 2.0),
                             ("off_axis", -80.0, 80.0), ("elevation", -60.0, 60.0), ("size", 0.005, 0.3)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or not lo <= value <= hi:
                raise MarkerError(f"its {name} must be a number in [{lo:g}, {hi:g}]")
        if not isinstance(self.noise, bool):
            raise MarkerError("its noise must be true or false")

    @classmethod
    def of(cls, option) -> "SimCamera | None":
        """The camera an env option ``valve_camera`` asks for: None/false none, true the defaults, an object
        of these fields."""
        if option is None or option is False:
            return None
        if option is True:
            return cls()
        if not isinstance(option, dict):
            raise MarkerError("it must be true, false or an object of camera settings")
        unknown = sorted(set(option) - {f.name for f in fields(cls)})
        if unknown:
            raise MarkerError(f"it has no setting {unknown[0]!r} (the settings are {', '.join(f.name for f in fields(cls))})")
        return cls(**option)

    @property
    def layout(self) -> MarkerLayout:
        return MarkerLayout(size=self.size, reference_offset=(0.0, -1.5 * self.size))

    @property
    def model(self) -> CameraModel:
        return CameraModel.from_fov(int(self.width), int(self.height), self.fov)


#: A webcam's frame as the simulated camera makes it (:func:`webcam_frame`): blur σ (px), noise σ
#: (grey levels), JPEG quality; assumptions for a typical USB webcam, not measurements.
WEBCAM_BLUR, WEBCAM_NOISE, WEBCAM_JPEG = 0.8, 3.0, 80


def webcam_frame(image: np.ndarray, rng: np.random.Generator, blur: float = WEBCAM_BLUR, noise: float = WEBCAM_NOISE,
                 jpeg_quality: int = WEBCAM_JPEG) -> np.ndarray:
    """A rendered ``image`` as a webcam delivers it: blurred, noisy, JPEG-compressed."""
    import cv2

    out = cv2.GaussianBlur(image, (0, 0), blur) if blur > 0 else image
    out = np.clip(out.astype(np.float32) + rng.normal(0.0, noise, out.shape), 0, 255).astype(np.uint8)
    _, jpeg = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
    return cv2.imdecode(jpeg, cv2.IMREAD_UNCHANGED)


def aruco_dictionary(name: str):
    import cv2

    code = {"4x4_50": cv2.aruco.DICT_4X4_50, "5x5_50": cv2.aruco.DICT_5X5_50, "6x6_50": cv2.aruco.DICT_6X6_50,
            "apriltag_36h11": cv2.aruco.DICT_APRILTAG_36h11}[name]
    return cv2.aruco.getPredefinedDictionary(code)


def marker_image(layout: MarkerLayout, marker_id: int, pixels_per_module: int = 40) -> np.ndarray:
    """The marker ``marker_id`` as printed: grey levels, its white quiet zone round it; the black
    square spans all but QUIET_MODULES modules on each side."""
    import cv2

    d = aruco_dictionary(layout.dictionary)
    modules = d.markerSize + 2  # the code and its black border
    img = cv2.aruco.generateImageMarker(d, int(marker_id), modules * pixels_per_module)
    pad = QUIET_MODULES * pixels_per_module
    return cv2.copyMakeBorder(img, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=255)


def printed_scale(layout: MarkerLayout) -> float:
    """A printed marker's whole side (with its quiet zone) over its black square's."""
    modules = aruco_dictionary(layout.dictionary).markerSize + 2
    return (modules + 2 * QUIET_MODULES) / modules


def marker_sheet(layout: MarkerLayout, dpi: int = 300) -> np.ndarray:
    """A printable page (A4 at ``dpi``) with the three markers at their true sizes and their roles
    written beside them, with a 100 mm bar to check the printer's scale."""
    import cv2

    mm = dpi / 25.4
    page = np.full((int(297 * mm), int(210 * mm)), 255, np.uint8)
    y = int(20 * mm)
    cv2.putText(page, f"bc2rl valve markers ({layout.dictionary}); print at 100 %", (int(15 * mm), y),
                cv2.FONT_HERSHEY_SIMPLEX, 0.35 * mm / 3, 0, max(1, int(mm / 4)))
    y += int(10 * mm)
    roles = ((layout.handle_id, layout.size, "handle: centred on the axle's end, up = handle"),
             (layout.reference_id, layout.size, f"reference: fixed, {layout.reference_offset[0] * 1000:+.0f} / "
                                                f"{layout.reference_offset[1] * 1000:+.0f} mm (x / z) from the axle"),
             (layout.base_id, layout.base_size, "base: upright at setup's base_position"))
    for marker_id, size, role in roles:
        side = int(round(size * printed_scale(layout) * 1000 * mm))
        img = cv2.resize(marker_image(layout, marker_id, 40), (side, side), interpolation=cv2.INTER_NEAREST)
        if y + side > page.shape[0] - 30 * mm:
            break
        x = int(15 * mm)
        page[y:y + side, x:x + side] = img
        cv2.rectangle(page, (x, y), (x + side - 1, y + side - 1), 180, 1)  # cut line round the quiet zone
        cv2.putText(page, f"id {marker_id}: {size * 1000:.0f} mm black square; cut on the grey line, margin kept",
                    (x + side + int(5 * mm), y + int(6 * mm)), cv2.FONT_HERSHEY_SIMPLEX, 0.3 * mm / 3, 0, 1)
        cv2.putText(page, role, (x + side + int(5 * mm), y + int(12 * mm)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.3 * mm / 3, 0, 1)
        y += side + int(12 * mm)
    bar_y = page.shape[0] - int(20 * mm)
    cv2.line(page, (int(15 * mm), bar_y), (int(115 * mm), bar_y), 0, max(1, int(mm / 2)))
    cv2.putText(page, "100 mm", (int(120 * mm), bar_y + int(mm)), cv2.FONT_HERSHEY_SIMPLEX, 0.3 * mm / 3, 0, 1)
    return page


#: The ChArUco board ``robot calibrate-camera`` reads (``robot markers --board`` prints it): squares
#: across and down, the square's and its marker's side (m) as printed on A4, and a dictionary of its
#: own (the valve's markers are never taken for the board's).
BOARD_SQUARES, BOARD_SQUARE, BOARD_MARKER, BOARD_DICTIONARY = (7, 5), 0.035, 0.026, "5x5_100"


def charuco_board():
    import cv2

    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100)
    return cv2.aruco.CharucoBoard(BOARD_SQUARES, BOARD_SQUARE, BOARD_MARKER, d)


def board_image() -> np.ndarray:
    """The calibration board's image, 100 px per square, no margin round it (OpenCV 4.12's generateImage
    fails on some larger sizes: scale this one up)."""
    return charuco_board().generateImage(tuple(n * 100 for n in BOARD_SQUARES), marginSize=0)


def board_sheet(dpi: int = 300) -> np.ndarray:
    """The calibration board on an A4 page (landscape) at ``dpi``, true size, a 100 mm bar below it."""
    import cv2

    mm = dpi / 25.4
    page = np.full((int(210 * mm), int(297 * mm)), 255, np.uint8)
    w, h = (int(round(n * BOARD_SQUARE * 1000 * mm)) for n in BOARD_SQUARES)
    page[int(15 * mm):int(15 * mm) + h, int(15 * mm):int(15 * mm) + w] = cv2.resize(
        board_image(), (w, h), interpolation=cv2.INTER_NEAREST)
    bar_y = int(15 * mm) + h + int(12 * mm)
    cv2.line(page, (int(15 * mm), bar_y), (int(115 * mm), bar_y), 0, max(1, int(mm / 2)))
    cv2.putText(page, f"100 mm; ChArUco {BOARD_SQUARES[0]}x{BOARD_SQUARES[1]}, {BOARD_SQUARE * 1000:.0f} mm squares, "
                f"{BOARD_DICTIONARY}; print at 100 %, glue flat", (int(120 * mm), bar_y + int(mm)),
                cv2.FONT_HERSHEY_SIMPLEX, 0.3 * mm / 3, 0, 1)
    return page


def calibrate_camera(frames, min_corners: int = 10, min_frames: int = 6) -> tuple[CameraModel, float, int]:
    """The camera model fitted to ``frames`` (images of :func:`charuco_board` from several angles) by
    OpenCV's ``calibrateCamera``: (model, RMS reprojection error px, frames used)."""
    import cv2

    board = charuco_board()
    detector = cv2.aruco.CharucoDetector(board)
    objects, images, size = [], [], None
    for frame in frames:
        gray = frame if frame.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(frame[..., :3]), cv2.COLOR_RGB2GRAY)
        size = gray.shape[::-1]
        corners, ids, _, _ = detector.detectBoard(gray)
        if ids is None or len(ids) < min_corners:
            continue
        obj, img = board.matchImagePoints(corners, ids)
        objects.append(obj)
        images.append(img)
    if len(objects) < min_frames:
        raise MarkerError(f"the board was seen in {len(objects)} of {len(frames)} frames (at least {min_frames} with "
                          f"{min_corners} corners needed): hold it flat, whole in view, at several angles")
    # k3 fixed at 0: a webcam's lens needs k1, k2 and the tangential terms; k3 overfits a few frames, dragging the centre
    rms, k, dist, _, _ = cv2.calibrateCamera(objects, images, size, None, None, flags=cv2.CALIB_FIX_K3)
    d = tuple(float(v) for v in np.ravel(dist)[:5])
    return CameraModel(size[0], size[1], float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), d), float(rms), len(objects)


def _square(size: float) -> np.ndarray:
    """A marker's corners in its own frame, in ArUco's order (top-left, top-right, bottom-right, bottom-left)."""
    s = size / 2
    return np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], dtype=np.float32)


def in_plane_angle(reference: np.ndarray, handle: np.ndarray) -> float:
    """The handle marker's rotation about the reference marker's normal (rad, counter-clockwise as
    the camera sees them), from their rotation matrices in the camera's frame."""
    rel = reference.T @ handle
    return math.atan2(rel[1, 0], rel[0, 0])


class MarkerReader:
    """Reads :class:`MarkerReading` from grey or RGB images of one camera."""

    def __init__(self, layout: MarkerLayout, camera: CameraModel) -> None:
        import cv2

        self.layout, self.camera = layout, camera
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        self._detector = cv2.aruco.ArucoDetector(aruco_dictionary(layout.dictionary), params)
        self._k = camera.matrix
        self._dist = np.asarray(camera.distortion, dtype=float)

    def detect(self, image: np.ndarray) -> dict[int, np.ndarray]:
        """The corners (4 × 2, px) of each marker of the layout's dictionary in ``image``."""
        import cv2

        gray = image if image.ndim == 2 else cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
        corners, ids, _ = self._detector.detectMarkers(gray)
        return {} if ids is None else {int(i): c.reshape(4, 2) for i, c in zip(ids.ravel(), corners)}

    def _poses(self, corners: np.ndarray, size: float) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """IPPE's poses of one square marker: (rotation, translation, reprojection error px), best first."""
        import cv2

        _, rvecs, tvecs, errors = cv2.solvePnPGeneric(_square(size), corners.astype(np.float32), self._k, self._dist,
                                                      flags=cv2.SOLVEPNP_IPPE_SQUARE)
        return [(cv2.Rodrigues(r)[0], t.ravel(), float(e)) for r, t, e in zip(rvecs, tvecs, np.ravel(errors))]

    def read(self, image: np.ndarray) -> MarkerReading:
        """The valve's angle (and the axle's place where the base marker is seen) in ``image``."""
        lay = self.layout
        found = self.detect(image)
        seen = tuple(sorted(found))
        missing = [name for name, i in (("handle", lay.handle_id), ("reference", lay.reference_id)) if i not in found]
        if missing:
            return MarkerReading(None, None, False, f"the {' and '.join(missing)} marker not seen", seen)
        pairs = []
        for rh, th, eh in self._poses(found[lay.handle_id], lay.size):
            for rr, tr, er in self._poses(found[lay.reference_id], lay.size):
                tilt = math.degrees(math.acos(float(np.clip(rh[:, 2] @ rr[:, 2], -1.0, 1.0))))
                pairs.append((tilt, eh + er, rr, tr, in_plane_angle(rr, rh), th))
        pairs.sort(key=lambda pair: pair[0])
        tilt, error, rr, tr, phi, th = pairs[0]
        ambiguous = any(other[1] <= AMBIGUOUS_RATIO * max(error, 1e-3) and other[0] <= COPLANAR_DEG
                        and abs(math.degrees(_wrap(other[4] - phi))) > AMBIGUOUS_DEG for other in pairs[1:])
        if tilt > COPLANAR_DEG or ambiguous:
            view = math.degrees(math.acos(float(np.clip(-tr @ rr[:, 2] / np.linalg.norm(tr), -1.0, 1.0))))
            if view < FACE_ON_DEG:
                problem = (f"the camera sees the markers face-on ({view:.0f}° off their normal), where a square's pose "
                           "is ambiguous: turn it 20-40° off the axle's line")
            elif ambiguous:
                problem = ("the markers' pose is ambiguous (too small in the image): bring the camera closer, use a "
                           "larger image or larger markers")
            else:
                problem = f"the handle and reference markers are {tilt:.0f}° out of one plane: glue both flat on the hub face's plane"
            return MarkerReading(None, None, False, problem, seen)
        # the handle marker sits on the axle: its centre, in the reference marker's plane, is the offset's negative
        centre = rr.T @ (th - tr)
        expected = -np.asarray(lay.reference_offset)
        if np.hypot(*(centre[:2] - expected)) > OFFSET_TOLERANCE * np.hypot(*expected):
            return MarkerReading(None, None, False, f"the handle marker is {np.round(centre[:2] * 1000).tolist()} mm "
                                 f"from the reference marker, the layout says {np.round(expected * 1000).tolist()}: "
                                 "check the layout's reference_offset and the markers' ids", seen)
        angle = _wrap(-phi - lay.handle_zero)  # the marker's counter-clockwise is the handle's turn toward -x
        axle = None
        if lay.base_id in found:
            # pick the base pose whose plane is the valve's (both face the camera's side), as for the pair
            rb, tb, _ = min(self._poses(found[lay.base_id], lay.base_size), key=lambda pose: -float(pose[0][:, 2] @ rr[:, 2]))
            ref_in_base = np.asarray(lay.base_position) + MARKER_AXES @ (rb.T @ (tr - tb))
            axle = (float(ref_in_base[0] - lay.reference_offset[0]), float(ref_in_base[2] - lay.reference_offset[1]))
        return MarkerReading(angle, axle, True, None, seen)


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi
