"""Camera calibration: the anipose / aniposelib ``calibration.toml`` layout and pinhole geometry.

A :class:`Camera` is OpenCV's pinhole model with its five-coefficient distortion
(``k1 k2 p1 p2 k3``). Projection is implemented in numpy so that it runs over ``(..., 3)`` arrays of
any batch shape in one pass; it equals ``cv2.projectPoints`` (and so aniposelib's
``CameraGroup.project``) for every point in front of the camera.

Conventions
-----------
- ``rvec`` (Rodrigues vector) and ``tvec`` (metres) map world to camera:
  ``X_camera = R @ X_world + t``. The camera frame is OpenCV's: x right, y down, z forward.
- Pixels are ``(x, y)`` = (column, row) in the distorted image as the video shows it; the centre of
  the top-left pixel is ``(0, 0)`` (OpenCV's convention).
- "Normalized" coordinates are ``(X / Z, Y / Z)`` in the camera frame, without distortion.
- A missing value is NaN: NaN in gives NaN out, without warnings. Points behind the camera
  (``Z <= 0``) project to NaN, where OpenCV would return a meaningless mirrored pixel.

A :class:`Calibration` holds cameras in a fixed order (the session's) and is read and written by
:func:`load_calibration` and :func:`save_calibration`. Cameras are matched by ``name``, never by the
order of the file's tables.
"""

from __future__ import annotations

import copy
import math
import os
import tomllib
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any

import cv2
import numpy as np
import tomli_w

from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError

__all__ = [
    "METRES_PER_UNIT",
    "UNDISTORT_MAX_ITERATIONS",
    "UNDISTORT_TOLERANCE_PX",
    "Calibration",
    "Camera",
    "check_image_size",
    "intrinsic_matrix",
    "load_calibration",
    "look_at",
    "save_calibration",
    "stated_units",
]

#: Iteration limit of OpenCV's fixed-point undistortion (it stops earlier once converged).
UNDISTORT_MAX_ITERATIONS = 200
#: OpenCV stops iterating once re-distorting the estimate lands this close to the input (pixels).
_UNDISTORT_EPS_PX = 1e-10
#: A pixel whose undistortion re-distorts farther than this from the input (pixels) lies where the
#: distortion polynomial cannot be inverted; its undistorted value is NaN rather than wrong.
UNDISTORT_TOLERANCE_PX = 1e-3
_UNDISTORT_CRITERIA = (
    cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS,
    UNDISTORT_MAX_ITERATIONS,
    _UNDISTORT_EPS_PX,
)

# Tolerance (relative to the largest intrinsic) for entries of K that must be 0 or 1.
# What a calibration may hold (docs/reliability.md): finite values beyond these are refused.
#: Cameras in one calibration (and one session).
MAX_CAMERAS = 64
#: Pixels a side of an image (an 8K frame is 7680).
MAX_IMAGE_SIDE_PX = 65_536
#: A focal length (px): a 16K-wide image behind a long telephoto lens stays below.
MAX_FOCAL_PX = 1e7
#: A camera centre's distance from the world origin along any axis, in the calibration's own
#: unit (a kilometre in millimetres).
MAX_TRANSLATION = 1e6
#: A Rodrigues vector's components (radians): angles are wrapped below 2 pi by every writer.
MAX_ROTATION_RAD = 100.0
_MATRIX_FORM_TOLERANCE = 1e-9
# Beyond this condition number K is treated as singular.
_MAX_MATRIX_CONDITION = 1e12

#: The length units a calibration may be in (the session's ``units``), as metres per unit.
METRES_PER_UNIT = {"m": 1.0, "cm": 0.01, "mm": 0.001}
#: The ``[metadata]`` key that states the file's unit (``"m"``, ``"cm"`` or ``"mm"``).
UNITS_KEY = "units"

_CAMERA_KEYS = ("name", "size", "matrix", "distortions", "rotation", "translation")
_METADATA_KEY = "metadata"


