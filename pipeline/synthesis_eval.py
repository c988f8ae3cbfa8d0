"""``main.py evaluate OUT`` on a synthesis result folder: the contract's JSON of kind "synthesis".

Beside the contract's keys, ``quality`` (of the result's motion and of each reference) holds
the measures of :mod:`pipeline.synthesis.quality`: joint limits, fingertips inside keys not held,
jerk, hands intersecting.

Key-press figures as for captures (:func:`pipeline.core.metrics.key_press_scores_during_notes`):
per frame from the first note-on to the last note-off of ``score.mid``, the keys the motion's
fingertips press against the keys the score holds. For a kinematic result the figures are the
result's ``motion.pkl`` (``source`` "fingertips"); each reference is scored as it is (``f1``)
and after the capture's MIDI-based IK (:func:`pipeline.reconstruction.midi_ik.run_ik`) applied to
its hand parameters with no move limit (``f1_after_ik``): the kinematic reference the physics
starts from.

This module sits above :mod:`pipeline.synthesis` and :mod:`pipeline.reconstruction`, which never
import each other.
"""

from __future__ import annotations

import math
import os
from typing import Any

import numpy as np
import torch

from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys, mpjpe_mm
from pipeline.core.midi import Notes, piano_roll
from pipeline.core.progress import Progress, no_progress
from pipeline.core.rotations import matrix_to_axis_angle
from pipeline.core.skeleton import FINGERTIPS
from pipeline.data.dataset import FPS, DatasetPiece
from pipeline.reconstruction.midi_ik import run_ik
from pipeline.synthesis.quality import motion_quality
from pipeline.synthesis.result import read_result

__all__ = ["evaluate_synthesis", "is_synthesis_result", "key_press_figures", "report_lines"]


def is_synthesis_result(folder: str | os.PathLike[str]) -> bool:
    """Whether ``folder`` holds a ``synthesis.json``."""
    from pipeline.synthesis.result import RESULT_FILE

    return os.path.isfile(os.path.join(folder, RESULT_FILE))


def key_press_figures(joints: np.ndarray, notes: Notes) -> dict[str, float | None]:
    """Precision, recall and F1 of the keys (F, 2, 21, 3) joints press against ``notes``."""
    pressed = motion_pressed_keys(joints)
    held = piano_roll(notes, FPS, len(joints))
    scores = key_press_scores_during_notes(pressed, held)
    return {"precision": scores.precision, "recall": scores.recall, "f1": scores.f1}


