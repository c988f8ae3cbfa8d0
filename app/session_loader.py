"""Reading an open session's files into the arrays the views show, off the GUI thread.

A ten-minute session holds hundreds of megabytes of detections and results; reading and
sampling them takes seconds, which on the GUI thread would freeze the window. The application
runs :func:`load_arrays` in a worker process (:func:`app.jobs.loader_worker`). Its arrays do not
travel back through the worker's pipe (unpickling them there would block the GUI thread again):
each large array is saved as a ``.npy`` file in a scratch folder and the result holds its path;
:func:`adopt_arrays` maps the files into memory (copy-on-write, so the views may still edit
them), which costs nothing until a view touches a page, and removes the folder.

No Qt here: this module runs in the worker process.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.errors import InputError
from pipeline.core.metrics import motion_pressed_keys
from pipeline.core.progress import Progress
from pipeline.data.capture import Capture
from pipeline.data.fit_results import read_mesh_parameters
from pipeline.data.keypoints2d import CameraKeypoints, Keypoints2D, load_keypoints2d
from pipeline.data.overrides import DetectionKey
from pipeline.stages import STAGES

#: Arrays at least this large (bytes) go through a file, the rest through the pipe.
FILE_BYTES = 1 << 20


@dataclass(frozen=True)
class Motion:
    """Two-hand joints on the common timeline and where they came from.

    Attributes
    ----------
    joints
        ``(F, 2, 21, 3)`` float32 metres, NaN where missing.
    pressed
        ``(F, 88)`` bool: keys the motion presses (the contract's rule).
    stage
        The stage whose result this is.
    """

    joints: NDArray[np.float32]
    pressed: NDArray[np.bool_]
    stage: str


@dataclass
class SessionArrays:
    """What the views show of a session, read at once.

    Attributes
    ----------
    offsets
        The camera offsets the detections were sampled with (they are dropped on arrival when
        the user moved an offset meanwhile).
    keypoints, detections
        The 2D detections, on each camera's frames and on the common timeline (``None``
        without keypoints; ``keypoints_error`` says why).
    triangulation
        ``results/keypoints3d.npz`` (``None`` when missing or unreadable).
    rejections
        Its :class:`~pipeline.reconstruction.triangulation.RejectionFigures` over the detections.
    detection_rows
        The detections the RANSAC inspector lists
        (:class:`~pipeline.reconstruction.inspection.DetectionRows`), with the overrides the
        read was given.
    motion
        The most refined motion there is.
    mesh_parameters
        The hand model's parameters of that motion's result, for its meshes (``None``: none).
    fingering
        ``(NoteFingering, FingeringStatistics)`` of the motion at ``midi_offset_s``, or ``None``.
    warnings
        One line per file that could not be read.
    """

    offsets: dict[str, float]
    midi_offset_s: float
    keypoints: Keypoints2D | None = None
    keypoints_error: str | None = None
    detections: Any = None
    triangulation: Any = None
    rejections: Any = None
    detection_rows: Any = None
    motion: Motion | None = None
    mesh_parameters: dict[str, Any] | None = None
    fingering: tuple[Any, Any] | None = None
    warnings: list[str] = field(default_factory=list)


def load_arrays(
    capture: Capture,
    keypoints: bool,
    overrides: dict[DetectionKey, str],
    progress: Progress,
) -> SessionArrays:
    """Everything the views show of ``capture`` (its detections only when ``keypoints``; the
    inspector's list with the user's ``overrides``), with its large arrays written to files
    (see the module's docstring)."""
    session = capture.session
    arrays = SessionArrays(dict(session.sync.camera_offsets), session.sync.midi_offset_s)
    if keypoints:
        progress(0.05, "reading the 2D keypoints")
        _load_detections(capture, arrays)
    progress(0.5, "reading the triangulation")
    arrays.triangulation = _triangulation(capture, arrays.warnings)
    arrays.rejections = _rejections(capture, arrays)
    arrays.detection_rows = _detection_rows(capture, arrays, overrides)
    progress(0.7, "reading the motion")
    arrays.motion = load_motion(capture, arrays.warnings)
    if arrays.motion is not None:
        arrays.mesh_parameters = _mesh_parameters(capture, arrays.motion)
        progress(0.85, "reading the fingering")
        arrays.fingering = _fingering(capture, arrays.motion)
    progress(1.0, "loaded")
    return to_files(arrays, Path(tempfile.mkdtemp(prefix="furelise-load-")))


def _load_detections(capture: Capture, arrays: SessionArrays) -> None:
    from pipeline.reconstruction.triangulation import common_timeline_detections

    path = capture.session.keypoints2d_path
    if path is None:
        arrays.keypoints_error = "the session has no 2D keypoints yet (run Detect)"
        return
    try:
        arrays.keypoints = load_keypoints2d(path, capture.session.cameras)
        arrays.detections = common_timeline_detections(capture, arrays.keypoints)
    except InputError as error:
        arrays.keypoints, arrays.detections = None, None
        arrays.keypoints_error = str(error)
        arrays.warnings.append(str(error))


def _triangulation(capture: Capture, warnings: list[str]):
    from pipeline.reconstruction.triangulation import read_keypoints3d

    root = capture.session.root
    if not STAGES["triangulate"].result_path(root).is_file():
        return None
    try:
        return read_keypoints3d(root, capture.calibration)
    except InputError as error:
        warnings.append(str(error))
        return None


def _rejections(capture: Capture, arrays: SessionArrays):
    from pipeline.reconstruction.triangulation import rejection_figures

    result, detections = arrays.triangulation, arrays.detections
    if result is None or detections is None or result.inliers.shape[1] != detections.frame_count:
        return None
    return rejection_figures(result, detections, capture.session.cameras)


def _detection_rows(capture: Capture, arrays: SessionArrays, overrides: dict[DetectionKey, str]):
    from pipeline.reconstruction.inspection import list_detections
    from pipeline.reconstruction.triangulation import overrides_from_entries

    if arrays.rejections is None:  # no triangulation of these detections
        return None
    result, detections = arrays.triangulation, arrays.detections
    entries = [(*key, verdict) for key, verdict in overrides.items()]
    masks, _ = overrides_from_entries(entries, capture.session.cameras, detections.frame_count)
    rows = list_detections(
        detections.score > 0,
        result.inliers,
        result.reproj_error,
        detections.score,
        masks.force_in,
        masks.force_out,
    )
    return rows.with_worst_first()  # the inspector's first order, sorted here


def load_motion(capture: Capture, warnings: list[str]) -> Motion | None:
    """The most refined motion there is (the latest stage's result that holds joints)."""
    for stage in STAGES.motion_stages():
        path = stage.result_path(capture.session.root)
        if not path.is_file():
            continue
        try:
            with np.load(path, allow_pickle=False) as data:
                joints = np.asarray(data[stage.motion_key], dtype=np.float32)
        except (OSError, ValueError, KeyError, EOFError) as error:
            warnings.append(f"{path}: cannot be read ({error})")
            continue
        if joints.ndim == 4 and joints.shape[1:] == (2, 21, 3):
            return Motion(joints, motion_pressed_keys(joints), stage.name)
        warnings.append(f"{path}: joints of shape {joints.shape}, expected (F, 2, 21, 3)")
    return None


def _mesh_parameters(capture: Capture, motion: Motion) -> dict[str, NDArray] | None:
    """The hand model's parameters of the motion's result, when it holds them (else ``None``:
    the session data reads them itself and says why)."""
    if not STAGES[motion.stage].hand_model:
        return None
    try:
        return read_mesh_parameters(STAGES[motion.stage].result_path(capture.session.root))
    except (OSError, ValueError, KeyError, EOFError):
        return None


def _fingering(capture: Capture, motion: Motion):
    from pipeline.reconstruction.fingering import fingering_from_motion, fingering_statistics

    session, notes = capture.session, capture.performance.notes
    fingering = fingering_from_motion(motion.joints, notes, session.fps, session.sync.midi_offset_s)
    return fingering, fingering_statistics(fingering, notes)


# ----------------------------------------------------------------------------------------------
# Large arrays through files


@dataclass(frozen=True)
class _ArrayFile:
    path: str


def to_files(value: Any, folder: Path) -> Any:
    """``value`` with every large array inside it (dataclasses, mappings, sequences) replaced
    by a ``.npy`` file in ``folder``."""
    if isinstance(value, np.ndarray):
        if value.nbytes < FILE_BYTES:
            return value
        path = folder / f"{uuid.uuid4().hex}.npy"
        np.save(path, value, allow_pickle=False)
        return _ArrayFile(str(path))
    return _map(value, lambda item: to_files(item, folder))


def adopt_arrays(value: Any) -> Any:
    """``value`` from :func:`load_arrays` with its files mapped into memory and removed."""
    folders: set[Path] = set()

    def mapped(item: Any) -> Any:
        if isinstance(item, _ArrayFile):
            folders.add(Path(item.path).parent)
            return np.load(item.path, mmap_mode="c", allow_pickle=False)
        return _map(item, mapped)

    try:
        return mapped(value)
    finally:
        for folder in folders:  # a mapped file outlives its name on POSIX systems
            shutil.rmtree(folder, ignore_errors=True)


def discard_arrays(value: Any) -> None:
    """Remove the files of a :func:`load_arrays` result that will not be used."""
    folders: set[Path] = set()

    def note(item: Any) -> Any:
        if isinstance(item, _ArrayFile):
            folders.add(Path(item.path).parent)
            return item
        return _map(item, note)

    note(value)
    for folder in folders:
        shutil.rmtree(folder, ignore_errors=True)


def _map(value: Any, convert) -> Any:
    if isinstance(value, Keypoints2D):
        cameras = {name: convert(camera) for name, camera in value.items()}
        return Keypoints2D(cameras, path=value.path, warnings=value.warnings)
    if isinstance(value, CameraKeypoints):
        return CameraKeypoints(convert(value.xy), convert(value.score))
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        changes = {f.name: convert(getattr(value, f.name)) for f in dataclasses.fields(value)}
        return dataclasses.replace(value, **changes)
    if isinstance(value, dict):
        return {key: convert(item) for key, item in value.items()}
    if isinstance(value, list | tuple) and not hasattr(value, "_fields"):
        return type(value)(convert(item) for item in value)
    return value
