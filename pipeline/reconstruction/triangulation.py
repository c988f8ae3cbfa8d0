"""Triangulation: 3D joints from the cameras' 2D detections, robust to gross errors.

Every joint of every common frame is triangulated from the cameras that detected it, by a RANSAC
over the views that is vectorized over all frames and joints at once (numpy, float32 element-wise
work, float64 3x3 solves):

1. **Undistortion.** Every detection is undistorted once, by Newton's method on OpenCV's lens
   model (the model of :meth:`Camera.undistort_points`, to 1e-4 px), which also gives the lens'
   local scale so that errors in normalized coordinates convert to distorted-image pixels.
2. **All views.** A weighted linear (DLT) fit of all views, refitted once with each view's rows
   scaled by focal length over depth so that the algebraic error is the pixel error. Where every
   view reprojects within 0.7 of its threshold (most points) this is the answer.
3. **Pair hypotheses** for the other points. With C cameras there are only C(C-1)/2 pairs (10 for
   five cameras), so every pair is tried rather than a random sample: each gives a point by
   two-view DLT. Each hypothesis is scored by the number of views it reprojects into within their
   thresholds, then by the sum of their squared errors relative to the thresholds; the best one
   per point wins. Its inliers are refitted (weighted DLT), the inliers are recomputed against the
   refit, and refitted once more.
4. **Overrides.** A person's verdicts while curating: an "out" detection is removed before
   anything else; an "in" detection is added to the final inlier set, and the point refitted with
   it, even where RANSAC rejected it (a forced-in detection still needs a point: with fewer than
   ``min_views`` inliers in all there is none).
5. **Two hands.** Before anything else, each camera's whole-hand detections are given to the
   hands they show (:mod:`pipeline.reconstruction.hand_identity`: a detector's left/right labels
   are wrong in some views and frames), and a camera-frame whose joints are still mostly
   outliers after the solve is judged again against the hands triangulated from all views.
   Two wrong detections that agree (in two views of four, say) make a point that
   RANSAC cannot tell from the right one. Two kinds are caught afterwards: a joint that landed on
   the other hand's same joint (the detector gave it to the wrong hand) is solved again without
   the detections the hands share, which then go back to the hand they fit; and a joint farther
   than 0.2 m from the median of its hand's joints is solved again from hypotheses within reach.
6. Points with fewer than ``min_views`` inliers are not triangulated (NaN, no inliers). The
   reprojection error of every detection, inlier or not, is measured against the final point in
   the distorted image.

Where the session's detector has a profile (:mod:`pipeline.data.detector_sources`), the points
the detections agree on (the detector's landmarks) are moved to the hand model's joints
(:mod:`pipeline.reconstruction.landmarks`); the landmarks are kept beside them.

Thresholds (see ``docs/triangulation.md`` for how they were chosen): a detection of score ``s`` is
an inlier when its reprojection error is below ``threshold * (1 + widening * (1 - s))``, widened
further (in quadrature) by its timing uncertainty
(:func:`pipeline.data.keypoints2d.timing_uncertainty_px`).
By default ``threshold`` is 10.5 px at 1920 px image width, raised where the data is noisier
(:data:`NOISE_THRESHOLD_FACTOR`). Fits weight a view by ``s ** score_power``, lowered by the same
timing uncertainty.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.npz_io import read_npz
from pipeline.core.progress import Progress, no_progress
from pipeline.core.skeleton import HANDS, JOINTS
from pipeline.data.calibration import UNDISTORT_TOLERANCE_PX, Calibration
from pipeline.data.capture import Capture
from pipeline.data.detector_profile import DetectorProfile
from pipeline.data.detector_sources import session_profile
from pipeline.data.keypoints2d import (
    CameraKeypoints,
    Keypoints2D,
    common_frame_count,
    keypoints_on_common_timeline,
    timing_uncertainty_px,
    trim_to_videos,
)
from pipeline.data.layout import KEYPOINTS3D_FILE, results_file
from pipeline.data.overrides import Verdict, checked_entries, session_entries
from pipeline.data.session import Session
from pipeline.reconstruction.hand_identity import settle_hand_identities

__all__ = [
    "DEFAULT_SCORE_WIDENING",
    "DEFAULT_THRESHOLD_PX_AT_1920",
    "NOISE_THRESHOLD_FACTOR",
    "DetectionOverrides",
    "TriangulationResult",
    "auto_threshold_px",
    "overrides_from_entries",
    "overrides_from_session",
    "run_triangulation",
    "triangulate",
    "write_keypoints3d",
]

#: The RANSAC threshold of a fully confident detection that ``threshold_px=None`` uses, pixels at
#: 1920 px image width (scaled with each camera's width); see ``docs/triangulation.md``.
DEFAULT_THRESHOLD_PX_AT_1920 = 10.5
#: With ``threshold_px=None`` each camera's threshold is at least this times the median
#: reprojection error of its detections (all of them, outliers included) in a first pass over a
#: sample of the frames: the threshold follows the data where it is noisier than the default
#: assumes (for Gaussian noise, 3.8 median errors are about 4.5 standard deviations).
NOISE_THRESHOLD_FACTOR = 3.8
#: Frames the noise is sampled from (evenly spread).
_NOISE_SAMPLE_FRAMES = 128
#: How much wider the threshold of a detection is the less confident it is: a detection of score
#: ``s`` gets ``threshold * (1 + widening * (1 - s))``.
DEFAULT_SCORE_WIDENING = 1.5
#: Points per vectorized block: large enough to amortize numpy's per-call cost, small enough for
#: a block's arrays to stay in the processor's cache.
_BLOCK_POINTS = 8192
#: The all-view fit is taken as it is (without trying pairs) where every view reprojects within
#: this share of its threshold: a fit of all views absorbs part of an outlier's error.
_CLEAR_AGREEMENT = 0.7
#: The same joint of the two hands closer than this (metres) is taken for a detector's mix-up.
_SAME_SPOT_M = 0.015
#: The farthest a joint may lie from the median of its hand's joints (metres): 0.14 m in the
#: synthetic performances (a thumb tip, hand stretched), with room for larger hands.
_HAND_REACH_M = 0.2
#: A hand needs this many triangulated joints for its median to anchor the others.
_ANCHOR_JOINTS = 8
#: Newton steps of the undistortion (see :class:`_Rig`).
_NEWTON_STEPS = 3
#: The solver's working precision: float32 halves the memory traffic of the element-wise work,
#: which bounds its speed; its rounding (about 1e-4 px, 1e-6 m) is far below detector noise.
_REAL = np.float32
#: A 3x3 normal matrix whose determinant is below this times its trace cubed is singular: float32
#: rounding leaves about 1e-7 in that of a rank-2 one; two views 1 degree apart give 1e-5.
_SINGULAR = 1e-6
_UNDISTORT_TOLERANCE2 = UNDISTORT_TOLERANCE_PX**2
#: A camera's hand detection is judged by the median pixel distance of its joints to each
#: triangulated hand's projection, in units of the camera's threshold: it belongs to the other
#: hand when it lies within this many thresholds of that hand...
_IDENTITY_GATE = 2.0
#: ... and its own hand's distance is more than this many times the other's (or unknown).
_IDENTITY_MARGIN = 2.0
#: A detection is judged on at least this many joints that both it and the hand have.
_IDENTITY_JOINTS = 6
#: Rounds of judging and solving again: a corrected view can give a hand the point it lacked.
_IDENTITY_ROUNDS = 2


# ----------------------------------------------------------------------------------------------
# Results and overrides


@dataclass(frozen=True)
class TriangulationResult:
    """What the triangulation stage computes (``results/keypoints3d.npz`` and more).

    Attributes
    ----------
    xyz
        ``(F, 2, 21, 3)`` float32 joints on the common timeline, metres; NaN where not
        triangulated.
    inliers
        ``(C, F, 2, 21)`` bool: the detections the joint was computed from (none where it was
        not triangulated).
    reproj_error
        ``(C, F, 2, 21)`` float32 pixels between each detection and the projection of the final
        point in the distorted image; NaN where there was no detection or no point.
    threshold_px
        ``(C,)`` the threshold of a fully confident detection in each camera, pixels.
    cameras
        The camera order of the per-camera axes.
    parameters
        The settings it ran with (for the stage record).
    summary
        Figures for the stage record and the user (see :func:`triangulate`).
    warnings
        Lines about the input that did not stop the stage.
    detection_hands
        ``(C, F, 2)`` int8: the hand each detected hand of that camera and frame was given to
        (its own index; the other where the detector's labels were swapped; -1 where it was set
        aside as the other hand found twice); ``None``: every detection to its own hand.
        ``inliers`` and ``reproj_error`` are the detections' as detected: those of a detection
        given to the other hand are against that hand's point.
    landmarks
        ``(F, 2, 21, 3)`` float32 metres: the points the detections agree on, where a detector
        profile moved them to the hand model's joints (``xyz``); ``None``: ``xyz`` are those
        points. Reprojections (``reproj_error``) are the landmarks'.
    """

    xyz: NDArray[np.float32]
    inliers: NDArray[np.bool_]
    reproj_error: NDArray[np.float32]
    threshold_px: NDArray[np.float64]
    cameras: tuple[str, ...]
    parameters: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    detection_hands: NDArray[np.int8] | None = None
    landmarks: NDArray[np.float32] | None = None

    @property
    def seen_points(self) -> NDArray[np.float32]:
        """``(F, 2, 21, 3)`` the points the detections reproject against: the landmarks."""
        return self.xyz if self.landmarks is None else self.landmarks

    def with_joints_of(
        self, profile: DetectorProfile | None, held: NDArray[np.bool_] | None = None
    ) -> TriangulationResult:
        """This result with ``xyz`` moved from the detector's landmarks to the hand model's
        joints as ``profile`` places them (:mod:`pipeline.reconstruction.landmarks`); the
        fingertips pressing the keys ``held`` (F, 88) by the MIDI take the pressing offsets."""
        if profile is None:
            return self
        from pipeline.reconstruction.landmarks import landmarks_to_joints, pressing_fingertips

        points = self.seen_points
        pressing = None if held is None else pressing_fingertips(points, held)
        summary = self.summary | {"detector_profile": profile.detector}
        joints = landmarks_to_joints(points, profile, pressing)
        return replace(self, xyz=joints, landmarks=points, summary=summary)

    def summary_lines(self) -> list[str]:
        """What the stage did, for a terminal: the shares triangulated and kept, the warnings."""
        detected = np.isfinite(self.reproj_error)
        inlier_error = np.where(self.inliers, self.reproj_error, np.nan)
        median = np.nanmedian(inlier_error) if np.isfinite(inlier_error).any() else np.nan
        used = self.inliers[detected].mean() if detected.any() else 0.0
        return [
            f"{np.isfinite(self.xyz[..., 0]).mean():.1%} of joints triangulated, "
            f"{used:.1%} of detections used as inliers, median "
            f"reprojection error {median:.2f} px",
            *self.warnings,
        ]


@dataclass(frozen=True)
class DetectionOverrides:
    """A person's verdicts on single detections, on the common timeline.

    Attributes
    ----------
    force_in
        ``(C, F, 2, 21)`` bool: use this detection even where RANSAC rejects it.
    force_out
        ``(C, F, 2, 21)`` bool: never use this detection.
    """

    force_in: NDArray[np.bool_]
    force_out: NDArray[np.bool_]

    @classmethod
    def none(cls, cameras: int, frames: int) -> DetectionOverrides:
        """No overrides for ``cameras`` cameras and ``frames`` common frames."""
        shape = (cameras, frames, HANDS, JOINTS)
        return cls(np.zeros(shape, dtype=bool), np.zeros(shape, dtype=bool))


def overrides_from_entries(
    entries: Iterable[Sequence[Any]],
    cameras: Sequence[str],
    frame_count: int,
    *,
    source: str | os.PathLike[str] | None = None,
) -> tuple[DetectionOverrides, list[str]]:
    """Build :class:`DetectionOverrides` from ``(camera, frame, hand, joint, "in" | "out")``.

    ``frame`` is a common frame. A later entry for the same detection replaces an earlier one.

    Returns
    -------
    overrides
        The masks.
    warnings
        One line per entry whose frame lies outside the timeline (it is ignored: the timeline
        may have changed since the verdict was given).

    Raises
    ------
    InputError
        Naming ``source`` for a malformed entry (:func:`pipeline.data.overrides.checked_entry`).
    """
    cameras = list(cameras)
    overrides = DetectionOverrides.none(len(cameras), frame_count)
    warnings = []
    for number, (key, verdict) in enumerate(checked_entries(entries, cameras, source)):
        camera, frame, hand, joint = key
        if not 0 <= frame < frame_count:
            warnings.append(
                f"override {number} ({camera}, frame {frame}) lies outside the {frame_count} "
                "frames of the timeline; ignored"
            )
            continue
        index = (cameras.index(camera), frame, hand, joint)
        overrides.force_in[index] = verdict == Verdict.IN
        overrides.force_out[index] = verdict == Verdict.OUT
    return overrides, warnings


def overrides_from_session(
    session: Session, frame_count: int
) -> tuple[DetectionOverrides, list[str]]:
    """The overrides kept in ``session.json`` (:mod:`pipeline.data.overrides`) as masks.

    Raises
    ------
    InputError
        Naming ``session.json`` when the value is malformed.
    """
    entries = session_entries(session)
    return overrides_from_entries(entries, session.cameras, frame_count, source=session.json_path)


def auto_threshold_px(image_widths: Sequence[int]) -> NDArray[np.float64]:
    """``(C,)`` the default threshold of a fully confident detection in each camera, pixels.

    :data:`DEFAULT_THRESHOLD_PX_AT_1920` scaled by each camera's image width over 1920 px.
    """
    return DEFAULT_THRESHOLD_PX_AT_1920 * np.asarray(image_widths, dtype=np.float64) / 1920.0


# ----------------------------------------------------------------------------------------------
# The stage


@dataclass(frozen=True)
class TimelineDetections:
    """A session's detections sampled on the common timeline (what triangulation reads).

    Attributes
    ----------
    xy
        ``(C, F, 2, 21, 2)`` distorted pixels; NaN where nothing was detected.
    score
        ``(C, F, 2, 21)`` confidence in [0, 1]; 0 where nothing was detected.
    uncertainty_px
        ``(C, F, 2, 21)`` extra uncertainty from sampling between video frames (pixels).
    offsets
        Camera name -> the sync offset (frames) each camera was sampled with (``None``: not
        told); lets a later sampling keep the cameras whose offset did not move.
    """

    xy: NDArray[np.float64]
    score: NDArray[np.float64]
    uncertainty_px: NDArray[np.float64]
    offsets: dict[str, float] | None = None

    @property
    def frame_count(self) -> int:
        return int(self.xy.shape[1])


def common_timeline_detections(
    capture: Capture,
    keypoints: Mapping[str, CameraKeypoints],
    earlier: TimelineDetections | None = None,
) -> TimelineDetections:
    """The session's 2D detections on its common timeline with its current sync offsets.

    ``earlier``, the same keypoints sampled before with other offsets, gives the cameras whose
    offset did not move as they are: moving one camera's offset samples that camera alone (a
    tenth of a ten-minute session's 2.7 s).
    """
    session, calibration = capture.session, capture.calibration
    cameras = list(session.cameras)
    frame_count = common_frame_count(session, keypoints)
    offsets = {camera: float(session.sync.camera_offsets[camera]) for camera in cameras}
    usable = (
        earlier is not None
        and earlier.offsets is not None
        and earlier.xy.shape[:2] == (len(cameras), frame_count)
    )
    moved = [c for c in cameras if not usable or earlier.offsets.get(c) != offsets[c]]
    if not moved:
        return earlier
    chosen = {camera: keypoints[camera] for camera in moved}
    xy, score, source = keypoints_on_common_timeline(
        chosen,
        moved,
        offsets,
        frame_count,
        image_widths={camera.name: camera.size[0] for camera in calibration},
    )
    uncertainty = timing_uncertainty_px(chosen, moved, offsets, source)
    if not usable:
        return TimelineDetections(xy, score, uncertainty, offsets)
    rows = [cameras.index(camera) for camera in moved]
    arrays = []
    for before, now in (
        (earlier.xy, xy),
        (earlier.score, score),
        (earlier.uncertainty_px, uncertainty),
    ):
        kept = np.array(before)  # a copy: the earlier detections stay as they were
        kept[rows] = now
        arrays.append(kept)
    return TimelineDetections(*arrays, offsets)


@dataclass(frozen=True)
class RejectionFigures:
    """What RANSAC made of the detections, for the quality views.

    Attributes
    ----------
    inlier_errors_px
        ``(n,)`` the reprojection errors of the detections it used (finite ones), pixels.
    threshold_px
        The median over the cameras of a fully confident detection's threshold (``None``
        without cameras).
    rates
        Camera -> the share of its detections it rejected (``None``: it has none).
    per_frame
        ``(F,)`` int: detections rejected in each common frame.
    """

    inlier_errors_px: NDArray[np.float32]
    threshold_px: float | None
    rates: dict[str, float | None]
    per_frame: NDArray[np.int64]


def rejection_figures(
    result: TriangulationResult, detections: TimelineDetections, cameras: Sequence[str]
) -> RejectionFigures:
    """The figures of ``result`` over ``detections`` (the cameras in the arrays' order)."""
    detected = detections.score > 0
    used = np.asarray(result.inliers) & detected
    errors = np.asarray(result.reproj_error)[used]
    rejected = detected & ~np.asarray(result.inliers)
    counts, rejected_counts = detected.sum(axis=(1, 2, 3)), rejected.sum(axis=(1, 2, 3))
    rates = {
        camera: (float(rejected_counts[c] / counts[c]) if counts[c] else None)
        for c, camera in enumerate(cameras)
    }
    threshold = float(np.median(result.threshold_px)) if len(result.threshold_px) else None
    return RejectionFigures(
        errors[np.isfinite(errors)].astype(np.float32),
        threshold,
        rates,
        rejected.sum(axis=(0, 2, 3)).astype(np.int64),
    )


def retriangulate_frames(
    result: TriangulationResult,
    detections: TimelineDetections,
    calibration: Calibration,
    frames: Sequence[int] | NDArray[np.int64],
    overrides: DetectionOverrides,
    *,
    min_views: int = 2,
    profile: DetectorProfile | None = None,
    held: NDArray[np.bool_] | None = None,
) -> TriangulationResult:
    """``result`` with the common ``frames`` triangulated again, as after new overrides.

    The thresholds are ``result``'s (so the other frames stay comparable), and the frames are
    triangulated on their own: the clean-up passes that look at neighbouring frames see only
    these. Running the whole stage again gives the same answer up to those passes. ``profile``
    (the session's detector profile) moves the new frames' landmarks to joints as the stage
    did, with ``held`` (F, 88) the keys the MIDI holds on the whole timeline.
    """
    frames = np.unique(np.asarray(frames, dtype=np.int64))
    if frames.size == 0:
        return result
    part = triangulate(
        detections.xy[:, frames],
        detections.score[:, frames],
        calibration,
        threshold_px=result.threshold_px,
        min_views=min_views,
        overrides=DetectionOverrides(overrides.force_in[:, frames], overrides.force_out[:, frames]),
        uncertainty_px=detections.uncertainty_px[:, frames],
    ).with_joints_of(profile, None if held is None else held[frames])
    xyz, inliers, error = (np.array(a) for a in (result.xyz, result.inliers, result.reproj_error))
    xyz[frames], inliers[:, frames], error[:, frames] = part.xyz, part.inliers, part.reproj_error
    landmarks = None
    if result.landmarks is not None or part.landmarks is not None:
        landmarks = np.array(result.seen_points)
        landmarks[frames] = part.seen_points
    hands = _merged_hands(result, part, frames)
    return replace(
        result,
        xyz=xyz,
        inliers=inliers,
        reproj_error=error,
        detection_hands=hands,
        landmarks=landmarks,
    )


def _merged_hands(result: TriangulationResult, part: TriangulationResult, frames):
    """``result``'s detection hands with those of ``part`` (its ``frames`` solved again)."""
    if result.detection_hands is None and part.detection_hands is None:
        return None
    own = np.broadcast_to(np.arange(HANDS, dtype=np.int8), result.inliers.shape[:2] + (HANDS,))
    hands = np.array(own if result.detection_hands is None else result.detection_hands)
    hands[:, frames] = own[:, frames] if part.detection_hands is None else part.detection_hands
    return hands if np.any(hands != own) else None


def run_triangulation(
    capture: Capture,
    keypoints: Mapping[str, CameraKeypoints],
    *,
    threshold_px: float | None = None,
    min_views: int = 2,
    overrides: DetectionOverrides | None = None,
    progress: Progress | None = None,
) -> TriangulationResult:
    """The triangulation stage: the session's keypoints onto the common timeline, then 3D.

    Parameters
    ----------
    capture
        The session with its calibration (cameras in the session's order) and sync offsets.
    keypoints
        The session's 2D detections (:func:`pipeline.data.keypoints2d.load_keypoints2d`).
    threshold_px
        Threshold of a fully confident detection in pixels, the same in every camera; ``None``:
        chosen from the image width and the data (see :func:`triangulate`).
    min_views
        Fewest inlier views a joint needs to be triangulated (at least 2).
    overrides
        Per-detection verdicts; ``None`` reads the session's (:func:`overrides_from_session`).
    progress
        Reports and cancellation; this function writes nothing.

    Returns
    -------
    The result; write it with :func:`write_keypoints3d`.

    Raises
    ------
    InputError
        For malformed overrides in the session, or an unreadable reference video.
    """
    progress = progress or no_progress()
    session, calibration = capture.session, capture.calibration
    progress(0.0, "aligning the keypoints on the common timeline")
    if isinstance(keypoints, Keypoints2D):
        sizes = {camera.name: camera.size for camera in calibration}
        keypoints = trim_to_videos(session, keypoints, sizes)
    detections = common_timeline_detections(capture, keypoints)
    frame_count = detections.frame_count
    warnings = list(getattr(keypoints, "warnings", ()))
    if overrides is None:
        overrides, override_warnings = overrides_from_session(session, frame_count)
        warnings += override_warnings
    profile = session_profile(session)
    progress(0.1, "triangulating")
    result = triangulate(
        detections.xy,
        detections.score,
        calibration,
        threshold_px=threshold_px,
        min_views=min_views,
        overrides=overrides,
        uncertainty_px=detections.uncertainty_px,
        progress=Progress(lambda fraction, message: progress(0.1 + 0.9 * fraction, message)),
        warnings=warnings,
    )
    return result.with_joints_of(profile, held_keys_of(capture, frame_count))


def held_keys_of(capture: Capture, frames: int) -> NDArray[np.bool_]:
    """``(frames, 88)`` the keys the session's MIDI holds at each common frame."""
    from pipeline.reconstruction.evaluation import held_keys

    session = capture.session
    return held_keys(capture.performance.notes, session.sync.midi_offset_s, session.fps, frames)


def write_keypoints3d(session_root: str | os.PathLike[str], result: TriangulationResult) -> Path:
    """Write ``results/keypoints3d.npz`` as the contract says, atomically; returns the file.

    ``xyz`` float32 (F, 2, 21, 3), ``inliers`` bool (C, F, 2, 21), ``reproj_error`` float32
    (C, F, 2, 21), and beyond the contract ``threshold_px`` (C,) (so that frames triangulated
    again later use the same thresholds), ``detection_hands`` (C, F, 2) int8 where a
    detection was given to the other hand and ``landmarks`` (F, 2, 21, 3) where a detector
    profile moved them to ``xyz`` (see :class:`TriangulationResult`). The ``results`` folder is
    made if needed.
    """
    target = results_file(Path(session_root), KEYPOINTS3D_FILE)
    target.parent.mkdir(parents=True, exist_ok=True)
    extra = {}
    if result.detection_hands is not None:
        extra["detection_hands"] = np.asarray(result.detection_hands, dtype=np.int8)
    if result.landmarks is not None:
        extra["landmarks"] = np.asarray(result.landmarks, dtype=np.float32)
    with atomic_path(target, suffix=".npz") as tmp:
        np.savez_compressed(
            tmp,
            xyz=result.xyz.astype(np.float32),
            inliers=result.inliers.astype(bool),
            reproj_error=result.reproj_error.astype(np.float32),
            threshold_px=np.asarray(result.threshold_px, dtype=np.float64),
            **extra,
        )
    return target


def read_keypoints3d(
    session_root: str | os.PathLike[str], calibration: Calibration
) -> TriangulationResult:
    """``results/keypoints3d.npz`` back as a :class:`TriangulationResult` (no summary).

    A file without ``threshold_px`` (written elsewhere) gets :func:`auto_threshold_px`.

    Raises
    ------
    InputError
        The file is missing or unreadable, or its arrays do not have the contract's shapes for
        the calibration's cameras.
    """
    cameras = [camera.name for camera in calibration]
    path = results_file(Path(session_root), KEYPOINTS3D_FILE)
    if not path.is_file():
        raise InputError(path, "does not exist (run the triangulate stage first)")
    arrays = read_npz(path)
    missing = [key for key in ("xyz", "inliers", "reproj_error") if key not in arrays]
    if missing:
        raise InputError(path, f"has no array {missing[0]!r}")
    xyz, inliers, error = arrays["xyz"], arrays["inliers"], arrays["reproj_error"]
    frames = xyz.shape[0] if xyz.ndim == 4 else -1
    expected = (len(cameras), frames, HANDS, JOINTS)
    shapes_fit = inliers.shape == expected and error.shape == expected
    if xyz.shape[1:] != (HANDS, JOINTS, 3) or not shapes_fit:
        raise InputError(
            path,
            f"shapes xyz {xyz.shape}, inliers {inliers.shape}, reproj_error {error.shape} do not "
            f"fit {len(cameras)} cameras (expected (F, 2, 21, 3) and (C, F, 2, 21))",
        )
    threshold = arrays.get("threshold_px")
    if threshold is None or threshold.shape != (len(cameras),):
        threshold = auto_threshold_px([camera.size[0] for camera in calibration])
    hands = arrays.get("detection_hands")
    if hands is not None and (hands.shape != expected[:3] or np.any((hands < -1) | (hands > 1))):
        raise InputError(path, f"'detection_hands' must be {expected[:3]} of -1, 0 or 1")
    landmarks = arrays.get("landmarks")
    if landmarks is not None and landmarks.shape != xyz.shape:
        raise InputError(path, f"'landmarks' must be {xyz.shape} as 'xyz', got {landmarks.shape}")
    return TriangulationResult(
        xyz=xyz.astype(np.float32),
        inliers=inliers.astype(bool),
        reproj_error=error.astype(np.float32),
        threshold_px=threshold.astype(np.float64),
        cameras=tuple(cameras),
        detection_hands=None if hands is None else hands.astype(np.int8),
        landmarks=None if landmarks is None else landmarks.astype(np.float32),
    )


# ----------------------------------------------------------------------------------------------
# Triangulation


def triangulate(
    xy: NDArray,
    score: NDArray,
    calibration: Calibration,
    *,
    threshold_px: float | Sequence[float] | None = None,
    min_views: int = 2,
    overrides: DetectionOverrides | None = None,
    uncertainty_px: NDArray | None = None,
    score_power: float = 2.0,
    score_widening: float = DEFAULT_SCORE_WIDENING,
    progress: Progress | None = None,
    warnings: Sequence[str] = (),
) -> TriangulationResult:
    """Robust triangulation of every joint of every frame (RANSAC over views, weighted DLT).

    Parameters
    ----------
    xy
        ``(C, F, 2, 21, 2)`` distorted pixels per camera (the calibration's order); NaN where
        nothing was detected.
    score
        ``(C, F, 2, 21)`` detector confidence in [0, 1]; a detection with score 0 is ignored.
    calibration
        The C cameras.
    threshold_px
        Reprojection error (pixels) below which a fully confident view is an inlier: one number
        for every camera, or ``(C,)``. ``None``: each camera's :func:`auto_threshold_px`, or
        :data:`NOISE_THRESHOLD_FACTOR` times the median reprojection error of its detections in
        a first pass over a sample of the frames, whichever is larger.
    min_views
        Fewest inliers a joint needs (at least 2); with fewer it is NaN.
    overrides
        Per-detection verdicts: "out" detections are removed before RANSAC, "in" detections join
        the final inlier set.
    uncertainty_px
        ``(C, F, 2, 21)`` extra uncertainty of each detection (pixels), such as its timing error:
        added in quadrature to its threshold, and its weight multiplied by
        ``threshold^2 / (threshold^2 + uncertainty^2)``. ``None``: 0.
    score_power
        Fits weight each view by ``score ** score_power``.
    score_widening
        A detection of score ``s`` has the threshold ``threshold * (1 + score_widening * (1 - s))``.
    progress
        Reports per block of points; cancellation stops at the next report.
    warnings
        Passed through into the result.

    Returns
    -------
    The joints, inlier masks and reprojection errors. Its ``summary`` holds ``frames``,
    ``joints_triangulated`` (share of the F x 42 joints), ``detections``, ``inlier_share`` (of the
    detections), ``median_inlier_reproj_error_px`` and ``threshold_px`` (per camera, as used);
    its ``parameters`` the settings as asked (``"auto"`` for the default threshold).
    """
    progress = progress or no_progress()
    cameras = len(calibration)
    xy, score = np.asarray(xy, dtype=np.float64), np.asarray(score, dtype=np.float64)
    frames = xy.shape[1] if xy.ndim == 5 else 0
    overrides = overrides or DetectionOverrides.none(cameras, frames)
    _check_shapes(xy, score, overrides, cameras, min_views)
    points = frames * HANDS * JOINTS
    uncertainty = (
        np.zeros((cameras, points))
        if uncertainty_px is None
        else np.nan_to_num(np.asarray(uncertainty_px, dtype=np.float64)).reshape(cameras, points)
    )
    inputs = (
        xy.reshape(cameras, points, 2),
        score.reshape(cameras, points),
        overrides.force_in.reshape(cameras, points),
        overrides.force_out.reshape(cameras, points),
        uncertainty,
    )
    settings = (score_power, score_widening, min_views)
    detected = inputs
    frozen = (overrides.force_in | overrides.force_out).any(axis=(2, 3))
    identities = settle_hand_identities(xy, score, calibration, frozen)
    inputs = _in_hand_order(inputs, identities.order, frames)
    thresholds = _thresholds(threshold_px, calibration, inputs, frames, settings)
    solver = _RansacSolver(calibration, thresholds, *settings)
    xyz, inliers, reproj, _ = _solve_in_blocks(solver, inputs, progress)
    inputs, hand_source = _settle_hand_identities(
        solver, calibration, inputs, xyz, inliers, reproj, identities.order
    )
    _untangle_hands(solver, inputs, xyz, inliers, reproj)
    _keep_joints_on_their_hands(solver, inputs, xyz, inliers, reproj)
    seen = (detected[1] > 0).reshape(cameras, frames, HANDS, JOINTS).any(axis=-1)
    hands = _hands_of_detections(hand_source, seen)
    inliers, reproj = _as_detected(calibration, detected, hands, xyz, inliers, reproj)
    progress(1.0, "triangulated")
    result_xyz = xyz.T.reshape(frames, HANDS, JOINTS, 3)
    result_inliers = inliers.reshape(cameras, frames, HANDS, JOINTS)
    return TriangulationResult(
        xyz=result_xyz,
        inliers=result_inliers,
        reproj_error=reproj.reshape(cameras, frames, HANDS, JOINTS),
        threshold_px=thresholds,
        cameras=tuple(calibration.names),
        parameters={
            "threshold_px": "auto" if threshold_px is None else [float(t) for t in thresholds],
            "min_views": int(min_views),
            "score_power": float(score_power),
            "score_widening": float(score_widening),
        },
        summary=_summary(result_xyz, inliers, _detected_count(detected), reproj)
        | {"threshold_px": [round(float(t), 4) for t in thresholds]}
        | _identity_summary(hands, calibration.names),
        warnings=tuple(warnings),
        detection_hands=hands if np.any(hands != np.arange(HANDS)) else None,
    )


def _check_shapes(xy, score, overrides: DetectionOverrides, cameras: int, min_views: int) -> None:
    if xy.ndim != 5 or xy.shape[0] != cameras or xy.shape[2:] != (HANDS, JOINTS, 2):
        raise ValueError(f"xy must be ({cameras}, F, 2, 21, 2), got {xy.shape}")
    if score.shape != xy.shape[:-1]:
        raise ValueError(f"score must be {xy.shape[:-1]}, got {score.shape}")
    for name in ("force_in", "force_out"):
        if getattr(overrides, name).shape != score.shape:
            raise ValueError(
                f"overrides.{name} must be {score.shape}, got {getattr(overrides, name).shape}"
            )
    if min_views < 2:
        raise ValueError(f"min_views must be at least 2, got {min_views}")


def _solve_in_blocks(solver: _RansacSolver, inputs, progress: Progress | None = None):
    """Every point of ``inputs`` (arrays (C, N, ...)) by blocks: ``(3, N)`` points, ``(C, N)``
    inliers and errors, and the number of detections.

    One thread: solving blocks on two threads measured slower on the 2-core machine.
    """
    cameras, points = inputs[1].shape
    xyz = np.empty((3, points), dtype=_REAL)
    inliers = np.empty((cameras, points), dtype=bool)
    reproj = np.empty((cameras, points), dtype=_REAL)
    detections = 0
    for number, start in enumerate(range(0, points, _BLOCK_POINTS)):
        if progress is not None and number % 8 == 0:
            progress(start / points, "triangulating")
        block = slice(start, min(start + _BLOCK_POINTS, points))
        xyz[:, block], inliers[:, block], reproj[:, block], count = solver.solve(
            *(array[:, block] for array in inputs)
        )
        detections += count
    return xyz, inliers, reproj, detections


def _in_hand_order(inputs, order, frames: int):
    """``inputs`` with each camera-frame's detections in the hands' places ``order``
    (C, F, 2) (:class:`HandIdentities`)."""
    moved = np.any(order != np.arange(HANDS), axis=-1)
    view, frame = np.nonzero(moved)
    if view.size == 0:
        return inputs
    return _reordered(inputs, view, frame, order[view, frame].astype(np.int64), frames)


def _settle_hand_identities(
    solver: _RansacSolver, calibration, inputs, xyz, inliers, reproj, source
):
    """What :mod:`hand_identity` left, after the solve: every camera's hand detections to the
    hands they show, solving again in place.

    A real detector labels a whole hand left or right per view, and gets it wrong in some views
    and frames (or finds one hand twice): RANSAC then drops a swapped view's joints as outliers,
    or, where the wrong views agree, makes a point of them. Each camera-frame whose detections
    are mostly not inliers is judged against the hands triangulated from all views: a detection
    lying within :data:`_IDENTITY_GATE` thresholds of the other hand's projection, and clearly
    nearer it than its own (:data:`_IDENTITY_MARGIN`), is given to the other hand (the two swap);
    where the other detection fits its own hand, it is the same hand found twice and is set
    aside. Camera-frames holding a person's verdicts keep their labels. The frames changed are
    solved again, for :data:`_IDENTITY_ROUNDS` rounds. ``source`` (C, F, 2) is the detected
    hand each hand took before (the identities' ``order``).

    Returns
    -------
    The inputs with the detections in their hands' places, and ``(C, F, 2)`` int8 the detected
    hand each hand's detection came from (-1: set aside).
    """
    cameras, points = inputs[1].shape
    frames = points // (HANDS * JOINTS)
    source = np.array(source, dtype=np.int8)
    frozen = (inputs[2] | inputs[3]).reshape(cameras, frames, -1).any(axis=-1)
    for _ in range(_IDENTITY_ROUNDS):
        suspect = _suspect_views(inputs, inliers, cameras, frames) & ~frozen
        view, frame = np.nonzero(suspect)
        if view.size == 0:
            break
        order = _identity_order(_hand_costs(solver, calibration, inputs, xyz, view, frame))
        moved = np.any(order != np.arange(HANDS), axis=-1)
        if not moved.any():
            break
        view, frame, order = view[moved], frame[moved], order[moved]
        inputs = _reordered(inputs, view, frame, order, frames)
        taken = source[view, frame]
        source[view, frame] = np.where(order >= 0, np.take_along_axis(taken, order.clip(0), 1), -1)
        again = np.unique(frame)
        index = (again[:, None] * (HANDS * JOINTS) + np.arange(HANDS * JOINTS)).ravel()
        xyz[:, index], inliers[:, index], reproj[:, index], _ = solver.solve(
            *(array[:, index] for array in inputs)
        )
    return inputs, source


def _suspect_views(inputs, inliers, cameras: int, frames: int) -> NDArray[np.bool_]:
    """``(C, F)`` camera-frames where a detected hand has fewer inlier joints than outliers."""
    pixels, score = inputs[0], inputs[1]
    detected = (np.isfinite(pixels[..., 0]) & (score > 0)).reshape(cameras, frames, HANDS, JOINTS)
    used = (inliers.reshape(cameras, frames, HANDS, JOINTS) & detected).sum(axis=-1)
    seen = detected.sum(axis=-1)
    return np.any((seen > 0) & (2 * used < seen), axis=-1)


def _hand_costs(solver: _RansacSolver, calibration, inputs, xyz, view, frame):
    """``(n, 2, 2)`` for each camera-frame ``(view[i], frame[i])``: the median distance of the
    joints of detected hand ``s`` to those of triangulated hand ``k`` projected, in thresholds;
    NaN where fewer than :data:`_IDENTITY_JOINTS` joints have both."""
    cameras, points = inputs[1].shape
    frames = points // (HANDS * JOINTS)
    pixels = inputs[0].reshape(cameras, frames, HANDS, JOINTS, 2)[view, frame]  # (n, 2, 21, 2)
    score = inputs[1].reshape(cameras, frames, HANDS, JOINTS)[view, frame]
    hands = xyz.T.reshape(frames, HANDS, JOINTS, 3)[frame].astype(np.float64)  # (n, 2, 21, 3)
    projected = np.full(hands.shape[:-1] + (2,), np.nan)
    for c, camera in enumerate(calibration):
        rows = view == c
        if rows.any():
            projected[rows] = camera.project(hands[rows])
    with np.errstate(invalid="ignore"):
        gap = np.linalg.norm(pixels[:, :, None] - projected[:, None], axis=-1)  # (n, s, k, 21)
    gap = np.where((score > 0)[:, :, None], gap, np.nan)
    threshold = np.sqrt(solver.threshold2[view, 0])[:, None, None]
    return _finite_median(gap, _IDENTITY_JOINTS) / threshold


def _finite_median(values, least: int) -> NDArray[np.float64]:
    """The median over the last axis of the finite values; NaN with fewer than ``least``."""
    count = np.isfinite(values).sum(axis=-1)
    ordered = np.sort(values, axis=-1)  # NaN last
    last = values.shape[-1] - 1
    low = np.take_along_axis(ordered, ((count - 1) // 2).clip(0, last)[..., None], -1)[..., 0]
    high = np.take_along_axis(ordered, (count // 2).clip(0, last)[..., None], -1)[..., 0]
    return np.where(count >= least, 0.5 * (low + high), np.nan)


def _identity_order(cost) -> NDArray[np.int8]:
    """``(n, 2)`` for each hand, which detected hand goes to it (-1: none) from ``cost``
    (n, detected s, hand k) of :func:`_hand_costs`."""
    own = np.stack([cost[:, 0, 0], cost[:, 1, 1]], axis=-1)  # (n, s)
    other = np.stack([cost[:, 0, 1], cost[:, 1, 0]], axis=-1)
    with np.errstate(invalid="ignore"):
        misplaced = (other < _IDENTITY_GATE) & ~(own <= _IDENTITY_MARGIN * other)
        fits_own = own < _IDENTITY_GATE
    order = np.tile(np.arange(HANDS, dtype=np.int8), (len(cost), 1))
    double = misplaced & fits_own[:, ::-1] & ~misplaced[:, ::-1]
    swap = misplaced.any(axis=-1) & ~double.any(axis=-1)
    order[swap] = (1, 0)
    rows, hand = np.nonzero(double)
    order[rows, hand] = -1  # the detection in this hand's place shows the other hand again
    return order


def _reordered(inputs, view, frame, order, frames: int):
    """``inputs`` (copies) with camera-frames ``(view, frame)`` taking their hands in ``order``
    (n, 2) (-1: no detection)."""
    cameras = inputs[1].shape[0]
    result = []
    for array in inputs:
        shaped = np.array(array).reshape(cameras, frames, HANDS, JOINTS, *array.shape[2:])
        taken = shaped[view[:, None], frame[:, None], order.clip(0)]  # (n, 2, 21, ...)
        if array is inputs[0]:
            taken[order < 0] = np.nan
        elif array is inputs[1]:
            taken[order < 0] = 0.0
        shaped[view, frame] = taken
        result.append(shaped.reshape(array.shape))
    return tuple(result)


def _hands_of_detections(source, detected) -> NDArray[np.int8]:
    """``(C, F, 2)`` the hand each detected hand went to (-1: none), from ``source`` (C, F, 2),
    the detected hand each hand took; a hand not detected is its own (C, F, 2 ``detected``)."""
    hands = np.full(source.shape, -1, dtype=np.int8)
    for hand in range(HANDS):
        taken = source[..., hand]
        view, frame = np.nonzero(taken >= 0)
        hands[view, frame, taken[view, frame]] = hand
    return np.where(detected, hands, np.arange(HANDS, dtype=np.int8))


def _as_detected(calibration, detected, hands, xyz, inliers, reproj):
    """``(C, N)`` inliers and errors of the detections as detected (``detected``: the inputs
    before :func:`_settle_hand_identities`) from those of the hands; a detection set aside
    is an outlier, its error that to the nearer hand's point."""
    if np.all(hands == np.arange(HANDS)):
        return inliers, reproj
    cameras, points = inliers.shape
    shape = (cameras, points // (HANDS * JOINTS), HANDS, JOINTS)
    which = hands.clip(0)[..., None]
    inliers = np.take_along_axis(inliers.reshape(shape), which, axis=2)
    reproj = np.take_along_axis(reproj.reshape(shape), which, axis=2)
    view, frame, hand = np.nonzero(hands < 0)
    inliers[view, frame, hand] = False
    pixels = detected[0].reshape(*shape, 2)[view, frame, hand]  # (n, 21, 2)
    points3d = xyz.T.reshape(shape[1], HANDS, JOINTS, 3)[frame].astype(np.float64)  # (n, 2, 21, 3)
    nearest = np.full(pixels.shape[:-1], np.nan)
    for c, camera in enumerate(calibration):
        rows = view == c
        if rows.any():
            with np.errstate(invalid="ignore"):
                gap = np.linalg.norm(camera.project(points3d[rows]) - pixels[rows, None], axis=-1)
            nearest[rows] = np.nanmin(np.where(np.isnan(gap), np.inf, gap), axis=1)
    reproj[view, frame, hand] = np.where(np.isfinite(nearest), nearest, np.nan)
    return inliers.reshape(cameras, points), reproj.reshape(cameras, points)


def _untangle_hands(solver: _RansacSolver, inputs, xyz, inliers, reproj) -> None:
    """Solve again, in place, the joints whose two hands' points landed on the same spot.

    A detector that gives one hand's joint to the other hand in two views or more makes a
    consistent wrong point there: RANSAC cannot tell it from the right one. Where the same joint
    of both hands lies within :data:`_SAME_SPOT_M`, the detections the two hands share in a
    camera (within the camera's threshold of each other) are set aside, both hands are solved
    from the rest, and each shared detection goes back only to the hand whose new point explains
    it (to both where neither hand has a point without them). Detections forced in stay in.
    """
    pixels = inputs[0]
    per_hand = xyz.reshape(3, -1, HANDS, JOINTS)
    with np.errstate(invalid="ignore"):
        close = np.linalg.norm(per_hand[:, :, 0] - per_hand[:, :, 1], axis=0) < _SAME_SPOT_M
    frames, joints = np.nonzero(close)
    if frames.size == 0:
        return
    index = np.stack([(frames * HANDS + hand) * JOINTS + joints for hand in range(HANDS)])
    with np.errstate(invalid="ignore"):
        gap = np.linalg.norm(pixels[:, index[0]] - pixels[:, index[1]], axis=-1)  # (C, m)
        shared = gap < np.sqrt(solver.threshold2)
    shared = np.concatenate([shared, shared], axis=1)  # (C, 2m): hand 0's points, then hand 1's
    points = index.ravel()
    part = [array[:, points] for array in inputs]
    shared &= ~part[2]  # what a person forced in stays in
    apart = list(part)
    apart[3] = part[3] | shared
    point, _, errors, _ = solver.solve(*apart)
    with np.errstate(invalid="ignore"):
        explained = errors**2 < solver.limits2(part[1], part[4])
    keep = shared & (explained | ~np.isfinite(point).all(axis=0))
    final = list(part)
    final[3] = part[3] | (shared & ~keep)
    xyz[:, points], inliers[:, points], reproj[:, points], _ = solver.solve(*final)


def _keep_joints_on_their_hands(solver: _RansacSolver, inputs, xyz, inliers, reproj) -> None:
    """Solve again, in place, the joints that lie out of their hand's reach.

    Two wrong detections that happen to agree (two views of four) make a point RANSAC cannot
    tell from the right one. A joint farther than :data:`_HAND_REACH_M` from the median of its
    hand's joints in that frame is solved again from the hypotheses within that reach (NaN where
    there are none). Hands with fewer than :data:`_ANCHOR_JOINTS` joints, and joints with a
    detection forced in, are left as they are.
    """
    hands = xyz.T.reshape(-1, JOINTS, 3)  # (F * 2, 21, 3)
    finite = np.isfinite(hands).all(axis=-1)
    anchored = finite.sum(axis=1) >= _ANCHOR_JOINTS
    centre = np.full((len(hands), 3), np.nan)
    centre[anchored] = np.nanmedian(hands[anchored], axis=1)
    with np.errstate(invalid="ignore"):
        far = finite & ~(np.linalg.norm(hands - centre[:, None], axis=-1) <= _HAND_REACH_M)
    far &= anchored[:, None]
    points = np.flatnonzero(far.ravel() & ~inputs[2].any(axis=0))  # a person's "in" stands
    if points.size == 0:
        return
    anchor = centre[points // JOINTS].T.astype(_REAL)
    xyz[:, points], inliers[:, points], reproj[:, points], _ = solver.solve(
        *(array[:, points] for array in inputs), anchor=anchor
    )


def _within_reach(points, anchor) -> NDArray[np.bool_]:
    """``(...)`` whether ``points`` (3, ...) lie within :data:`_HAND_REACH_M` of ``anchor``."""
    offset = points - anchor
    with np.errstate(invalid="ignore"):
        return np.sum(offset * offset, axis=0) <= _HAND_REACH_M**2


def _thresholds(threshold_px, calibration: Calibration, inputs, frames: int, settings):
    """``(C,)`` thresholds: the caller's, or those of :func:`auto_threshold_px` raised to
    :data:`NOISE_THRESHOLD_FACTOR` times each camera's median reprojection error on a sample."""
    nominal = auto_threshold_px([camera.size[0] for camera in calibration])
    if threshold_px is not None:
        thresholds = np.broadcast_to(np.asarray(threshold_px, dtype=np.float64), nominal.shape)
        if not np.all(np.isfinite(thresholds) & (thresholds > 0)):
            raise ValueError(f"threshold_px must be positive, got {threshold_px}")
        return thresholds.copy()
    stride = max(1, frames // _NOISE_SAMPLE_FRAMES)
    sample = (
        np.arange(0, frames, stride)[:, None] * (HANDS * JOINTS) + np.arange(HANDS * JOINTS)
    ).ravel()
    solver = _RansacSolver(calibration, nominal, *settings)
    _, _, reproj, _ = _solve_in_blocks(solver, [array[:, sample] for array in inputs])
    median = np.array(
        [np.median(row[np.isfinite(row)]) if np.isfinite(row).any() else 0.0 for row in reproj]
    )
    return np.maximum(nominal, NOISE_THRESHOLD_FACTOR * median)


def _detected_count(inputs) -> int:
    pixels, score = inputs[0], inputs[1]
    return int(np.count_nonzero(np.isfinite(pixels).all(axis=-1) & (score > 0)))


def _identity_summary(hands, cameras: Sequence[str]) -> dict[str, Any]:
    """``hand_swaps`` and ``hands_found_twice`` per camera: camera-frames with a detection given
    to the other hand, and detections set aside as the other hand found twice."""
    swapped = np.any(hands == np.arange(HANDS)[::-1], axis=-1).sum(axis=1)
    twice = (hands < 0).sum(axis=(1, 2))
    return {
        "hand_swaps": {name: int(n) for name, n in zip(cameras, swapped, strict=True)},
        "hands_found_twice": {name: int(n) for name, n in zip(cameras, twice, strict=True)},
    }


def _summary(xyz, inliers, detections: int, reproj) -> dict[str, Any]:
    triangulated = np.isfinite(xyz).all(axis=-1)
    used = int(inliers.sum())
    errors = reproj[inliers]
    return {
        "frames": int(xyz.shape[0]),
        "joints_triangulated": float(triangulated.mean()) if triangulated.size else 0.0,
        "detections": int(detections),
        "inlier_share": used / detections if detections else 0.0,
        "median_inlier_reproj_error_px": float(np.median(errors)) if errors.size else None,
    }


class _RansacSolver:
    """The vectorized RANSAC of the module docstring, for blocks of points.

    Arrays are ``(C, n)`` per camera and point, in :data:`_REAL` precision. A view's DLT rows for
    a point ``X`` seen at normalized ``(x, y)`` are ``a_x = s f_x (x r_3 - r_1)``,
    ``b_x = s f_x (x t_3 - t_1)`` (and the same for ``y``), where ``r_i`` are the rows of the
    rotation, ``t_i`` the entries of the translation, ``f`` the focal lengths and ``s`` the lens'
    local scale at the detection. Then ``a_x . X + b_x = Z e_x``: the error in distorted pixels
    times the depth ``Z``. Each view's share of the normal equations (``a a^T`` and ``a b`` summed
    over its two rows) is computed once (:class:`_Views`); a fit sums the views' shares with
    weights ``w / Z^2`` and solves the 3x3 system in closed form.
    """

    def __init__(
        self,
        calibration: Calibration,
        thresholds: NDArray[np.float64],
        score_power: float,
        score_widening: float,
        min_views: int,
    ) -> None:
        self.rig = _Rig(calibration)
        self.score_power = score_power
        self.score_widening = score_widening
        self.min_views = min_views
        self.threshold2 = (thresholds**2)[:, None]  # (C, 1) pixels squared
        pairs = list(itertools.combinations(range(len(calibration)), 2))
        self.pair_first = np.array([p[0] for p in pairs], dtype=np.int64)
        self.pair_second = np.array([p[1] for p in pairs], dtype=np.int64)

    def solve(self, pixels, score, force_in, force_out, uncertainty, anchor=None):
        """One block of ``n`` points.

        Parameters
        ----------
        pixels
            ``(C, n, 2)`` distorted pixels, NaN where absent.
        score
            ``(C, n)`` detector scores.
        force_in, force_out
            ``(C, n)`` bool overrides.
        uncertainty
            ``(C, n)`` extra pixel uncertainty of each detection.
        anchor
            ``(3, n)`` where each point's hand is: only points within :data:`_HAND_REACH_M` of
            it are accepted (every point then goes through the pair hypotheses). ``None``: any.

        Returns
        -------
        ``(3, n)`` points, ``(C, n)`` inliers, ``(C, n)`` reprojection errors (pixels) and the
        number of detections.
        """
        px, py = pixels[..., 0], pixels[..., 1]
        detected = np.isfinite(px) & np.isfinite(py) & (score > 0)
        x, y, scale = self.rig.undistort(px, py)
        present = detected & ~force_out & np.isfinite(x)
        score = np.where(present, score, 0.0)
        weights = score**self.score_power * (self.threshold2 / (self.threshold2 + uncertainty**2))
        view = _Views.of(self.rig, x, y, scale, present, self.limits2(score, uncertainty))
        point, inliers = self._robust_points(
            view, weights.astype(_REAL), force_in & present, anchor
        )
        errors = self.rig.pixel_distances(point, px, py)
        errors[~detected] = np.nan
        return point, inliers, errors, int(detected.sum())

    def limits2(self, score, uncertainty):
        """``(C, n)`` squared thresholds (pixels squared) of detections with ``score`` and extra
        ``uncertainty`` (pixels), both (C, n)."""
        widening = 1.0 + self.score_widening * (1.0 - score)
        return (self.threshold2 * widening * widening + uncertainty * uncertainty).astype(_REAL)

    def _robust_points(self, view: _Views, weights, force_in, anchor):
        """``(3, n)`` points and ``(C, n)`` inliers."""
        present = view.present
        point = self._fit(view, weights, None)
        point = self._fit(view, weights, point)
        errors2 = self._errors2(view, point[None])[0]
        inliers = present & (errors2 < view.limit2)
        agree = np.all(~present | (errors2 < view.limit2 * _CLEAR_AGREEMENT**2), axis=0)
        if anchor is not None:
            agree[:] = False
        hard = np.flatnonzero(~agree & (present.sum(axis=0) >= 2))
        if hard.size:
            near = None if anchor is None else anchor[:, hard]
            point[:, hard], inliers[:, hard] = self._ransac(view.take(hard), weights[:, hard], near)
        forced = np.flatnonzero(np.any(force_in & ~inliers, axis=0))
        if forced.size:
            inliers[:, forced] |= force_in[:, forced]
            point[:, forced] = self._fit(
                view.take(forced), weights[:, forced] * inliers[:, forced], point[:, forced]
            )
        enough = inliers.sum(axis=0) >= self.min_views
        if anchor is not None:
            enough &= _within_reach(point, anchor)
        point[:, ~enough] = np.nan
        inliers &= enough
        return point, inliers

    def _ransac(self, view: _Views, weights, anchor):
        """Exhaustive pair hypotheses for the points of ``view``: ``(3, m)`` and ``(C, m)``;
        with an ``anchor`` (3, m), only hypotheses within reach of it."""
        i, j = self.pair_first, self.pair_second
        pairs = view.normal[:, i] + view.normal[:, j]
        hypotheses = _solve_normal_equations(pairs, dtype=_REAL)  # (3, P, m)
        hypotheses[:, ~(view.present[i] & view.present[j])] = np.nan
        if anchor is not None:
            hypotheses[:, ~_within_reach(hypotheses, anchor[:, None])] = np.nan
        hypotheses = hypotheses.transpose(1, 0, 2)  # (P, 3, m)
        errors2 = self._errors2(view, hypotheses)  # (P, C, m)
        best = self._best_hypothesis(errors2, view)
        take = np.arange(len(best))
        point = np.transpose(hypotheses[best, :, take])  # (3, m)
        inliers = view.present & (np.transpose(errors2[best, :, take]) < view.limit2)
        for _ in range(2):
            point = self._fit(view, weights * inliers, point)
            inliers = view.present & (self._errors2(view, point[None])[0] < view.limit2)
        return point, inliers

    def _fit(self, view: _Views, weights, previous):
        """``(3, n)`` weighted DLT; ``previous`` (3, n) gives the depths (None: all equal)."""
        if previous is not None:
            depth = self.rig.depths(previous)
            with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
                weights = np.where(depth > 0, weights / (depth * depth), 0.0)
        return _solve_normal_equations(np.einsum("kcn,cn->kn", view.normal, weights))

    def _errors2(self, view: _Views, points):
        """``(H, C, n)`` squared pixel errors of ``points`` (H, 3, n) in every view.

        Inf where the point lies behind the camera or is NaN.
        """
        cam_x, cam_y, depth = self.rig.camera_coordinates(points[:, :, None])
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            inverse = 1.0 / depth
            ex = (view.x - cam_x * inverse) * view.scale_x
            ey = (view.y - cam_y * inverse) * view.scale_y
            errors2 = ex * ex + ey * ey
        errors2[~(depth > 0)] = np.inf
        return errors2

    def _best_hypothesis(self, errors2, view: _Views):
        """``(m,)`` index of the best pair: most inliers, then least summed squared error
        relative to each view's threshold."""
        with np.errstate(invalid="ignore", divide="ignore"):
            relative = errors2 / view.limit2
        inlier = (relative < 1.0) & view.present
        count = inlier.sum(axis=1)
        cost = np.where(inlier, relative, 0.0).sum(axis=1)  # < C
        return np.argmax(count * (len(view.x) + 1.0) - cost, axis=0)


class _Rig:
    """The cameras as ``(C, 1)`` columns, to work on ``(C, n)`` arrays of all cameras at once.

    Undistortion is Newton's method on OpenCV's model (the model of
    :meth:`Camera.undistort_points`, which iterates OpenCV's fixed point instead): it converges
    quadratically (to 1e-10 px in :data:`_NEWTON_STEPS` steps in float64, even for
    ``k1 = -0.2`` across the whole image; float32 rounding leaves about 1e-4 px) and yields the
    model's Jacobian on the way.
    """

    def __init__(self, calibration: Calibration) -> None:
        def column(values, dtype=_REAL) -> NDArray:
            return np.asarray(values, dtype=np.float64).astype(dtype)[:, None]

        matrices = np.stack([camera.matrix for camera in calibration])
        fx, fy, skew = matrices[:, 0, 0], matrices[:, 1, 1], matrices[:, 0, 1]
        cx, cy = matrices[:, 0, 2], matrices[:, 1, 2]
        # Pixels to normalized coordinates in float64: large images need it.
        self.intrinsics64 = [column(v, np.float64) for v in (fx, fy, skew, cx, cy)]
        self.fx, self.fy, self.skew, self.cx, self.cy = (column(v) for v in (fx, fy, skew, cx, cy))
        k1, k2, p1, p2, k3 = np.stack([camera.distortions for camera in calibration]).T
        self.k1, self.k2, self.k3, self.p1, self.p2 = (column(v) for v in (k1, k2, k3, p1, p2))
        rotation = np.stack([camera.rotation_matrix for camera in calibration])  # (C, 3, 3)
        translation = np.stack([camera.tvec for camera in calibration])  # (C, 3)
        self.r = [[column(rotation[:, i, j]) for j in range(3)] for i in range(3)]
        self.t = [column(translation[:, i]) for i in range(3)]

    def undistort(self, px, py):
        """Distorted pixels ``px``, ``py`` (C, n) to normalized coordinates.

        Returns
        -------
        x, y
            ``(C, n)`` undistorted normalized coordinates; NaN for NaN input and where the
            distortion cannot be inverted (the solution re-distorts farther than
            :data:`pipeline.data.calibration.UNDISTORT_TOLERANCE_PX` from the input).
        scale
            ``(C, n)`` the lens' local scale there (the square root of its Jacobian's
            determinant): normalized errors times it and the focal length are pixel errors.
        """
        fx, fy, skew, cx, cy = self.intrinsics64
        target_y64 = (py - cy) / fy
        target_x = ((px - cx - skew * target_y64) / fx).astype(_REAL)
        target_y = target_y64.astype(_REAL)
        x, y = target_x, target_y
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            for _ in range(_NEWTON_STEPS):
                dx, dy, (jxx, jxy, jyy) = self._distort(x, y, jacobian=True)
                rx, ry = dx - target_x, dy - target_y
                det = jxx * jyy - jxy * jxy
                x = x - (jyy * rx - jxy * ry) / det
                y = y - (jxx * ry - jxy * rx) / det
            dx, dy, (jxx, jxy, jyy) = self._distort(x, y, jacobian=True)
            miss_y = (dy - target_y) * self.fy
            miss_x = (dx - target_x) * self.fx + (dy - target_y) * self.skew
            failed = ~(miss_x * miss_x + miss_y * miss_y < _UNDISTORT_TOLERANCE2)
            scale = np.sqrt(np.abs(jxx * jyy - jxy * jxy))
        x[failed] = np.nan
        y[failed] = np.nan
        return x, y, scale

    def _distort(self, x, y, jacobian: bool = False):
        """OpenCV's distortion of normalized ``(x, y)``; with its symmetric Jacobian's entries
        (xx, xy, yy) when asked."""
        r2 = x * x + y * y
        radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xy = x * y
        dx = x * radial + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x)
        dy = y * radial + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy
        if not jacobian:
            return dx, dy, None
        slope = 2.0 * (self.k1 + r2 * (2.0 * self.k2 + 3.0 * self.k3 * r2))  # 2 d radial / d r2
        cross = xy * slope + 2.0 * self.p1 * x + 2.0 * self.p2 * y
        jxx = radial + x * x * slope + 2.0 * self.p1 * y + 6.0 * self.p2 * x
        jyy = radial + y * y * slope + 6.0 * self.p1 * y + 2.0 * self.p2 * x
        return dx, dy, (jxx, cross, jyy)

    def camera_coordinates(self, points):
        """Camera-frame ``x, y, z`` (..., C, n) of ``points`` (..., 3, 1, n)."""
        x, y, z = points[..., 0, :, :], points[..., 1, :, :], points[..., 2, :, :]
        r, t = self.r, self.t
        return tuple(r[i][0] * x + r[i][1] * y + r[i][2] * z + t[i] for i in range(3))

    def depths(self, points):
        """``(C, n)`` depth of ``points`` (3, n) in every camera."""
        r, t = self.r[2], self.t[2]
        return r[0] * points[0] + r[1] * points[1] + r[2] * points[2] + t

    def pixel_distances(self, points, px, py):
        """``(C, n)`` pixels from detections ``px``, ``py`` (C, n) to the projections of
        ``points`` (3, n) in the distorted image; NaN behind a camera and for NaN points."""
        cam_x, cam_y, depth = self.camera_coordinates(points[:, None])
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            inverse = np.where(depth > 0, 1.0 / depth, np.nan).astype(_REAL)
            dx, dy, _ = self._distort(cam_x * inverse, cam_y * inverse)
            ex = self.fx * dx + self.skew * dy + self.cx - px
            ey = self.fy * dy + self.cy - py
            return np.sqrt(ex * ex + ey * ey).astype(_REAL)


@dataclass(frozen=True)
class _Views:
    """What the fits need of the views of a block of points, all ``(C, n)`` but ``normal``.

    Attributes
    ----------
    x, y
        Normalized coordinates (0 where absent).
    scale_x, scale_y
        Lens scale times focal length: normalized errors to pixels (0 where absent).
    normal
        ``(9, C, n)``: the six entries of ``a a^T`` (00 01 02 11 12 22), then the three of
        ``a b`` (see :class:`_RansacSolver`).
    present
        Whether the view is there.
    limit2
        Squared threshold of each view, pixels squared.
    """

    x: NDArray
    y: NDArray
    scale_x: NDArray
    scale_y: NDArray
    normal: NDArray
    present: NDArray[np.bool_]
    limit2: NDArray

    @classmethod
    def of(cls, rig: _Rig, x, y, scale, present, limit2) -> _Views:
        x = np.where(present, x, 0.0).astype(_REAL)
        y = np.where(present, y, 0.0).astype(_REAL)
        scale = np.where(present, scale, 0.0).astype(_REAL)
        scale_x, scale_y = scale * rig.fx, scale * rig.fy
        r, t = rig.r, rig.t
        ax = [(x * r[2][j] - r[0][j]) * scale_x for j in range(3)]
        ay = [(y * r[2][j] - r[1][j]) * scale_y for j in range(3)]
        bx = (x * t[2] - t[0]) * scale_x
        by = (y * t[2] - t[1]) * scale_y
        entries = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
        normal = np.stack(
            [ax[i] * ax[j] + ay[i] * ay[j] for i, j in entries]
            + [ax[i] * bx + ay[i] * by for i in range(3)]
        )
        return cls(x, y, scale_x, scale_y, normal, present, limit2)

    def take(self, points: NDArray[np.int64]) -> _Views:
        """The views of some of the points."""
        return _Views(
            self.x[:, points],
            self.y[:, points],
            self.scale_x[:, points],
            self.scale_y[:, points],
            self.normal[:, :, points],
            self.present[:, points],
            self.limit2[:, points],
        )


def _solve_normal_equations(normal, dtype=np.float64):
    """``X`` minimizing ``sum (a . X + b)^2``, from ``normal`` (9, ...): the six entries of
    ``sum a a^T`` (00 01 02 11 12 22) and the three of ``sum a b``.

    Solved by the adjugate in ``dtype`` (float32 serves hypotheses: its error grows with the
    condition number, about 1e-6 relative for two views 10 degrees apart). Returns ``(3, ...)`` in
    :data:`_REAL`; NaN where the normal matrix is singular.
    """
    m00, m01, m02, m11, m12, m22, v0, v1, v2 = normal.astype(dtype, copy=False)
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    c11 = m00 * m22 - m02 * m02
    c12 = m01 * m02 - m00 * m12
    c22 = m00 * m11 - m01 * m01
    det = m00 * c00 + m01 * c01 + m02 * c02
    size = m00 + m11 + m22
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        inverse = np.where(np.abs(det) > _SINGULAR * size**3, -1.0 / det, np.nan).astype(dtype)
    solution = np.empty((3, *det.shape), dtype=_REAL)
    solution[0] = (c00 * v0 + c01 * v1 + c02 * v2) * inverse
    solution[1] = (c01 * v0 + c11 * v1 + c12 * v2) * inverse
    solution[2] = (c02 * v0 + c12 * v1 + c22 * v2) * inverse
    return solution
