"""Quality figures: key-press precision, recall and F1, and joint position error.

The key-press figures follow the paper (section 3.2, after Zakka et al. 2023, RoboPianist): for
each frame, TP, FP and FN over the 88 keys between the keys a motion presses and the keys the MIDI
holds down; precision, recall and F1 per frame; each averaged over the frames.

A per-frame figure whose denominator is zero is 1, as RoboPianist's evaluation does (it calls
scikit-learn's ``precision_recall_fscore_support(..., average="binary", zero_division=1)``):

- nothing pressed, nothing held: precision = recall = F1 = 1;
- nothing pressed, something held: precision = 1, recall = 0, F1 = 0;
- something pressed, nothing held: precision = 0, recall = 1, F1 = 0.

F1 is computed as 2 TP / (2 TP + FP + FN), which equals 2 P R / (P + R) wherever that is defined
and is 0 when TP = 0 but the frame is not empty on both sides.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.piano import GRAND, PianoGeometry, pressed_keys
from pipeline.core.skeleton import FINGERTIPS

"""Joint indices of the five fingertips in the MediaPipe hand order (thumb to little finger)."""


@dataclass(frozen=True)
class KeyPressScores:
    """Key-press figures of a motion against the keys held.

    Attributes
    ----------
    precision, recall, f1
        Means of the per-frame figures, in [0, 1]; ``None`` when there are no frames.
    tp, fp, fn
        (F,) int: per frame, keys pressed and held, pressed but not held, held but not pressed.
    frame_precision, frame_recall, frame_f1
        (F,) float: the per-frame figures (see the module docstring for empty frames).
    """

    precision: float | None
    recall: float | None
    f1: float | None
    tp: NDArray[np.int64]
    fp: NDArray[np.int64]
    fn: NDArray[np.int64]
    frame_precision: NDArray[np.float64]
    frame_recall: NDArray[np.float64]
    frame_f1: NDArray[np.float64]

    @property
    def frames(self) -> int:
        """Number of frames scored."""
        return int(self.tp.size)


def key_press_scores(pred: ArrayLike, truth: ArrayLike) -> KeyPressScores:
    """Per-frame precision, recall and F1 of pressed keys, and their means over all frames given.

    Parameters
    ----------
    pred
        (F, K) bool: keys the motion presses (K = 88 for a piano).
    truth
        (F, K) bool: keys the MIDI holds down.

    Returns
    -------
    KeyPressScores
    """
    pred = np.asarray(pred, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if pred.shape != truth.shape or pred.ndim != 2:
        raise ValueError(f"pred and truth must both be (F, K), got {pred.shape} and {truth.shape}")
    tp = np.count_nonzero(pred & truth, axis=1)
    fp = np.count_nonzero(pred & ~truth, axis=1)
    fn = np.count_nonzero(~pred & truth, axis=1)
    precision = _ratio_or_one(tp, tp + fp)
    recall = _ratio_or_one(tp, tp + fn)
    f1 = _ratio_or_one(2 * tp, 2 * tp + fp + fn)
    return KeyPressScores(
        precision=_mean_or_none(precision),
        recall=_mean_or_none(recall),
        f1=_mean_or_none(f1),
        tp=tp,
        fp=fp,
        fn=fn,
        frame_precision=precision,
        frame_recall=recall,
        frame_f1=f1,
    )


def note_frame_span(held: ArrayLike) -> slice:
    """The frames from the first note-on to the last note-off of a key roll.

    Parameters
    ----------
    held
        (F, K) bool: keys held down in each frame.

    Returns
    -------
    slice
        From the first frame in which any key is held to the last such frame, inclusive; an
        empty ``slice(0, 0)`` when no key is ever held. Silent frames inside the span count.
    """
    held = np.asarray(held, dtype=bool)
    sounding = np.flatnonzero(held.any(axis=-1))
    if sounding.size == 0:
        return slice(0, 0)
    return slice(int(sounding[0]), int(sounding[-1]) + 1)


def key_press_scores_during_notes(pred: ArrayLike, held: ArrayLike) -> KeyPressScores:
    """The contract's key-press figures: :func:`key_press_scores` over :func:`note_frame_span`.

    Parameters
    ----------
    pred
        (F, 88) bool: keys the motion presses.
    held
        (F, 88) bool: keys the MIDI holds down, on the same frames.

    Returns
    -------
    KeyPressScores
        Over the span only; its figures are ``None`` when the MIDI holds no key at all.
    """
    pred = np.asarray(pred, dtype=bool)
    held = np.asarray(held, dtype=bool)
    span = note_frame_span(held)
    return key_press_scores(pred[span], held[span])


def motion_pressed_keys(joints: ArrayLike, *, geometry: PianoGeometry = GRAND) -> NDArray[np.bool_]:
    """The keys a two-hand motion presses in each frame.

    Parameters
    ----------
    joints
        (F, 2, 21, 3) joint positions in metres in the piano frame, MediaPipe order; NaN where
        missing (a NaN fingertip presses nothing).
    geometry
        The keyboard.

    Returns
    -------
    (F, 88) bool: the keys under any of the ten fingertips and deeper than the press threshold
    (:func:`pipeline.core.piano.pressed_keys`).
    """
    joints = np.asarray(joints, dtype=float)
    if joints.ndim != 4 or joints.shape[1:] != (2, 21, 3):
        raise ValueError(f"joints must have shape (F, 2, 21, 3), got {joints.shape}")
    tips = joints[:, :, list(FINGERTIPS), :].reshape(joints.shape[0], -1, 3)
    return pressed_keys(tips, geometry=geometry)


def mpjpe_mm(pred: ArrayLike, truth: ArrayLike) -> float | None:
    """Mean per-joint position error in millimetres.

    Parameters
    ----------
    pred, truth
        (..., 3) joint positions in metres, same shape; NaN where missing.

    Returns
    -------
    float or None
        The mean Euclidean distance over the joints finite in both, times 1000; ``None`` when no
        joint is finite in both.
    """
    pred = np.asarray(pred, dtype=float)
    truth = np.asarray(truth, dtype=float)
    if pred.shape != truth.shape or pred.shape[-1:] != (3,):
        raise ValueError(
            f"pred and truth must both be (..., 3), got {pred.shape} and {truth.shape}"
        )
    both = np.isfinite(pred).all(axis=-1) & np.isfinite(truth).all(axis=-1)
    if not both.any():
        return None
    error = np.linalg.norm(pred[both] - truth[both], axis=-1)
    return float(error.mean() * 1000.0)


def _ratio_or_one(numerator: NDArray, denominator: NDArray) -> NDArray[np.float64]:
    """numerator / denominator elementwise, 1 where the denominator is 0."""
    safe = np.where(denominator == 0, 1, denominator)
    return np.where(denominator == 0, 1.0, numerator / safe)


def _mean_or_none(values: NDArray[np.float64]) -> float | None:
    return float(values.mean()) if values.size else None