def evaluate_synthesis(
    folder: str | os.PathLike[str],
    *,
    ik: bool = True,
    pianist: bool = False,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """The contract's ``evaluate --json`` object for a synthesis result folder.

    Parameters
    ----------
    folder
        The result folder.
    ik
        Also run the MIDI-based IK on each reference (``f1_after_ik``; ``None`` without).
    pianist
        Also perform the score with the virtual pianist and give each motion's distance to it
        (``pianist``: MPJPE of the fingertips and wrists, mm); about as long as the corpus
        mode takes for the score.
    progress
        Reports (one part per reference).

    Raises
    ------
    InputError
        The folder or one of its files is bad.
    """
    progress = progress or no_progress()
    result = read_result(folder)
    figures = key_press_figures(result.motion.joints, result.notes)
    references = {}
    count = max(len(result.references), 1)
    for k, (name, piece) in enumerate(result.references.items()):
        part = progress.part(k / count, (k + 1) / count, name)
        after = _after_ik(piece, result.notes, part)["f1"] if ik else None
        references[name] = {
            "f1": key_press_figures(piece.joints, result.notes)["f1"],
            "f1_after_ik": after,
            "quality": _quality(piece, result.notes),
        }
    extra = {}
    if pianist:
        progress(0.9, "the virtual pianist plays the score")
        extra["pianist"] = _pianist_distances(result)
    progress(1.0, "evaluated")
    return {
        "kind": "synthesis",
        "method": result.manifest.get("method"),
        "frames": len(result.motion.joints),
        "source": "fingertips",
        **figures,
        "references": references,
        "quality": _quality(result.motion, result.notes),
        **extra,
    }


#: The joints whose distance to the virtual pianist's is measured: the wrist and fingertips.
_TIPS_AND_WRIST = (0, *FINGERTIPS)


def _pianist_distances(result) -> dict[str, Any]:
    """MPJPE (mm) of the fingertips and wrists of the result and each reference against the
    virtual pianist's performance of ``score.mid``, on the score's clock."""
    from pipeline.synthetic.corpus import LEAD_IN_S, perform_score, score_from_midi

    score = score_from_midi(result.folder / str(result.manifest.get("score", "score.mid")))
    played = perform_score(score)
    # The pianist plays the first note at LEAD_IN_S: score time t is its t + shift.
    shift = LEAD_IN_S - float(score.notes.onset_s.min())
    truth = _resample(played.joints, np.arange(len(result.motion.joints)) / FPS + shift)
    pick = list(_TIPS_AND_WRIST)

    def distance(joints: np.ndarray) -> float | None:
        return mpjpe_mm(np.asarray(joints)[:, :, pick], truth[:, :, pick])

    return {
        "mpjpe_mm": distance(result.motion.joints),
        "references": {name: distance(p.joints) for name, p in result.references.items()},
        "pianist_f1": played.f1,
    }


def _resample(joints: np.ndarray, times: np.ndarray) -> np.ndarray:
    """(F', 2, 21, 3) joints at 59.94 fps, linearly interpolated at ``times`` (NaN outside)."""
    position = times * FPS
    below = np.floor(position).astype(np.int64)
    inside = (below >= 0) & (below + 1 < len(joints))
    below = np.clip(below, 0, len(joints) - 2)
    weight = (position - below)[:, None, None, None]
    out = joints[below] * (1 - weight) + joints[below + 1] * weight
    out[~inside] = np.nan
    return out


def _quality(piece: DatasetPiece, notes: Notes) -> dict[str, Any]:
    """:func:`pipeline.synthesis.quality.motion_quality` of a motion against the score."""
    held = piano_roll(notes, FPS, len(piece.joints))
    return motion_quality(piece.joints, piece.mano, held)


def _after_ik(piece: DatasetPiece, notes: Notes, progress: Progress) -> dict[str, float | None]:
    """Key-press figures of a reference after MIDI-based IK with no move limit."""
    left, right = piece.mano
    rotations = np.stack([left.global_rotation, right.global_rotation], axis=1)
    orient = matrix_to_axis_angle(torch.from_numpy(rotations.astype(np.float64))).numpy()
    fit = {
        "joints": piece.joints,
        "global_orient": orient.astype(np.float32),
        "pose": np.stack([left.pose, right.pose], axis=1),
        "transl": np.stack([left.global_translation, right.global_translation], axis=1),
        "betas": np.stack([left.shape, right.shape]),
    }
    corrected = run_ik(fit, notes, FPS, max_move_m=math.inf, progress=progress)
    return key_press_figures(corrected.joints, notes)


def report_lines(report: dict[str, Any]) -> list[str]:
    """The figures for people, one line each."""

    def show(value: float | None) -> str:
        return "n/a" if value is None else f"{value:.3f}"

    lines = [
        f"synthesis ({report['method']}), {report['frames']} frames, keys from "
        f"{report['source']}: precision {show(report['precision'])}, recall "
        f"{show(report['recall'])}, F1 {show(report['f1'])}"
    ]
    for name, figures in report["references"].items():
        lines.append(
            f"reference {name}: F1 {show(figures['f1'])}, after MIDI-based IK "
            f"{show(figures['f1_after_ik'])}"
        )
    quality = report["quality"]
    jerk = quality["jerk_m_per_s3"]
    lines.append(
        f"motion: {quality['joint_limits']['share']:.1%} of hand-frames beyond a joint limit "
        f"(at most {quality['joint_limits']['max_excess_deg']:.1f} deg), fingertips inside keys "
        f"not held {quality['tips_in_unheld_keys']:.2%}, jerk "
        f"{'n/a' if jerk is None else f'{jerk:.0f}'} m/s^3, hands intersecting in "
        f"{quality['hands_intersect']:.1%} of frames"
    )
    if "pianist" in report:
        distances = report["pianist"]
        lines.append(
            f"distance to the virtual pianist (fingertips and wrists): "
            f"{show_mm(distances['mpjpe_mm'])} (its own F1 {show(distances['pianist_f1'])})"
        )
    return lines


def show_mm(value: float | None) -> str:
    return "n/a" if value is None else f"{value:.1f} mm"