# --------------------------------------------------------------------------------------------
# Camera
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera: OpenCV's pinhole model with ``k1 k2 p1 p2 k3`` distortion.

    Attributes
    ----------
    name
        The camera's name, as the session lists it.
    size
        ``(width, height)`` of the images it was calibrated for, pixels.
    matrix
        ``(3, 3)`` intrinsics ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]``, pixels.
    distortions
        ``(5,)`` OpenCV distortion coefficients ``k1 k2 p1 p2 k3``.
    rvec
        ``(3,)`` Rodrigues vector of the world-to-camera rotation, radians.
    tvec
        ``(3,)`` world-to-camera translation, metres.
    extra
        Keys of the camera's TOML table that this module does not use; written back on save.

    Arrays are stored as read-only float64 copies. Invalid values raise ``ValueError``
    (:func:`load_calibration` reports the same problems as :class:`InputError` naming the file).
    """

    name: str
    size: tuple[int, int]
    matrix: np.ndarray
    distortions: np.ndarray
    rvec: np.ndarray
    tvec: np.ndarray
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"camera name must be a non-empty string, not {self.name!r}")
        size = _size_from_value(self.size)
        if size is None:
            raise ValueError(f"camera {self.name!r}: size must be two positive integers")
        object.__setattr__(self, "size", size)
        for key, shape in (
            ("matrix", (3, 3)),
            ("distortions", (5,)),
            ("rvec", (3,)),
            ("tvec", (3,)),
        ):
            array = np.array(getattr(self, key), dtype=np.float64)
            if array.shape != shape:
                raise ValueError(
                    f"camera {self.name!r}: {key} must have shape {shape}, not {array.shape}"
                )
            if not np.isfinite(array).all():
                raise ValueError(f"camera {self.name!r}: {key} must be finite")
            array.setflags(write=False)
            object.__setattr__(self, key, array)
        problem = _intrinsics_problem(self.matrix)
        if problem is not None:
            raise ValueError(f"camera {self.name!r}: {problem}")
        clashes = sorted(set(self.extra) & set(_CAMERA_KEYS))
        if clashes:
            raise ValueError(f"camera {self.name!r}: extra keys {clashes} clash with its fields")
        object.__setattr__(self, "extra", copy.deepcopy(dict(self.extra)))

    def __repr__(self) -> str:
        fx, fy = self.matrix[0, 0], self.matrix[1, 1]
        return (
            f"Camera(name={self.name!r}, size={self.size}, fx={fx:.6g}, fy={fy:.6g}, "
            f"center={np.round(self.center, 4).tolist()})"
        )

    # ---- derived geometry -------------------------------------------------------------------

    @cached_property
    def rotation_matrix(self) -> np.ndarray:
        """``(3, 3)`` world-to-camera rotation ``R`` (from ``rvec``, as OpenCV computes it)."""
        rotation, _ = cv2.Rodrigues(np.asarray(self.rvec).reshape(3, 1))
        return _read_only(rotation)

    @cached_property
    def center(self) -> np.ndarray:
        """``(3,)`` camera centre in the world frame, metres (``-R.T @ t``)."""
        return _read_only(-self.rotation_matrix.T @ self.tvec)

    @cached_property
    def extrinsic_matrix(self) -> np.ndarray:
        """``(3, 4)`` world-to-camera ``[R | t]``: the projection matrix for normalized coords."""
        return _read_only(np.hstack([self.rotation_matrix, self.tvec[:, None]]))

    @cached_property
    def projection_matrix(self) -> np.ndarray:
        """``(3, 4)`` ``P = K [R | t]`` for undistorted pixels (see :meth:`undistort_pixels`)."""
        return _read_only(self.matrix @ self.extrinsic_matrix)

    # ---- world <-> image --------------------------------------------------------------------

    def world_to_camera(self, points_world: np.ndarray) -> np.ndarray:
        """Move points from the world frame to this camera's frame.

        Parameters
        ----------
        points_world
            ``(..., 3)`` points in the world frame, metres.

        Returns
        -------
        ``(..., 3)`` the same points in the camera frame (x right, y down, z forward), metres.
        """
        return np.stack(self._world_to_camera_components(points_world), axis=-1)

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Project world points to distorted pixels, as ``cv2.projectPoints`` does.

        Parameters
        ----------
        points_world
            ``(..., 3)`` points in the world frame, metres.

        Returns
        -------
        ``(..., 2)`` pixels ``(x, y)``; NaN for NaN input and for points with camera-frame
        ``Z <= 0`` (behind the camera or on its focal plane).

        Notes
        -----
        OpenCV's distortion polynomial folds back far outside the field of view (for ``k1 < 0``
        at angles of roughly 70 degrees or more off axis), so a point well outside the image can
        project into it. That is the model's behaviour, kept here so that projections equal
        OpenCV's and aniposelib's; check visibility against the field of view where it matters.
        """
        x_camera, y_camera, depth = self._world_to_camera_components(points_world)
        # Divide only where the point is in front: 1/0 would warn, and OpenCV's answer for
        # points behind the camera is a mirrored pixel that no detector could have seen.
        inverse_depth = np.divide(1.0, depth, out=np.full_like(depth, np.nan), where=depth > 0)
        return self._distorted_pixels(x_camera * inverse_depth, y_camera * inverse_depth)

    def normalized_to_pixels(self, normalized: np.ndarray) -> np.ndarray:
        """Apply the distortion and the intrinsics to normalized coordinates.

        Parameters
        ----------
        normalized
            ``(..., 2)`` undistorted normalized coordinates ``(X / Z, Y / Z)``.

        Returns
        -------
        ``(..., 2)`` distorted pixels ``(x, y)``.
        """
        normalized = np.asarray(normalized, dtype=np.float64)
        return self._distorted_pixels(normalized[..., 0], normalized[..., 1])

    def _world_to_camera_components(
        self, points_world: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        # Written out per component rather than as points @ R.T: a (N, 3) x (3, 3) BLAS call
        # wakes OpenBLAS's threads, whose spinning slows the element-wise work after it severalfold
        # on a small machine, and the per-component arrays are what the projection needs anyway.
        points_world = np.asarray(points_world, dtype=np.float64)
        x, y, z = points_world[..., 0], points_world[..., 1], points_world[..., 2]
        r, t = self.rotation_matrix, self.tvec
        return (
            r[0, 0] * x + r[0, 1] * y + r[0, 2] * z + t[0],
            r[1, 0] * x + r[1, 1] * y + r[1, 2] * z + t[1],
            r[2, 0] * x + r[2, 1] * y + r[2, 2] * z + t[2],
        )

    def _distorted_pixels(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        # OpenCV's model (projectPoints with 5 coefficients), term for term.
        k1, k2, p1, p2, k3 = self.distortions
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        two_xy = 2.0 * x * y
        pixels = np.empty((*np.shape(x), 2), dtype=np.float64)
        pixels[..., 0] = (
            self.matrix[0, 0] * (x * radial + p1 * two_xy + p2 * (r2 + 2.0 * x * x))
            + self.matrix[0, 2]
        )
        pixels[..., 1] = (
            self.matrix[1, 1] * (y * radial + p1 * (r2 + 2.0 * y * y) + p2 * two_xy)
            + self.matrix[1, 2]
        )
        return pixels

    def undistort_points(self, pixels: np.ndarray) -> np.ndarray:
        """Remove the distortion from pixels: the inverse of :meth:`normalized_to_pixels`.

        Uses ``cv2.undistortPoints`` iterated to convergence (OpenCV's default stops after 5
        iterations: up to 4e-5 px off in the corners for ``|k1| = 0.05``, 0.07 px for
        ``k1 = -0.2``): it stops when
        re-distorting the estimate lands within 1e-10 px of the input, or after
        :data:`UNDISTORT_MAX_ITERATIONS`. For mild distortion (``|k1| <~ 0.1``) inside the image
        the round trip is exact to well under 1e-6 px.

        Parameters
        ----------
        pixels
            ``(..., 2)`` distorted pixels ``(x, y)``.

        Returns
        -------
        ``(..., 2)`` undistorted normalized coordinates ``(X / Z, Y / Z)``. NaN for NaN input, and
        where the estimate re-distorts farther than :data:`UNDISTORT_TOLERANCE_PX` from the input
        (outside the region where the distortion can be inverted).
        """
        pixels = np.asarray(pixels, dtype=np.float64)
        flat = pixels.reshape(-1, 2)
        normalized = np.full(flat.shape, np.nan)
        finite = np.isfinite(flat).all(axis=1)
        if finite.any():
            source = np.ascontiguousarray(flat[finite]).reshape(-1, 1, 2)
            estimate = cv2.undistortPoints(
                source, self.matrix, self.distortions, criteria=_UNDISTORT_CRITERIA
            ).reshape(-1, 2)
            # OpenCV returns its last iterate even when it diverged; check it really inverts.
            residual = self.normalized_to_pixels(estimate) - flat[finite]
            failed = np.hypot(residual[:, 0], residual[:, 1]) > UNDISTORT_TOLERANCE_PX
            estimate[failed] = np.nan
            normalized[finite] = estimate
        return normalized.reshape(pixels.shape)

    def undistort_pixels(self, pixels: np.ndarray) -> np.ndarray:
        """Map distorted pixels to the pixels of the same camera without distortion.

        Parameters
        ----------
        pixels
            ``(..., 2)`` distorted pixels ``(x, y)``.

        Returns
        -------
        ``(..., 2)`` undistorted pixels, ``K @ [X/Z, Y/Z, 1]``; these obey
        :attr:`projection_matrix`. NaN as in :meth:`undistort_points`.
        """
        normalized = self.undistort_points(pixels)
        undistorted = np.empty(normalized.shape, dtype=np.float64)
        undistorted[..., 0] = self.matrix[0, 0] * normalized[..., 0] + self.matrix[0, 2]
        undistorted[..., 1] = self.matrix[1, 1] * normalized[..., 1] + self.matrix[1, 2]
        return undistorted

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The viewing rays through pixels, in the world frame.

        Parameters
        ----------
        pixels
            ``(..., 2)`` distorted pixels ``(x, y)``.

        Returns
        -------
        origins
            ``(..., 3)`` the camera centre, metres (NaN where the direction is NaN).
        directions
            ``(..., 3)`` unit vectors from the centre towards the scene, world frame; every point
            ``origin + s * direction`` with ``s > 0`` projects to the pixel. NaN as in
            :meth:`undistort_points`.
        """
        normalized = self.undistort_points(pixels)
        x, y = normalized[..., 0], normalized[..., 1]
        r = self.rotation_matrix
        # R.T @ (x, y, 1): the camera-to-world rotation, per component (see world_to_camera).
        directions = np.stack([r[0, i] * x + r[1, i] * y + r[2, i] for i in range(3)], axis=-1)
        directions /= np.sqrt((directions * directions).sum(axis=-1, keepdims=True))
        origins = np.broadcast_to(self.center, directions.shape).copy()
        origins[np.isnan(x)] = np.nan
        return origins, directions


# --------------------------------------------------------------------------------------------
# Calibration (a group of cameras)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Calibration:
    """Cameras in a fixed order (the session's), looked up by name.

    Attributes
    ----------
    cameras
        The cameras, in order; names are unique.
    metadata
        The file's ``[metadata]`` table (aniposelib writes one), kept as it is.
    ignored_cameras
        Names of cameras the file holds but the caller did not ask for (see
        :func:`load_calibration`).
    path
        The file it was read from, or ``None``; used to name it in error messages.
    """

    cameras: tuple[Camera, ...]
    metadata: dict[str, Any] = field(default_factory=dict)
    ignored_cameras: tuple[str, ...] = ()
    path: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "ignored_cameras", tuple(self.ignored_cameras))
        duplicates = _duplicates(camera.name for camera in self.cameras)
        if duplicates:
            raise ValueError(f"camera names must be unique; repeated: {', '.join(duplicates)}")

    @property
    def names(self) -> tuple[str, ...]:
        """The camera names, in order."""
        return tuple(camera.name for camera in self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    def __iter__(self) -> Iterator[Camera]:
        return iter(self.cameras)

    def __contains__(self, name: object) -> bool:
        return name in self.names

    def __getitem__(self, name: str) -> Camera:
        """The camera called ``name`` (``KeyError`` if there is none)."""
        for camera in self.cameras:
            if camera.name == name:
                return camera
        raise KeyError(f"no camera named {name!r} (there are {', '.join(self.names)})")

    def index(self, name: str) -> int:
        """Position of the camera called ``name`` (``KeyError`` if there is none)."""
        return self.cameras.index(self[name])

    def projection_matrices(self) -> np.ndarray:
        """``(C, 3, 4)`` ``K [R | t]`` per camera, for DLT on undistorted pixels."""
        return np.stack([camera.projection_matrix for camera in self.cameras])

    def extrinsic_matrices(self) -> np.ndarray:
        """``(C, 3, 4)`` ``[R | t]`` per camera, for DLT on normalized coordinates."""
        return np.stack([camera.extrinsic_matrix for camera in self.cameras])

    def centers(self) -> np.ndarray:
        """``(C, 3)`` camera centres in the world frame, metres."""
        return np.stack([camera.center for camera in self.cameras])

    def project(self, points_world: np.ndarray) -> np.ndarray:
        """Project world points into every camera.

        Parameters
        ----------
        points_world
            ``(..., 3)`` points in the world frame, metres.

        Returns
        -------
        ``(C, ..., 2)`` distorted pixels per camera, in camera order; NaN as in
        :meth:`Camera.project`.
        """
        points_world = np.asarray(points_world, dtype=np.float64)
        return np.stack([camera.project(points_world) for camera in self.cameras])

    def in_frame(self, world_to_frame: np.ndarray, metres_per_unit: float = 1.0) -> Calibration:
        """The same cameras in another world frame, in metres: every pixel projection identical.

        Parameters
        ----------
        world_to_frame
            ``(4, 4)`` rigid transform from this calibration's world, scaled to metres, to the
            new frame (the session's ``piano_pose``).
        metres_per_unit
            Metres per unit of this calibration's translations (:data:`METRES_PER_UNIT`).

        Returns
        -------
        A calibration whose world is the new frame: with ``X_m = s X_world`` and
        ``X_new = A X_m + b``, each camera gets ``R' = R A^T`` and ``t' = s t - R' b``.
        """
        pose = np.asarray(world_to_frame, dtype=np.float64)
        rotation, shift = pose[:3, :3], pose[:3, 3]
        cameras = []
        for camera in self.cameras:
            new_rotation = camera.rotation_matrix @ rotation.T
            rvec, _ = cv2.Rodrigues(new_rotation)
            tvec = metres_per_unit * camera.tvec - new_rotation @ shift
            cameras.append(
                Camera(
                    camera.name,
                    camera.size,
                    camera.matrix,
                    camera.distortions,
                    rvec.reshape(3),
                    tvec,
                    camera.extra,
                )
            )
        return Calibration(
            tuple(cameras), copy.deepcopy(self.metadata), self.ignored_cameras, self.path
        )

    def subset(self, names: Sequence[str]) -> Calibration:
        """The cameras called ``names``, in that order.

        Raises
        ------
        InputError
            Naming :attr:`path` when a name is not one of this calibration's cameras.
        """
        names = _checked_names(names)
        missing = [name for name in names if name not in self.names]
        if missing:
            raise InputError(self.path, _missing_cameras_problem(missing, self.names))
        ignored = self.ignored_cameras + tuple(n for n in self.names if n not in names)
        return Calibration(
            cameras=tuple(self[name] for name in names),
            metadata=copy.deepcopy(self.metadata),
            ignored_cameras=ignored,
            path=self.path,
        )

    def ordered(self, names: Sequence[str]) -> Calibration:
        """All cameras, in the order of ``names``, which must name each camera once.

        Raises
        ------
        InputError
            Naming :attr:`path` when ``names`` lacks one of the cameras or names one there isn't.
        """
        selected = self.subset(names)  # refuses a name that is not here, first
        unlisted = [name for name in self.names if name not in selected.names]
        if unlisted:
            raise InputError(
                self.path,
                f"calibration has cameras the session does not list: {', '.join(unlisted)}",
            )
        return selected


# --------------------------------------------------------------------------------------------
# Helpers for building cameras
# --------------------------------------------------------------------------------------------


def intrinsic_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """``(3, 3)`` ``K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`` from focal lengths and principal
    point, pixels."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def look_at(
    camera_center: Sequence[float] | np.ndarray,
    target: Sequence[float] | np.ndarray,
    up: Sequence[float] | np.ndarray = (0.0, 0.0, 1.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Extrinsics of a camera at ``camera_center`` looking at ``target``, upright along ``up``.

    Parameters
    ----------
    camera_center
        ``(3,)`` where the camera is, world frame, metres.
    target
        ``(3,)`` the world point that lands on the principal point.
    up
        ``(3,)`` a world direction that appears upwards in the image (the world's z by default).

    Returns
    -------
    rvec
        ``(3,)`` Rodrigues vector, world to camera.
    tvec
        ``(3,)`` translation, world to camera, metres.

    Raises
    ------
    ValueError
        When the camera is at the target or looks along ``up``.
    """
    camera_center = np.asarray(camera_center, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - camera_center
    forward_length = np.linalg.norm(forward)
    if not forward_length > 0:
        raise ValueError("look_at: the camera centre and the target coincide")
    forward /= forward_length
    right = np.cross(forward, np.asarray(up, dtype=np.float64))
    right_length = np.linalg.norm(right)
    if not right_length > 1e-9:
        raise ValueError("look_at: the viewing direction is parallel to 'up'")
    right /= right_length
    down = np.cross(forward, right)
    # Rows are the camera axes (OpenCV: x right, y down, z forward) in world coordinates.
    world_to_camera = np.stack([right, down, forward])
    rvec, _ = cv2.Rodrigues(world_to_camera)
    tvec = -world_to_camera @ camera_center
    return rvec.reshape(3), tvec


def check_image_size(
    camera: Camera,
    width: int,
    height: int,
    source: str | os.PathLike[str],
    calibration_path: str | os.PathLike[str] | None = None,
) -> None:
    """Refuse a video whose frames differ in size from the camera's calibration.

    Parameters
    ----------
    camera
        The calibrated camera the video was taken with.
    width, height
        The video's frame size, pixels.
    source
        The video (named in the error).
    calibration_path
        The calibration file, named in the error when given.

    Raises
    ------
    InputError
        Naming ``source`` when ``(width, height) != camera.size``.
    """
    if (int(width), int(height)) == camera.size:
        return
    where = f"in {os.fspath(calibration_path)} " if calibration_path is not None else ""
    raise InputError(
        source,
        f"frames are {width}x{height} but camera '{camera.name}' {where}was calibrated for "
        f"{camera.size[0]}x{camera.size[1]}",
    )


# --------------------------------------------------------------------------------------------
# TOML
# --------------------------------------------------------------------------------------------


def load_calibration(
    path: str | os.PathLike[str],
    camera_names: Sequence[str] | None = None,
    *,
    allow_extra: bool = True,
) -> Calibration:
    """Read an anipose / aniposelib ``calibration.toml``.

    Every top-level table except ``[metadata]`` is a camera (as in aniposelib); the table names
    (``cam_0``, ...) are not used for matching, the ``name`` key is.

    Parameters
    ----------
    path
        The file.
    camera_names
        The session's cameras: the result holds exactly these, in this order. ``None``: all the
        file's cameras, in the file's order.
    allow_extra
        When ``camera_names`` is given, whether the file may hold cameras it does not list. They
        are left out and listed in :attr:`Calibration.ignored_cameras`; with ``False`` they are
        refused.

    Returns
    -------
    The calibration, with :attr:`Calibration.path` set to ``path``.

    Raises
    ------
    InputError
        Naming ``path``: missing or unreadable file, invalid TOML (with its line and column), a
        camera table with a missing key or a bad value (named by table and key), a fisheye
        camera, repeated names, or cameras that do not match ``camera_names``.
    """
    names = None if camera_names is None else _checked_names(camera_names)
    document = _read_toml(path)
    metadata = document.get(_METADATA_KEY, {})
    if not isinstance(metadata, dict):
        raise InputError(path, f"'{_METADATA_KEY}' must be a table")
    tables = len(document) - (_METADATA_KEY in document)
    if tables > MAX_CAMERAS:
        raise InputError(path, f"holds {tables:,} camera tables (at most {MAX_CAMERAS})")
    cameras = [
        _camera_from_table(key, value, path)
        for key, value in document.items()
        if key != _METADATA_KEY
    ]
    if not cameras:
        raise InputError(path, "calibration has no camera tables ([cam_0], [cam_1], ...)")
    duplicates = _duplicates(camera.name for camera in cameras)
    if duplicates:
        raise InputError(path, f"calibration has several cameras named {', '.join(duplicates)}")
    calibration = Calibration(tuple(cameras), metadata=metadata, path=os.fspath(path))
    if names is None:
        return calibration
    if not allow_extra:
        return calibration.ordered(names)
    return calibration.subset(names)


def stated_units(calibration: Calibration) -> str | None:
    """The unit the file's ``[metadata]`` states (``units = "mm"``), or ``None`` when it is silent.

    Raises
    ------
    InputError
        Naming the file when it states a unit that is not one of :data:`METRES_PER_UNIT`.
    """
    units = calibration.metadata.get(UNITS_KEY)
    if units is None:
        return None
    if units not in METRES_PER_UNIT:
        raise InputError(
            calibration.path,
            f"[metadata] {UNITS_KEY} must be one of {', '.join(METRES_PER_UNIT)} (got {units!r})",
        )
    return units


def save_calibration(path: str | os.PathLike[str], calibration: Calibration) -> None:
    """Write ``calibration`` in the aniposelib layout, atomically.

    Tables ``[cam_0]``, ``[cam_1]``, ... in camera order, each with ``name``, ``size``,
    ``matrix``, ``distortions``, ``rotation``, ``translation`` and the camera's extra keys, then
    ``[metadata]``. Floats are written with full precision (``repr``), so reading the file back,
    here or in aniposelib's ``CameraGroup.load``, gives bit-identical values. Cameras listed in
    :attr:`Calibration.ignored_cameras` are not written.
    """
    document: dict[str, Any] = {
        f"cam_{index}": _camera_to_table(camera) for index, camera in enumerate(calibration.cameras)
    }
    document[_METADATA_KEY] = copy.deepcopy(calibration.metadata)
    atomic_write_text(path, tomli_w.dumps(document))


def _read_toml(path: str | os.PathLike[str]) -> dict[str, Any]:
    try:
        with open(path, "rb") as handle:
            return tomllib.load(handle)
    except FileNotFoundError:
        raise InputError(path, "calibration file not found") from None
    except IsADirectoryError:
        raise InputError(path, "is a folder, not a calibration file") from None
    except OSError as error:
        raise InputError(path, f"cannot read the calibration: {error.strerror}") from None
    except UnicodeDecodeError:
        raise InputError(path, "not a TOML file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as error:
        raise InputError(path, f"not valid TOML: {error}") from None
    except RecursionError:
        raise InputError(path, "not valid TOML: nested too deep") from None
    except (ValueError, OverflowError) as error:  # e.g. an integer of thousands of digits
        raise InputError(path, f"not valid TOML ({type(error).__name__})") from None


def _camera_to_table(camera: Camera) -> dict[str, Any]:
    # tolist() gives Python floats, which tomli_w writes with repr (shortest exact form).
    table: dict[str, Any] = {
        "name": camera.name,
        "size": list(camera.size),
        "matrix": camera.matrix.tolist(),
        "distortions": camera.distortions.tolist(),
        "rotation": camera.rvec.tolist(),
        "translation": camera.tvec.tolist(),
    }
    table.update(copy.deepcopy(camera.extra))
    return table


def _camera_from_table(key: str, table: Any, path: str | os.PathLike[str]) -> Camera:
    if not isinstance(table, dict):
        raise InputError(
            path,
            f"'{key}' is not a table; a calibration holds one table per "
            f"camera and an optional [{_METADATA_KEY}]",
        )
    label = key
    if "name" in table and isinstance(table["name"], str) and table["name"]:
        label = f"{key} (name '{table['name']}')"

    def refuse(problem: str) -> InputError:
        return InputError(path, f"{label}: {problem}")

    missing = [name for name in _CAMERA_KEYS if name not in table]
    if missing:
        raise refuse(f"missing key {', '.join(repr(name) for name in missing)}")
    if not isinstance(table["name"], str) or not table["name"]:
        raise refuse("name must be a non-empty string")
    if table.get("fisheye"):
        raise refuse(
            "fisheye cameras are not supported (only OpenCV's pinhole model with "
            "k1 k2 p1 p2 k3 distortion)"
        )
    size = _size_from_value(table["size"])
    if size is None:
        raise refuse("size must be [width, height], two positive integers")
    arrays = {
        "matrix": _numbers(table, "matrix", (3, 3), "3x3 numbers", refuse),
        "distortions": _numbers(table, "distortions", (5,), "5 numbers (k1 k2 p1 p2 k3)", refuse),
        "rotation": _numbers(table, "rotation", (3,), "3 numbers (a Rodrigues vector)", refuse),
        "translation": _numbers(table, "translation", (3,), "3 numbers (metres)", refuse),
    }
    problem = _pose_problem(arrays, size) or _intrinsics_problem(arrays["matrix"])
    if problem is not None:
        raise refuse(problem)
    return Camera(
        name=table["name"],
        size=size,
        matrix=arrays["matrix"],
        distortions=arrays["distortions"],
        rvec=arrays["rotation"],
        tvec=arrays["translation"],
        extra={k: v for k, v in table.items() if k not in _CAMERA_KEYS},
    )


def _numbers(
    table: Mapping[str, Any], key: str, shape: tuple[int, ...], description: str, refuse: Any
) -> np.ndarray:
    array = _float_array(table[key], shape)
    if array is None:
        raise refuse(f"{key} must be {description}")
    if not np.isfinite(array).all():
        raise refuse(f"{key} must be finite (it holds nan or inf)")
    return array


def _float_array(value: Any, shape: tuple[int, ...]) -> np.ndarray | None:
    """``value`` as a float64 array of ``shape`` if it is nested lists of numbers, else None."""
    if not shape:
        is_number = isinstance(value, int | float) and not isinstance(value, bool)
        if not is_number:
            return None
        try:
            return np.float64(value)
        except OverflowError:  # an integer beyond a float: refused as not finite
            return np.float64(np.inf)
    if not isinstance(value, list) or len(value) != shape[0]:
        return None
    items = [_float_array(item, shape[1:]) for item in value]
    if any(item is None for item in items):
        return None
    return np.array(items, dtype=np.float64).reshape(shape)


# --------------------------------------------------------------------------------------------
# Validation shared by Camera and the reader
# --------------------------------------------------------------------------------------------


def _size_from_value(value: Any) -> tuple[int, int] | None:
    """``(width, height)`` from two positive integers (integral floats allowed), else None."""
    if not isinstance(value, list | tuple) or len(value) != 2:
        return None
    size = []
    for item in value:
        if isinstance(item, bool) or not isinstance(item, int | float | np.integer | np.floating):
            return None
        # aniposelib's resize_camera writes sizes such as 960.0: accept whole floats.
        if not (math.isfinite(item) and float(item).is_integer() and item > 0):
            return None
        size.append(int(item))
    return size[0], size[1]


def _pose_problem(arrays: dict[str, np.ndarray], size: tuple[int, int]) -> str | None:
    """Finite values no real camera has (docs/reliability.md), or None."""
    if max(size) > MAX_IMAGE_SIDE_PX:
        return f"size {size[0]}x{size[1]} is beyond {MAX_IMAGE_SIDE_PX} px a side"
    focal = np.abs(arrays["matrix"][[0, 1], [0, 1]])
    if focal.max() > MAX_FOCAL_PX:
        return f"matrix has a focal length of {focal.max():g} px (at most {MAX_FOCAL_PX:g})"
    # The largest component, not the norm: the norm of 1e300 overflows.
    distance = float(np.abs(arrays["translation"]).max())
    if distance > MAX_TRANSLATION:
        return (
            f"translation is {distance:g} from the origin (at most {MAX_TRANSLATION:g} in "
            f"the calibration's unit)"
        )
    if float(np.abs(arrays["rotation"]).max()) > MAX_ROTATION_RAD:
        return f"rotation turns by more than {MAX_ROTATION_RAD:g} radians (not a Rodrigues vector)"
    return None


def _intrinsics_problem(matrix: np.ndarray) -> str | None:
    """What is wrong with a finite ``(3, 3)`` intrinsic matrix, or None."""
    fx, fy = matrix[0, 0], matrix[1, 1]
    scale = max(1.0, float(np.abs(matrix).max()))
    must_be_zero = matrix[[0, 1, 2, 2], [1, 0, 0, 1]]
    # OpenCV reads only fx, fy, cx, cy: any skew or bottom-row term would be silently ignored
    # by projectPoints yet used by K [R | t], and the two would disagree.
    if (np.abs(must_be_zero) > _MATRIX_FORM_TOLERANCE * scale).any() or abs(
        matrix[2, 2] - 1.0
    ) > _MATRIX_FORM_TOLERANCE:
        return "matrix must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (OpenCV's pinhole model)"
    if fx == 0 or fy == 0 or np.linalg.cond(matrix) > _MAX_MATRIX_CONDITION:
        return f"matrix is singular (fx = {fx:g}, fy = {fy:g})"
    if fx < 0 or fy < 0:
        return f"matrix must have positive focal lengths (fx = {fx:g}, fy = {fy:g})"
    return None


def _checked_names(names: Sequence[str]) -> tuple[str, ...]:
    if isinstance(names, str):
        raise TypeError("camera names must be a sequence of strings, not one string")
    names = tuple(names)
    duplicates = _duplicates(names)
    if duplicates:
        raise ValueError(f"camera names repeat: {', '.join(duplicates)}")
    return names


def _missing_cameras_problem(missing: Sequence[str], available: Sequence[str]) -> str:
    quoted = ", ".join(f"'{name}'" for name in missing)
    noun = "camera" if len(missing) == 1 else "cameras"
    return f"calibration has no {noun} named {quoted} (it has {', '.join(available)})"


def _duplicates(names: Iterable[str]) -> list[str]:
    seen: set[str] = set()
    repeated: list[str] = []
    for name in names:
        if name in seen and name not in repeated:
            repeated.append(name)
        seen.add(name)
    return repeated


def _read_only(array: np.ndarray) -> np.ndarray:
    array = np.ascontiguousarray(array, dtype=np.float64)
    array.setflags(write=False)
    return array
