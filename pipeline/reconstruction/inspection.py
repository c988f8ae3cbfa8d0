"""The detections a RANSAC inspector lists: those the triangulation rejected and those the user
overrode, as flat columns, with the counts its summary and heat map need.

A ten-minute session has 7.5 million detection slots ``(C, F, 2, 21)`` and a few hundred
thousand listed ones. Building the list takes a few hundred milliseconds, so the application
builds it where it reads the session (in its loader process) and the inspector only draws it;
every figure it shows (rejections per camera, per time bin and row, per frame of a cell) is
counted from the list alone, never from the full masks again. An edit of a few frames replaces
their rows (:meth:`DetectionRows.replace_frames`) instead of listing everything again.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.hand_template import DIGIT_NAMES
from pipeline.core.skeleton import HANDS, JOINTS

#: The groups of joints a coarse heat-map row adds up: the wrist, then the five digits.
GROUP_NAMES: tuple[str, ...] = ("wrist", *DIGIT_NAMES)
#: ``(21,)`` index into :data:`GROUP_NAMES` of each joint (wrist 0; thumb 1-4 -> 1; ...).
GROUP_OF_JOINT: NDArray[np.intp] = np.array([0, *np.repeat(np.arange(1, 6), 4)], dtype=np.intp)


class Override(enum.IntEnum):
    """What the user said of a listed detection."""

    NONE = 0
    FORCED_IN = 1
    FORCED_OUT = 2


@dataclass(frozen=True)
class DetectionRows:
    """The listed detections as ``(N,)`` columns in canonical order (frame, camera, hand, joint).

    Attributes
    ----------
    frame, camera, hand, joint, finger
        ``(N,)`` intp: where each detection is (finger: index into :data:`GROUP_NAMES`).
    error, score
        ``(N,)`` float64 reprojection error (px, NaN where there is none) and detector score.
    override
        ``(N,)`` int8 :class:`Override`.
    rejected
        ``(N,)`` bool: RANSAC left it out and the user did not force it out (a detection forced
        out is counted apart, not as a rejection).
    detected
        ``(C,)`` int64: every detection of each camera, listed or not (for the shares).
    frame_count
        ``F``, the frames of the common timeline.
    worst_first
        ``(N,)`` intp: the rows by reprojection error, largest first, those without one last,
        ties in canonical order (the inspector's first view), when worked out ahead
        (:meth:`with_worst_first`); else ``None``.
    """

    frame: NDArray[np.intp]
    camera: NDArray[np.intp]
    hand: NDArray[np.intp]
    joint: NDArray[np.intp]
    finger: NDArray[np.intp]
    error: NDArray[np.float64]
    score: NDArray[np.float64]
    override: NDArray[np.int8]
    rejected: NDArray[np.bool_]
    detected: NDArray[np.int64]
    frame_count: int
    worst_first: NDArray[np.intp] | None = None

    @classmethod
    def empty(cls, cameras: int = 0, frame_count: int = 0) -> DetectionRows:
        none = np.zeros((cameras, frame_count, HANDS, JOINTS), dtype=bool)
        return list_detections(none, none, none.astype(float), none.astype(float))

    def __len__(self) -> int:
        return int(self.frame.size)

    @property
    def camera_count(self) -> int:
        return int(self.detected.size)

    def rejected_per_camera(self) -> NDArray[np.int64]:
        """``(C,)`` RANSAC rejections of each camera."""
        return np.bincount(self.camera[self.rejected], minlength=self.camera_count)

    def shares(self) -> NDArray[np.float64]:
        """``(C,)`` the share of each camera's detections that were rejected (NaN: none)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(
                self.detected > 0, self.rejected_per_camera() / np.maximum(self.detected, 1), np.nan
            )

    def count(self, override: Override) -> int:
        """How many listed detections carry ``override``."""
        return int(np.count_nonzero(self.override == override))

    def by_error(self, descending: bool) -> NDArray[np.intp]:
        """``(N,)`` the rows by reprojection error (those without one last, ties in canonical
        order)."""
        if descending and self.worst_first is not None:
            return self.worst_first
        key = -self.error if descending else self.error
        return np.argsort(np.where(np.isnan(key), np.inf, key), kind="stable")

    def with_worst_first(self) -> DetectionRows:
        """These rows with :attr:`worst_first` worked out (a sort of every row: done where the
        session is read, not where it is shown)."""
        return dataclasses.replace(self, worst_first=self.by_error(descending=True))

    def replace_frames(self, frames: ArrayLike, new: DetectionRows) -> DetectionRows:
        """These rows with those of ``frames`` listed again.

        ``frames`` are distinct, increasing common frames; ``new`` lists the arrays cut to
        them (its frame ``i`` is ``frames[i]``), as after an edit of verdicts or inliers there:
        the detections themselves, and so the per-camera counts, are the same.
        """
        frames = np.asarray(frames, dtype=np.intp)
        edited = np.zeros(self.frame_count, dtype=bool)
        edited[frames] = True
        keep = ~edited[self.frame]
        moved = dataclasses.replace(new, frame=frames[new.frame])
        # Canonical order is frame-major and the kept rows hold none of these frames: each new
        # row goes in before the first kept row of a later frame (linear, no sort).
        at = np.searchsorted(self.frame[keep], moved.frame, side="left")
        columns = {
            name: np.insert(getattr(self, name)[keep], at, getattr(moved, name))
            for name in _COLUMNS
        }
        return DetectionRows(**columns, detected=self.detected, frame_count=self.frame_count)


