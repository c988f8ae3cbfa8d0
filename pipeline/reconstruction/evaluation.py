"""``main.py evaluate SESSION --json``: every quality figure of the contract.

Figures that need a stage's result are ``null`` until that stage has run; the ground-truth figures
(``f1_ground_truth``, the MPJPEs, the outlier and sync figures) only for synthetic sessions, which
hold ``ground_truth/``. Key-press figures follow the contract: per frame from the first note-on to
the last note-off on the common timeline, the keys the motion presses against the keys the MIDI
holds (the MIDI placed with the session's current ``midi_offset_s``), averaged over those frames.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.errors import InputError
from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys, mpjpe_mm
from pipeline.core.midi import Notes, piano_roll
from pipeline.core.npz_io import read_npz
from pipeline.core.rigid import apply_rigid, invert_rigid, rigid_problem, rotation_angle_deg
from pipeline.data.capture import Capture, load_capture
from pipeline.data.layout import (
    FILTERED_FILE,
    FIT_FILE,
    IK_FILE,
    KEYPOINTS3D_FILE,
    PLANTED_OUTLIERS_FILE,
    TRUE_JOINTS_FILE,
    TRUE_REGISTRATION_FILE,
    TRUE_SYNC_FILE,
    ground_truth_file,
    results_file,
)

STAGE_JOINTS = {
    "triangulated": (KEYPOINTS3D_FILE, "xyz"),
    "filtered": (FILTERED_FILE, "xyz"),
    "fitted": (FIT_FILE, "joints"),
    "ik": (IK_FILE, "joints"),
}
"""The contract's MPJPE names, with the result file and array that hold those joints."""


def evaluate_session(
    path: str | os.PathLike[str], *, capture: Capture | None = None
) -> dict[str, Any]:
    """The contract's ``evaluate --json`` object for the session at ``path``.

    ``capture``, when given, is the session as it is being edited (its MIDI offset is used).
    """
    capture = load_capture(path) if capture is None else capture
    root = capture.session.root
    truth = _ground_truth(root)
    frames = _frame_count(capture, truth)
    stages = {name: _joints(root, file, key) for name, (file, key) in STAGE_JOINTS.items()}
    held = _held_keys(capture, capture.session.sync.midi_offset_s, frames)
    before = _key_press(stages["fitted"], held)
    after = _key_press(stages["ik"], held)
    report: dict[str, Any] = {
        "frames": frames,
        "f1_ground_truth": None,
        "precision_before_ik": before[0],
        "recall_before_ik": before[1],
        "f1_before_ik": before[2],
        "precision_after_ik": after[0],
        "recall_after_ik": after[1],
        "f1_after_ik": after[2],
        "mpjpe_mm": {name: None for name in stages},
        "outliers": {"planted": None, "rejected": None, "recall": None, "inliers_kept": None},
        "sync_error": {"camera_frames_max": None, "midi_ms": None},
    }
    if truth is not None:
        _add_ground_truth_figures(report, capture, truth, stages, frames)
    return _finite_or_null(report)


def _ground_truth(root: Path) -> dict[str, Any] | None:
    joints_path = ground_truth_file(root, TRUE_JOINTS_FILE)
    if not joints_path.parent.is_dir():
        return None
    joints = _joint_array(joints_path, read_npz(joints_path, ["xyz"])["xyz"], "xyz")
    sync = _true_sync(ground_truth_file(root, TRUE_SYNC_FILE))
    outliers = None
    outliers_path = ground_truth_file(root, PLANTED_OUTLIERS_FILE)
    if outliers_path.is_file():
        outliers = {
            name: np.asarray(array, dtype=bool) for name, array in read_npz(outliers_path).items()
        }
    return {"joints": joints, "sync": sync, "outliers": outliers}


#: The point of the piano frame (m) where the registration's position error is measured: the
#: middle of the keyboard's playing surface.
KEYBOARD_CENTRE_M = (0.0, 0.075, 0.0)


