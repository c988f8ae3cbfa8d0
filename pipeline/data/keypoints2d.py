"""2D keypoints: ``keypoints2d.npz`` read, brought onto the common timeline, and written.

The contract's timeline: common frame ``f`` shows frame ``f + offset_c`` of camera ``c``'s video,
and offsets are generally fractional. Cameras see fingertips move at up to about 1 m/s, so half a
frame of misalignment (8 ms at 59.94 fps) would put a view 8 mm off; the keypoints are therefore
interpolated linearly between the two video frames that bracket ``f + offset_c``:

- both frames detected, within :data:`AGREE_PX` of each other, and neither a spike (farther than
  :data:`SPIKE_PX` from the midpoint of its own neighbouring frames): the linear interpolation of
  ``xy`` and of ``score``;
- both detected but farther apart, or one a spike: the nearer frame alone (interpolating would
  smear an outlier over its neighbour and hide half of its error);
- one frame detected: that frame (the nearest available detection);
- neither: nothing (NaN ``xy``, score 0).

Pixel limits are given at 1920 px image width and scaled with each camera's width. A value taken
from one frame alone is early or late; :func:`timing_uncertainty_px` says by how many pixels. A
detection is present where both coordinates are finite and the score is above 0 (the contract
writes 0 and NaN where nothing was detected).
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.npz_io import read_npz
from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.data.layout import KEYPOINTS2D_FILE
from pipeline.data.session import Session
from pipeline.data.video import probe_video

__all__ = [
    "AGREE_PX",
    "SPIKE_PX",
    "CameraKeypoints",
    "Keypoints2D",
    "common_frame_count",
    "keypoints_on_common_timeline",
    "load_keypoints2d",
    "timing_uncertainty_px",
]

#: Two neighbouring video frames whose detections of a joint lie farther apart than this (pixels
#: at 1920 px image width, scaled with the image) are not interpolated: the nearer one is taken.
#: Fingertips at 1 m/s move about 18 px per frame at 1920 px from a metre away: a larger gap is
#: more likely a detector's error than motion.
AGREE_PX = 24.0
#: A detection farther than this from the midpoint of its neighbouring frames' detections (pixels
#: at 1920 px width) is not interpolated with a neighbour: it is likely an outlier, and blending
#: would hide half of its error from the triangulation. True motion's own deviation from that
#: midpoint (its acceleration) stays below it in 98% of frames of the synthetic performances.
SPIKE_PX = 9.0
#: Fractional parts closer than this to a whole frame are treated as that frame.
_WHOLE_FRAME = 1e-6


class CameraKeypoints(NamedTuple):
    """One camera's detections on its own video frames.

    Attributes
    ----------
    xy
        ``(F_c, 2, 21, 2)`` float32 pixels in the distorted image; NaN where nothing was detected.
    score
        ``(F_c, 2, 21)`` float32 confidence in [0, 1]; 0 where nothing was detected.
    """

    xy: NDArray[np.float32]
    score: NDArray[np.float32]

    @property
    def frame_count(self) -> int:
        return int(self.xy.shape[0])


class Keypoints2D(Mapping[str, CameraKeypoints]):
    """The detections of a session's cameras, read from ``keypoints2d.npz``.

    A read-only mapping from camera name (in the session's order) to :class:`CameraKeypoints`.

    Attributes
    ----------
    path
        The file they were read from, or ``None``.
    warnings
        One line per oddity that does not stop reconstruction (a camera without any detection).
    """

    def __init__(
        self,
        cameras: Mapping[str, CameraKeypoints],
        *,
        path: str | os.PathLike[str] | None = None,
        warnings: Sequence[str] = (),
    ) -> None:
        self._cameras = dict(cameras)
        self.path = None if path is None else os.fspath(path)
        self.warnings = tuple(warnings)

    def __getitem__(self, camera: str) -> CameraKeypoints:
        return self._cameras[camera]

    def __iter__(self) -> Iterator[str]:
        return iter(self._cameras)

    def __len__(self) -> int:
        return len(self._cameras)

    def __repr__(self) -> str:
        frames = ", ".join(f"{c}: {k.frame_count}" for c, k in self._cameras.items())
        return f"Keypoints2D({{{frames}}} frames, path={self.path!r})"


# ----------------------------------------------------------------------------------------------
# Reading


def load_keypoints2d(path: str | os.PathLike[str], cameras: Sequence[str]) -> Keypoints2D:
    """Read and check ``keypoints2d.npz`` for the session's cameras.

    Parameters
    ----------
    path
        The file.
    cameras
        The session's camera names; the file must hold ``c/xy`` and ``c/score`` for each (other
        arrays are ignored).

    Returns
    -------
    The detections as read-only float32 arrays, in the order of ``cameras``. A camera whose
    detections are all missing is allowed and listed in :attr:`Keypoints2D.warnings`.

    Raises
    ------
    InputError
        Naming ``path`` and the array: a missing or unreadable file, a missing array, a wrong
        shape or type, ``xy`` and ``score`` with different frame counts, infinite coordinates or
        scores outside [0, 1] (NaN included).
    """
    arrays = _read_npz(path, cameras)
    result, warnings = {}, []
    for camera in cameras:
        xy, score = _checked_camera(path, camera, arrays[f"{camera}/xy"], arrays[f"{camera}/score"])
        xy.setflags(write=False)
        score.setflags(write=False)
        result[camera] = CameraKeypoints(xy, score)
        if not _present(xy, score).any():
            warnings.append(f"{os.fspath(path)}: camera '{camera}' has no detections at all")
    return Keypoints2D(result, path=path, warnings=warnings)


def _read_npz(path: str | os.PathLike[str], cameras: Sequence[str]) -> dict[str, np.ndarray]:
    wanted = [f"{camera}/{key}" for camera in cameras for key in ("xy", "score")]
    file = Path(path)
    if not file.exists():
        raise InputError(path, "keypoints file not found")
    arrays = read_npz(file)
    missing = [key for key in wanted if key not in arrays]
    if missing:
        camera = missing[0].split("/")[0]
        raise InputError(path, f"has no '{missing[0]}' array (the session lists camera '{camera}')")
    return {key: arrays[key] for key in wanted}


def _checked_camera(path, camera: str, xy: np.ndarray, score: np.ndarray):
    xy_key, score_key = f"{camera}/xy", f"{camera}/score"
    for key, array in ((xy_key, xy), (score_key, score)):
        if not (np.issubdtype(array.dtype, np.floating) or np.issubdtype(array.dtype, np.integer)):
            raise InputError(path, f"'{key}' must hold numbers, not {array.dtype}")
    if xy.ndim != 4 or xy.shape[1:] != (HANDS, JOINTS, 2):
        raise InputError(path, f"'{xy_key}' must have shape (frames, 2, 21, 2), not {xy.shape}")
    if score.ndim != 3 or score.shape[1:] != (HANDS, JOINTS):
        raise InputError(path, f"'{score_key}' must have shape (frames, 2, 21), not {score.shape}")
    if xy.shape[0] != score.shape[0]:
        raise InputError(
            path, f"'{xy_key}' has {xy.shape[0]} frames but '{score_key}' has {score.shape[0]}"
        )
    xy = xy.astype(np.float32)
    score = score.astype(np.float32)
    if np.isinf(xy).any():
        raise InputError(path, f"'{xy_key}' holds infinite coordinates (missing ones are NaN)")
    outside = ~((score >= 0.0) & (score <= 1.0))
    if outside.any():
        value = float(score[outside][0])
        raise InputError(path, f"'{score_key}' must lie in [0, 1] (found {value:g})")
    return xy, score


def _present(xy: np.ndarray, score: np.ndarray) -> NDArray[np.bool_]:
    """``(..., 2, 21)`` True where a joint was detected: finite ``xy`` and a score above 0."""
    return np.isfinite(xy).all(axis=-1) & (score > 0)


def common_frame_count_quick(session: Session) -> int:
    """:func:`common_frame_count` without reading the keypoints: the reference camera's video
    frames, or the length its keypoints' array header gives (0 without either).

    Raises
    ------
    InputError
        The reference video or the keypoints file cannot be read.
    """
    import zipfile

    reference = session.cameras[0]
    video = session.video_path(reference)
    if video is not None:
        return probe_video(video).frame_count
    path = session.keypoints2d_path
    if path is None or not path.is_file():
        return 0
    try:
        with zipfile.ZipFile(path) as archive, archive.open(f"{reference}/score.npy") as member:
            major, _ = np.lib.format.read_magic(member)
            header = (
                np.lib.format.read_array_header_1_0
                if major == 1
                else np.lib.format.read_array_header_2_0
            )
            shape = header(member)[0]
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as error:
        raise InputError(path, f"cannot be read ({error})") from None
    return int(shape[0]) if shape else 0


def common_frame_count(session: Session, keypoints: Mapping[str, CameraKeypoints]) -> int:
    """Frames of the common timeline: the reference camera's video frames, as the contract says.

    The reference camera (``session.cameras[0]``) fixes it: its video's frame count when the
    session has its video, else the number of frames of its keypoints.

    Raises
    ------
    InputError
        From :func:`pipeline.data.video.probe_video` when the reference video cannot be read.
    """
    reference = session.cameras[0]
    video = session.video_path(reference)
    if video is not None:
        return probe_video(video).frame_count
    return keypoints[reference].frame_count


def trim_to_videos(
    session: Session, keypoints: Keypoints2D, image_sizes: Mapping[str, tuple[int, int]]
) -> Keypoints2D:
    """The detections with each camera cut to its video's length, the mismatch reported.

    ``image_sizes`` are the calibration's ``(width, height)`` per camera; a video of another size
    is refused (its pixels are not the calibration's).

    Detections computed from a video have one frame per video frame. More frames than the video
    means they belong to another (or a cut) video: those past its end are dropped, and one line
    in ``warnings`` says so; fewer frames is reported too (the rest of the video is treated as
    having no detections).

    Raises
    ------
    InputError
        A video of another size than its calibration, or one that cannot be read.
    """
    cameras, warnings = {}, list(keypoints.warnings)
    for camera, own in keypoints.items():
        video = session.video_path(camera)
        info = None if video is None else probe_video(video)
        count = None if info is None else info.frame_count
        expected = image_sizes.get(camera)
        if info is not None and expected is not None and tuple(info.size) != tuple(expected):
            raise InputError(
                video,
                f"is {info.size[0]}x{info.size[1]} but {session.calibration} gives {camera} "
                f"{expected[0]}x{expected[1]}: the calibration does not belong to this video",
            )
        if count is not None and count != own.frame_count:
            name = Path(keypoints.path or KEYPOINTS2D_FILE).name
            longer = own.frame_count > count
            fate = "after that are not used" if longer else "stop before its end"
            warnings.append(
                f"{video}: {count} frames, but {name} has {own.frame_count} for {camera}: "
                f"its detections {fate}"
            )
            if longer:
                own = CameraKeypoints(own.xy[:count], own.score[:count])
        cameras[camera] = own
    return Keypoints2D(cameras, path=keypoints.path, warnings=warnings)


# ----------------------------------------------------------------------------------------------
# Resampling onto the common timeline


def keypoints_on_common_timeline(
    keypoints2d: Mapping[str, tuple[np.ndarray, np.ndarray]],
    cameras: Sequence[str],
    offsets: Mapping[str, float],
    frame_count: int,
    *,
    image_widths: Mapping[str, int] | None = None,
    agree_px: float = AGREE_PX,
    spike_px: float = SPIKE_PX,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Sample every camera's detections at the common frames ``0 .. frame_count - 1``.

    Parameters
    ----------
    keypoints2d
        Camera name -> ``(xy (F_c, 2, 21, 2) pixels, score (F_c, 2, 21))`` on that camera's own
        video frames.
    cameras
        The session's camera order (the first axis of the results).
    offsets
        Camera name -> video frame shown at common frame 0 (frames, may be fractional).
    frame_count
        Frames of the common timeline.
    image_widths
        Camera name -> image width in pixels, to scale ``agree_px`` and ``spike_px`` (given at
        1920 px); without it they are used as they are.
    agree_px, spike_px
        Two neighbouring frames are interpolated only when their detections lie within
        ``agree_px`` of each other and neither lies farther than ``spike_px`` from the midpoint
        of its own neighbours; otherwise the nearer frame is taken (pixels at 1920 px width, see
        :data:`AGREE_PX` and :data:`SPIKE_PX`).

    Returns
    -------
    xy
        ``(C, F, 2, 21, 2)`` float64 pixels (distorted image); NaN where nothing was detected.
    score
        ``(C, F, 2, 21)`` float64 confidence in [0, 1]; 0 where nothing was detected.
    source
        ``(C, F, 2, 21)`` float64: the (fractional) video frame each value was taken at (the
        interpolated frame, or the whole frame used alone); NaN where nothing was detected.
    """
    frame_count = int(frame_count)
    shape = (len(cameras), frame_count, HANDS, JOINTS)
    xy = np.full((*shape, 2), np.nan)
    score = np.zeros(shape)
    source = np.full(shape, np.nan)
    for c, camera in enumerate(cameras):
        camera_xy, camera_score = keypoints2d[camera]
        scale = 1.0 if image_widths is None else image_widths[camera] / 1920.0
        xy[c], score[c], source[c] = _camera_on_common_timeline(
            np.asarray(camera_xy, dtype=np.float64),
            np.asarray(camera_score, dtype=np.float64),
            float(offsets[camera]),
            frame_count,
            agree_px * scale,
            spike_px * scale,
        )
    return xy, score, source


def _camera_on_common_timeline(
    xy: NDArray[np.float64],
    score: NDArray[np.float64],
    offset: float,
    frame_count: int,
    agree_px: float,
    spike_px: float,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One camera: ``(F, 2, 21, 2)`` xy, ``(F, 2, 21)`` score and source frame."""
    video_frames = np.arange(frame_count, dtype=np.float64) + offset
    lower = np.floor(video_frames)
    weight = video_frames - lower
    weight[weight < _WHOLE_FRAME] = 0.0
    near_upper = weight > 1.0 - _WHOLE_FRAME
    lower[near_upper] += 1.0
    weight[near_upper] = 0.0
    lower_index = lower.astype(np.int64)
    xy = np.where(_present(xy, score)[..., None], xy, np.nan)
    spiky = _spikes(xy) > spike_px  # False where a neighbour is missing
    lo_xy, lo_score, lo_ok, lo_spiky = _frames_or_missing(xy, score, spiky, lower_index)
    hi_xy, hi_score, hi_ok, hi_spiky = _frames_or_missing(xy, score, spiky, lower_index + 1)
    w = weight[:, None, None]
    hi_ok &= w > 0  # a whole frame needs only its own detection
    step = hi_xy - lo_xy
    gap = np.hypot(step[..., 0], step[..., 1])
    with np.errstate(invalid="ignore"):
        blend = lo_ok & hi_ok & (gap <= agree_px) & ~lo_spiky & ~hi_spiky
    take_hi = hi_ok & ~blend & (~lo_ok | (w > 0.5))
    found = lo_ok | take_hi  # the lower frame alone, the upper alone, or the two blended
    # Whole expressions rather than masked assignments: those are slow on arrays this large.
    step *= w[..., None]
    out_xy = np.where(blend[..., None], lo_xy + step, np.where(take_hi[..., None], hi_xy, lo_xy))
    out_xy = np.where(found[..., None], out_xy, np.nan)
    blended = lo_score + w * (hi_score - lo_score)
    out_score = np.where(blend, blended, np.where(take_hi, hi_score, lo_score))
    out_score = np.where(found, out_score, 0.0)
    share = np.where(blend, w, take_hi.astype(np.float64))  # of the upper frame
    out_source = np.where(found, lower[:, None, None] + share, np.nan)
    return out_xy, out_score, out_source


def _spikes(xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(F_c, 2, 21)`` distance of each detection from the midpoint of its two neighbouring
    frames' detections (pixels); NaN where either neighbour (or itself) is missing."""
    spikes = np.full(xy.shape[:-1], np.nan)
    if len(xy) >= 3:
        # In place and with hypot: temporaries of a long session cost more than the arithmetic.
        off_midpoint = xy[:-2] + xy[2:]
        off_midpoint *= 0.5
        off_midpoint -= xy[1:-1]
        spikes[1:-1] = np.hypot(off_midpoint[..., 0], off_midpoint[..., 1])
    return spikes


def _frames_or_missing(xy, score, spiky, frames: NDArray[np.int64]):
    """Detections at video ``frames`` (F,), missing where a frame lies outside the video."""
    if len(xy) == 0:
        shape = (len(frames), HANDS, JOINTS)
        nothing = np.zeros(shape, dtype=bool)
        return np.full((*shape, 2), np.nan), np.zeros(shape), nothing, nothing
    inside = (frames >= 0) & (frames < len(xy))
    safe = np.clip(frames, 0, len(xy) - 1)
    picked_xy, picked_score = xy[safe], score[safe]
    ok = _present(picked_xy, picked_score) & inside[:, None, None]
    return picked_xy, picked_score, ok, spiky[safe]


def timing_uncertainty_px(
    keypoints2d: Mapping[str, tuple[np.ndarray, np.ndarray]],
    cameras: Sequence[str],
    offsets: Mapping[str, float],
    source: NDArray[np.float64],
) -> NDArray[np.float64]:
    """How far (pixels) each resampled detection may be off for being taken at another instant.

    A detection taken from a whole frame alone (not interpolated) shows the joint
    ``|source - (f + offset)|`` frames early or late; times the joint's image speed there, that
    is its timing error. The speed is estimated from the camera's own track around the frame
    used, without the frame itself, and robustly to one outlier next to it: the smaller of
    ``|x[s+1] - x[s-1]| / 2`` and ``|x[s+2] - x[s-2]| / 4``.

    Parameters
    ----------
    keypoints2d, cameras, offsets
        As for :func:`keypoints_on_common_timeline`.
    source
        ``(C, F, 2, 21)`` its third result.

    Returns
    -------
    ``(C, F, 2, 21)`` pixels; 0 for interpolated detections and where the speed is unknown,
    NaN where there is no detection.
    """
    frame_count = source.shape[1]
    result = np.full(source.shape, np.nan)
    for c, camera in enumerate(cameras):
        camera_xy, camera_score = keypoints2d[camera]
        xy = np.asarray(camera_xy, dtype=np.float64)
        xy = np.where(_present(xy, np.asarray(camera_score))[..., None], xy, np.nan)
        speed = _track_speed(xy)
        late = source[c] - (np.arange(frame_count)[:, None, None] + float(offsets[camera]))
        frame = np.floor(np.nan_to_num(source[c]) + 0.5).astype(np.int64)
        frame = np.clip(frame, 0, max(len(xy) - 1, 0))
        hands, joints = np.meshgrid(np.arange(HANDS), np.arange(JOINTS), indexing="ij")
        at = speed[frame, hands, joints] if len(xy) else np.zeros(frame.shape)
        result[c] = np.abs(late) * np.nan_to_num(at)
    return result


def _track_speed(xy: NDArray[np.float64]) -> NDArray[np.float64]:
    """``(F_c, 2, 21)`` image speed (pixels per frame) around each frame, without the frame
    itself: the smaller of the central differences over 2 and 4 frames; NaN where unknown."""
    frames = len(xy)
    estimates = np.full((2, *xy.shape[:-1]), np.nan)
    for row, step in enumerate((1, 2)):
        if frames > 2 * step:
            difference = xy[2 * step :] - xy[: -2 * step]
            distance = np.hypot(difference[..., 0], difference[..., 1])
            estimates[row, step:-step] = distance / (2 * step)
    with np.errstate(invalid="ignore"):
        both = np.fmin(estimates[0], estimates[1])
    return both


# ----------------------------------------------------------------------------------------------
# Writing


def write_keypoints2d(
    path: str | os.PathLike[str],
    arrays: Mapping[str, tuple[np.ndarray, np.ndarray]],
    cameras: Sequence[str],
) -> Path:
    """Write the contract's ``keypoints2d.npz`` atomically.

    Parameters
    ----------
    path
        The file to create or replace; its folder must exist.
    arrays
        camera -> ``(xy (F_c, 2, 21, 2) px, score (F_c, 2, 21))``.
    cameras
        The session's camera order; every one must be in ``arrays`` and no other.

    Stored as float32 ``c/xy`` and ``c/score``. Joints with a score of 0 (or not above it), or
    with a non-finite coordinate, are stored as NaN xy and score 0.

    Raises
    ------
    ValueError
        A camera missing or extra, arrays of the wrong shapes, or scores outside [0, 1].
    """
    missing = [c for c in cameras if c not in arrays]
    extra = [c for c in arrays if c not in cameras]
    if missing or extra:
        raise ValueError(f"keypoints for cameras {missing} missing, {extra} not in the session")
    content = {}
    for camera in cameras:
        xy, score = _contract_arrays(camera, *arrays[camera])
        content[f"{camera}/xy"] = xy
        content[f"{camera}/score"] = score
    path = Path(path)
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez_compressed(tmp, **content)
    return path


def merge_keypoints2d(
    session: Session, arrays: Mapping[str, tuple[np.ndarray, np.ndarray]]
) -> Path:
    """Write ``arrays`` into the session's ``keypoints2d.npz``, keeping the other cameras'.

    Parameters
    ----------
    session
        The session; its ``keypoints2d`` file, or ``keypoints2d.npz`` in its folder when it
        names none (:func:`name_keypoints2d` then names it in ``session.json``).
    arrays
        camera -> ``(xy (F_c, 2, 21, 2) px, score (F_c, 2, 21))`` for some of its cameras.

    Returns
    -------
    The file written (atomically).

    Raises
    ------
    InputError
        When a camera would be left without keypoints (a new file needs every camera), or the
        existing file does not fit the session.
    """
    target = session.keypoints2d_path or session.root / KEYPOINTS2D_FILE
    merged = {}
    if target.is_file():
        old = load_keypoints2d(target, session.cameras)
        merged = {camera: (kp.xy, kp.score) for camera, kp in old.items()}
    merged.update(arrays)
    missing = [camera for camera in session.cameras if camera not in merged]
    if missing:
        raise InputError(target, f"no keypoints for {', '.join(missing)} yet: give every camera")
    return write_keypoints2d(target, merged, session.cameras)


def _contract_arrays(camera: str, xy: np.ndarray, score: np.ndarray):
    xy = np.array(xy, dtype=np.float32)
    score = np.array(score, dtype=np.float32)
    if xy.ndim != 4 or xy.shape[1:] != (HANDS, JOINTS, 2) or score.shape != xy.shape[:3]:
        raise ValueError(
            f"camera {camera!r}: xy must be (F, 2, 21, 2) and score (F, 2, 21), "
            f"got {xy.shape} and {score.shape}"
        )
    if np.isnan(score).any() or (score < 0).any() or (score > 1).any():
        raise ValueError(f"camera {camera!r}: scores must lie in [0, 1]")
    missing = ~np.isfinite(xy).all(axis=-1) | (score <= 0)
    xy[missing] = np.nan
    score[missing] = 0.0
    return xy, score


def name_keypoints2d(session_root: str | os.PathLike[str], name: str = KEYPOINTS2D_FILE) -> bool:
    """Name ``name`` as the session's 2D keypoints in its ``session.json``, changing nothing
    else of the file (read again here); ``False`` when it names a file already."""
    from pipeline.data.session import load_session, save_session

    saved = load_session(session_root)
    if saved.keypoints2d is not None:
        return False
    saved.keypoints2d = name
    save_session(saved)
    return True