_COLUMNS = ("frame", "camera", "hand", "joint", "finger", "error", "score", "override", "rejected")


def list_detections(
    detected: ArrayLike,
    inliers: ArrayLike,
    reproj_error: ArrayLike,
    score: ArrayLike,
    forced_in: ArrayLike | None = None,
    forced_out: ArrayLike | None = None,
) -> DetectionRows:
    """The rejected and the overridden detections of a triangulation.

    Parameters
    ----------
    detected, inliers
        ``(C, F, 2, 21)`` bool: a detection exists; the triangulation used it.
    reproj_error, score
        ``(C, F, 2, 21)`` reprojection error (px, NaN where none) and detector score.
    forced_in, forced_out
        ``(C, F, 2, 21)`` bool: the user's overrides (none by default; forced out wins where
        both are set). Only detections count: an override of a missing one is not listed.
    """
    detected = np.asarray(detected, dtype=bool)
    inliers = np.asarray(inliers, dtype=bool)
    none = np.zeros(detected.shape, dtype=bool)
    forced_in = detected & (none if forced_in is None else np.asarray(forced_in, dtype=bool))
    forced_out = detected & (none if forced_out is None else np.asarray(forced_out, dtype=bool))
    listed = detected & (~inliers | forced_in | forced_out)
    # Frame-major, so that np.nonzero yields the canonical order without a sort.
    frame, camera, hand, joint = np.nonzero(listed.transpose(1, 0, 2, 3))
    where = (camera, frame, hand, joint)
    out, into = forced_out[where], forced_in[where]
    override = np.where(out, Override.FORCED_OUT, np.where(into, Override.FORCED_IN, 0))
    return DetectionRows(
        frame=frame,
        camera=camera,
        hand=hand,
        joint=joint,
        finger=GROUP_OF_JOINT[joint],
        error=np.asarray(reproj_error)[where].astype(np.float64),
        score=np.asarray(score)[where].astype(np.float64),
        override=override.astype(np.int8),
        rejected=~inliers[where] & ~out,
        detected=detected.sum(axis=(1, 2, 3), dtype=np.int64),
        frame_count=int(detected.shape[1]),
    )


def rejections_per_bin(
    rows: DetectionRows, bin_starts: NDArray[np.intp], by_joint: bool
) -> NDArray[np.int64]:
    """RANSAC rejections per (camera, hand, row group) and time bin.

    Parameters
    ----------
    rows
        The listed detections.
    bin_starts
        ``(B,)`` the first frame of each bin, increasing from 0.
    by_joint
        Row groups are the 21 joints; else the 6 of :data:`GROUP_NAMES`.

    Returns
    -------
    ``(C, 2, G, B)`` counts, ``G`` 21 or 6.
    """
    groups = JOINTS if by_joint else len(GROUP_NAMES)
    chosen = rows.rejected
    group = (rows.joint if by_joint else rows.finger)[chosen]
    time_bin = np.searchsorted(bin_starts, rows.frame[chosen], side="right") - 1
    shape = (rows.camera_count, HANDS, groups, len(bin_starts))
    cell = np.ravel_multi_index((rows.camera[chosen], rows.hand[chosen], group, time_bin), shape)
    return np.bincount(cell, minlength=int(np.prod(shape))).reshape(shape)


def rejections_per_frame(
    rows: DetectionRows, camera: int, hand: int, group: int, by_joint: bool, frames: range
) -> NDArray[np.int64]:
    """``(len(frames),)`` RANSAC rejections of one heat-map row in each of ``frames``."""
    groups = rows.joint if by_joint else rows.finger
    chosen = rows.rejected & (rows.camera == camera) & (rows.hand == hand) & (groups == group)
    frame = rows.frame[chosen]
    frame = frame[(frame >= frames.start) & (frame < frames.stop)] - frames.start
    return np.bincount(frame, minlength=len(frames))