def registration_report(
    path: str | os.PathLike[str], *, capture: Capture | None = None
) -> dict[str, Any]:
    """The piano registration's figures (beside the contract's object, which they do not join):
    the session's unit, the median residual of ``registration.json`` (mm), and for a
    synthetic session the registered keyboard's error against the true pose: its centre's
    distance (mm) and the rotation (degrees)."""
    from pipeline.reconstruction.registration import read_registration

    capture = load_capture(path) if capture is None else capture
    root = capture.session.root
    found = read_registration(root)
    residual = found.get("median_residual_mm") if isinstance(found, dict) else None
    report = {
        "units": capture.session.units or "m",
        "median_residual_mm": residual if _is_number(residual) else None,
        "translation_error_mm": None,
        "rotation_error_deg": None,
    }
    if ground_truth_file(root, TRUE_JOINTS_FILE).parent.is_dir():
        truth = _true_pose(ground_truth_file(root, TRUE_REGISTRATION_FILE))
        error = capture.session.world_to_piano @ invert_rigid(truth)  # piano to piano
        centre = np.asarray(KEYBOARD_CENTRE_M)
        moved = apply_rigid(error, centre) - centre
        report["translation_error_mm"] = 1000 * float(np.linalg.norm(moved))
        report["rotation_error_deg"] = rotation_angle_deg(error)
    return report


def registration_lines(report: dict[str, Any]) -> list[str]:
    """:func:`registration_report` as lines for a person."""
    line = f"{'piano registration':<22}units {report['units']}"
    if report["median_residual_mm"] is not None:
        line += f", onsets {report['median_residual_mm']:.1f} mm from their keys (median)"
    if report["translation_error_mm"] is not None:
        line += (
            f"; {report['translation_error_mm']:.2f} mm and "
            f"{report['rotation_error_deg']:.2f} deg from the truth"
        )
    return [line]


#: A detected hand is taken to show the true hand whose projected joints lie nearest (median
#: over its joints) when that is within this many pixels at 1920 px width...
IDENTITY_GATE_PX_AT_1920 = 60.0
#: ... and less than this share of the distance to the other true hand.
IDENTITY_CLEAR_SHARE = 0.5


def hand_identity_report(
    path: str | os.PathLike[str], *, capture: Capture | None = None
) -> dict[str, Any]:
    """How the triangulation labelled the detector's hands (beside the contract's object):
    per camera-frame on the common timeline, ``relabelled`` counts the detected hands it gave
    to the other hand and ``set_aside`` those it dropped as a hand found twice. For a synthetic
    session, against the true hands each detection shows (its nearest true hand projected):
    ``swapped`` the detections labelled with the wrong hand, ``corrected`` those of them given
    to the right one, ``miscorrected`` right labels changed, ``doubles`` detections of a hand
    that the other label of the camera-frame shows too. ``None`` figures until triangulated."""
    from pipeline.data.keypoints2d import load_keypoints2d
    from pipeline.reconstruction.triangulation import common_timeline_detections, read_keypoints3d

    capture = load_capture(path) if capture is None else capture
    root = capture.session.root
    report = dict.fromkeys(
        ("relabelled", "set_aside", "swapped", "corrected", "miscorrected", "doubles")
    )
    if not results_file(root, KEYPOINTS3D_FILE).is_file():
        return report
    result = read_keypoints3d(root, capture.calibration)
    own = np.arange(2)
    given = own if result.detection_hands is None else result.detection_hands  # (C, F, 2)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    detections = common_timeline_detections(capture, keypoints)
    frames = min(detections.frame_count, len(result.xyz))
    detected = (detections.score[:, :frames] > 0).any(axis=-1)  # (C, F, 2)
    given = np.broadcast_to(given, (*detected.shape[:2], 2))[:, :frames]
    report["relabelled"] = int((detected & (given == own[::-1])).sum())
    report["set_aside"] = int((detected & (given < 0)).sum())
    truth_path = ground_truth_file(root, TRUE_JOINTS_FILE)
    if truth_path.parent.is_dir():
        truth = _joint_array(truth_path, read_npz(truth_path, ["xyz"])["xyz"], "xyz")
        shows = _true_hands_shown(capture, detections.xy[:, :frames], truth[:frames])
        report |= _identity_against_truth(shows, detected, given)
    return report


def _true_hands_shown(capture: Capture, xy: NDArray, truth: NDArray) -> NDArray[np.int64]:
    """``(C, F, 2)`` the true hand each detected hand shows (-1: neither clearly)."""
    shows = np.full(xy.shape[:3], -1, dtype=np.int64)
    for c, camera in enumerate(capture.calibration):
        frames = min(len(truth), xy.shape[1])
        projected = camera.project(truth[:frames])  # (F, 2, 21, 2)
        with np.errstate(invalid="ignore"):
            gap = np.linalg.norm(xy[c, :frames, :, None] - projected[:, None], axis=-1)
            gap = np.nanmedian(np.where(np.isnan(gap), np.inf, gap), axis=-1)  # (F, s, k)
        near, far = gap.min(axis=-1), gap.max(axis=-1)
        gate = IDENTITY_GATE_PX_AT_1920 * camera.size[0] / 1920
        clear = (near < gate) & (near < IDENTITY_CLEAR_SHARE * far)
        shows[c, :frames] = np.where(clear, gap.argmin(axis=-1), -1)
    return shows


def _identity_against_truth(shows, detected, given) -> dict[str, int]:
    own = np.arange(2)
    known = detected & (shows >= 0)
    double = known & (shows == shows[..., ::-1]) & detected[..., ::-1]
    swapped = known & (shows != own) & ~double
    return {
        "swapped": int(swapped.sum()),
        "corrected": int((swapped & (given == shows)).sum()),
        "miscorrected": int((known & (shows == own) & ~double & (given != own)).sum()),
        "doubles": int(double.sum()),
    }


def hand_identity_lines(report: dict[str, Any]) -> list[str]:
    """:func:`hand_identity_report` as lines for a person (nothing before triangulation)."""
    if report["relabelled"] is None:
        return []
    line = (
        f"{'hand labels':<22}{report['relabelled']:,} detected hands given to the other hand, "
        f"{report['set_aside']:,} set aside as found twice"
    )
    if report["swapped"] is not None:
        share = report["corrected"] / report["swapped"] if report["swapped"] else 1.0
        line += (
            f"; of {report['swapped']:,} swapped by the detector {share:.1%} corrected, "
            f"{report['miscorrected']:,} right labels changed, {report['doubles']:,} doubles"
        )
    return [line]


def _true_pose(path: Path) -> NDArray[np.float64]:
    """``ground_truth/registration.json``'s ``world_to_piano`` (4, 4); the identity without it
    (the generator's calibration is in the piano frame)."""
    if not path.is_file():
        return np.eye(4)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as error:
        raise InputError(path, f"cannot be read as JSON ({type(error).__name__})") from None
    value = data.get("world_to_piano") if isinstance(data, dict) else None
    problem = rigid_problem(value) if value is not None else "needs 'world_to_piano' (4x4)"
    if problem is not None:
        raise InputError(path, f"'world_to_piano' {problem}")
    return np.asarray(value, dtype=np.float64)


def _true_sync(path: Path) -> dict[str, Any]:
    """``ground_truth/sync.json``: ``{"camera_offsets": {camera: frames}, "midi_offset_s": s}``."""
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise InputError(path, "no such file (the ground truth's offsets)") from None
    except (OSError, UnicodeDecodeError, ValueError, RecursionError) as error:
        raise InputError(path, f"cannot be read as JSON ({type(error).__name__})") from None
    offsets = data.get("camera_offsets") if isinstance(data, dict) else None
    midi = data.get("midi_offset_s") if isinstance(data, dict) else None
    if not isinstance(offsets, dict) or not all(_is_number(v) for v in offsets.values()):
        raise InputError(path, "needs 'camera_offsets': {camera: frames}")
    if not _is_number(midi):
        raise InputError(path, "needs 'midi_offset_s' (seconds)")
    return {
        "camera_offsets": {str(k): float(v) for k, v in offsets.items()},
        "midi_offset_s": float(midi),
    }


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)


def _joint_array(path: Path, array: NDArray, key: str) -> NDArray[np.float64]:
    """``(F, 2, 21, 3)`` float joints, or an input error naming the file."""
    if array.ndim != 4 or array.shape[1:] != (2, 21, 3) or array.dtype.kind not in "fiu":
        raise InputError(
            path,
            f"{key!r} must be a (frames, 2, 21, 3) array of numbers, "
            f"got {array.dtype} {array.shape}",
        )
    return np.asarray(array, dtype=np.float64)


def _frame_count(capture: Capture, truth) -> int:
    """Frames of the common timeline (the contract: the reference camera's frame count; without
    keypoints, the ground truth's, or the frames of the latest result, as for an imported
    dataset piece)."""
    session = capture.session
    keypoints = session.keypoints2d_path
    if keypoints is not None and keypoints.is_file():
        key = f"{session.cameras[0]}/score"
        arrays = read_npz(keypoints)
        if key in arrays:
            frames = int(arrays[key].shape[0]) if arrays[key].ndim else 0
            if frames == 0:
                raise InputError(keypoints, f"{key!r} holds no frames: nothing to evaluate")
            return frames
    if truth is not None:
        return int(truth["joints"].shape[0])
    for file, key in reversed(list(STAGE_JOINTS.values())):
        joints = _joints(session.root, file, key)
        if joints is not None:
            return len(joints)
    raise InputError(
        session.json_path, "cannot tell the number of frames: no keypoints2d and no results"
    )


def _joints(root: Path, file: str, key: str) -> NDArray[np.float64] | None:
    path = results_file(root, file)
    if not path.is_file():
        return None
    return _joint_array(path, read_npz(path, [key])[key], key)


def _held_keys(capture: Capture, midi_offset_s: float, frames: int) -> NDArray[np.bool_]:
    return held_keys(capture.performance.notes, midi_offset_s, capture.session.fps, frames)


def held_keys(notes: Notes, midi_offset_s: float, fps: float, frames: int) -> NDArray[np.bool_]:
    """``(frames, 88)`` bool: the keys the MIDI holds at each common frame (its notes on the
    keyboard, MIDI time ``tau`` placed at common time ``tau + midi_offset_s``)."""
    notes = notes[notes.on_keyboard].shifted(midi_offset_s)
    return piano_roll(notes, fps, frames)


def _key_press(joints, held) -> tuple[float | None, float | None, float | None]:
    if joints is None:
        return None, None, None
    frames = min(len(joints), len(held))
    scores = key_press_scores_during_notes(motion_pressed_keys(joints[:frames]), held[:frames])
    return scores.precision, scores.recall, scores.f1


def _add_ground_truth_figures(report, capture: Capture, truth, stages, frames: int) -> None:
    true_joints = truth["joints"]
    true_sync = truth["sync"]
    held = _held_keys(capture, float(true_sync["midi_offset_s"]), len(true_joints))
    report["f1_ground_truth"] = _key_press(true_joints, held)[2]
    for name, joints in stages.items():
        if joints is not None:
            count = min(len(joints), len(true_joints))
            report["mpjpe_mm"][name] = mpjpe_mm(joints[:count], true_joints[:count])
    sync = capture.session.sync
    report["sync_error"]["camera_frames_max"] = max(
        abs(sync.camera_offsets[c] - float(true_sync["camera_offsets"].get(c, 0.0)))
        for c in capture.session.cameras
    )
    report["sync_error"]["midi_ms"] = abs(sync.midi_offset_s - true_sync["midi_offset_s"]) * 1e3
    if truth["outliers"] is not None:
        report["outliers"] = _outlier_figures(capture, truth["outliers"], frames)


def _outlier_figures(capture: Capture, planted: dict[str, NDArray], frames: int):
    """How the triangulation's inlier masks treat the detections corrupted on purpose.

    A detection of camera ``c`` at common frame ``f`` comes from video frame
    ``round(f + offset_c)`` (with the session's offsets); it is planted when that video frame's
    detection was corrupted.
    """
    path = results_file(capture.session.root, KEYPOINTS3D_FILE)
    if not path.is_file():
        return {"planted": None, "rejected": None, "recall": None, "inliers_kept": None}
    inliers = np.asarray(read_npz(path, ["inliers"])["inliers"], dtype=bool)
    cameras = capture.session.cameras
    keypoints = capture.session.keypoints2d_path
    scores = read_npz(keypoints, [f"{c}/score" for c in cameras])
    scores = {c: np.asarray(scores[f"{c}/score"]) for c in cameras}
    missing = [c for c in cameras if c not in planted]
    if missing:
        outliers = ground_truth_file(capture.session.root, PLANTED_OUTLIERS_FILE)
        raise InputError(outliers, f"has no array for camera {missing[0]!r}")
    wrong = [c for c in cameras if planted[c].shape != scores[c].shape]
    if wrong:
        outliers = ground_truth_file(capture.session.root, PLANTED_OUTLIERS_FILE)
        raise InputError(
            outliers,
            f"{wrong[0]!r} must have the shape of its keypoints' scores "
            f"{scores[wrong[0]].shape}, got {planted[wrong[0]].shape}",
        )
    if inliers.ndim != 4 or inliers.shape[0] != len(cameras) or inliers.shape[1] < frames:
        raise InputError(
            path, f"'inliers' must be ({len(cameras)}, {frames}, 2, 21), got {inliers.shape}"
        )
    planted_total = rejected = good_total = good_kept = 0
    for index, camera in enumerate(capture.session.cameras):
        video_frame = np.round(np.arange(frames) + capture.session.sync.camera_offsets[camera])
        valid = (video_frame >= 0) & (video_frame < len(scores[camera]))
        source = video_frame[valid].astype(np.int64)
        detected = scores[camera][source] > 0
        corrupted = planted[camera][source] & detected
        used = inliers[index, :frames][valid]
        planted_total += int(corrupted.sum())
        rejected += int((corrupted & ~used).sum())
        good = detected & ~corrupted
        good_total += int(good.sum())
        good_kept += int((good & used).sum())
    return {
        "planted": planted_total,
        "rejected": rejected,
        "recall": rejected / planted_total if planted_total else None,
        "inliers_kept": good_kept / good_total if good_total else None,
    }


def _finite_or_null(value):
    """JSON has no NaN: replace non-finite numbers (and numpy scalars) recursively."""
    if isinstance(value, dict):
        return {k: _finite_or_null(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def report_lines(report: dict[str, Any]) -> list[str]:
    """The figures of :func:`evaluate_session` as lines for a person (``n/a`` for ``null``)."""

    def number(value, form: str = "{:.3f}") -> str:
        return "n/a" if value is None else form.format(value)

    lines = [f"{report['frames']} frames on the common timeline"]
    lines.append(f"{'key presses':<22}{'precision':>10}{'recall':>10}{'F1':>10}")
    for name, key in (("before IK", "before_ik"), ("after IK", "after_ik")):
        figures = [number(report[f"{kind}_{key}"]) for kind in ("precision", "recall", "f1")]
        lines.append(f"  {name:<20}" + "".join(f"{text:>10}" for text in figures))
    if report["f1_ground_truth"] is not None:
        lines.append(f"  {'true motion':<20}{'':>20}{number(report['f1_ground_truth']):>10}")
    mpjpe = report["mpjpe_mm"]
    if any(value is not None for value in mpjpe.values()):
        names = {"ik": "after IK"}
        shown = ", ".join(
            f"{names.get(name, name)} {number(v, '{:.2f}')}" for name, v in mpjpe.items()
        )
        lines.append(f"{'joint error (mm)':<22}{shown}")
    outliers = report["outliers"]
    if outliers["planted"] is not None:
        lines.append(
            f"{'planted outliers':<22}{number(outliers['recall'], '{:.1%}')} of "
            f"{outliers['planted']:,} rejected, {number(outliers['inliers_kept'], '{:.1%}')} "
            "of the good detections kept"
        )
    sync = report["sync_error"]
    if sync["camera_frames_max"] is not None or sync["midi_ms"] is not None:
        lines.append(
            f"{'sync error':<22}cameras {number(sync['camera_frames_max'], '{:.4f}')} frames "
            f"at most, MIDI {number(sync['midi_ms'], '{:.3f}')} ms"
        )
    return lines
