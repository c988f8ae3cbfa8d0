"""Music-based motion retrieval (paper section 4.2): a reference motion for a new score.

1. The score's binary roll (:func:`pipeline.core.midi.piano_roll`, frames at 59.94 fps, frame 0 at
   time 0) is cut into windows of 30 frames, stride 1 (a score shorter than 30 frames is padded
   with silence).
2. Each window gets its exact nearest dataset window, eq. 4 (:func:`.search.search`): least
   squared L2 distance, ties to the lowest store index, never a window across two pieces.
3. **Segments.** The score's frames are cut into stretches, each played by one window's match:
   at a cut at frame ``f``, of the windows starting at most 14 frames before ``f`` (so that at
   least 16 of their frames lie ahead), the one whose match differs least from the score over
   the frames it would play (keys per frame; the latest on ties, which reaches farthest) plays
   to its last frame, where the next cut falls; the last window plays to the end. Segments on
   one stretch of one piece (the same offset between score and store frames) join into one
   :class:`Clip`.
4. **Blends.** At each cut the two clips cross-fade over ``2 h`` frames (``h`` =
   :data:`BLEND_FRAMES`, 0.13 s in all), the incoming share rising linearly; each window is
   extended up to ``h`` frames past its ends for it, never out of its piece. Joints and
   translations are averaged; rotations (wrist and the 15 finger joints) are averaged as
   matrices and projected back onto rotations (chordal mean). Away from cuts every frame is the
   store's own, copied.
5. **Windows with no notes** match the lightest dataset window, the first one without a key
   down (a piece's lead-in, where the hands come to the keys): rests longer than half a second
   show that stretch, faded in and out like any clip.
6. **Hand shape.** Each hand's shape is that of the piece supplying most of its frames. The
   joints are the dataset's own (blended), so where clips come from hands of other shapes the
   parameters with this shape reproduce them only approximately; stores of one subject (the
   default one) have one shape.

Per frame the result names its source: the store piece and frame of its segment's window
(``source_piece``, ``source_frame``) and that source's share of the frame (1 away from cuts).
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.midi import Notes, piano_roll
from pipeline.core.progress import Progress, no_progress
from pipeline.core.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from pipeline.data.dataset import FPS, ManoParams
from pipeline.synthesis.search import WINDOW, SearchResult, search
from pipeline.synthesis.store import MotionStore

__all__ = ["BLEND_FRAMES", "Clip", "Retrieval", "retrieve"]

BLEND_FRAMES = 4
"""Half-width ``h`` of the cross-fade at a cut between clips, in frames (it lasts ``2 h``)."""

_CENTRE = WINDOW // 2


@dataclass(frozen=True)
class Clip:
    """A stretch of the score played by one stretch of one store piece.

    Attributes
    ----------
    first_frame, end_frame
        Score frames ``[first_frame, end_frame)``.
    piece
        Index of the store piece.
    piece_frame
        The piece's frame played at score frame ``first_frame``.
    offset
        Store frame minus score frame, the same over the clip.
    windows
        The score windows whose matches the clip plays (each an exact eq.-4 match).
    """

    first_frame: int
    end_frame: int
    piece: int
    piece_frame: int
    offset: int
    windows: tuple[int, ...]

    def as_json(self, store: MotionStore, result: SearchResult) -> dict[str, Any]:
        return {
            "score_frames": [self.first_frame, self.end_frame],
            "piece_id": store.pieces[self.piece].piece_id,
            "piece_frame": self.piece_frame,
            "windows": list(self.windows),
            "distances": [int(result.distance[w]) for w in self.windows],
        }


@dataclass(frozen=True, eq=False)
class Retrieval:
    """A reference motion for a score, and where each frame came from.

    Attributes
    ----------
    joints
        (F, 2, 21, 3) float32 metres, piano frame.
    mano
        ``(left, right)`` parameters over the F frames.
    source_piece, source_frame
        (F,) int64: the store piece and that piece's frame each score frame came from.
    source_weight
        (F,) float32: that source's share of the frame's blend (1 inside a clip).
    clips
        The clips in score order.
    result
        The search's answer per window.
    search_s, merge_s
        Seconds spent searching and merging.
    """

    joints: NDArray[np.float32]
    mano: tuple[ManoParams, ManoParams]
    source_piece: NDArray[np.int64]
    source_frame: NDArray[np.int64]
    source_weight: NDArray[np.float32]
    clips: tuple[Clip, ...]
    result: SearchResult
    search_s: float
    merge_s: float

    @property
    def frames(self) -> int:
        return len(self.joints)


def retrieve(
    store: MotionStore, notes: Notes, frames: int, *, progress: Progress | None = None
) -> Retrieval:
    """Retrieve a reference motion of ``frames`` frames for ``notes`` (frame ``i`` at ``i / FPS``).

    Parameters
    ----------
    store
        The motion to retrieve from.
    notes
        The score, seconds from its time 0.
    frames
        Frames of motion to make (>= 1).
    progress
        Reports.

    Returns
    -------
    Retrieval
    """
    progress = progress or no_progress()
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    roll = piano_roll(notes, FPS, max(frames, WINDOW))
    windows = len(roll) - WINDOW + 1
    progress(0.0, f"searching {windows} windows in {store.hours * 60:.1f} min of motion")
    began = time.perf_counter()
    result = search(store.index, roll)
    searched = time.perf_counter()
    progress(0.8, "merging the retrieved windows")
    segments = _segments(store, result, roll, frames)
    sources, weights, primary = _sources(store, result, segments, frames)
    share = weights[:, 0].astype(np.float32)
    joints, mano = _blend(store, sources, weights, primary)
    piece = store.piece_of(primary)
    progress(1.0, "retrieved")
    return Retrieval(
        joints=joints,
        mano=mano,
        source_piece=piece,
        source_frame=primary - store.piece_start[piece],
        source_weight=share,
        clips=_clips(store, result, segments),
        result=result,
        search_s=searched - began,
        merge_s=time.perf_counter() - searched,
    )


def _segments(
    store: MotionStore, result: SearchResult, roll: NDArray[np.bool_], frames: int
) -> list[tuple[int, int, int]]:
    """Cut the score's frames into ``(first, end, window)`` stretches, each played by one
    retrieved window: at a cut at frame ``f``, of the windows starting at most 14 frames before
    ``f`` (so that at least 16 of their frames lie ahead), the one whose match differs least
    from the score's ``roll`` (F', 88) over the frames it would play (keys per frame; the latest
    on ties, which reaches farthest), kept to its last frame."""
    last = len(result.match) - 1
    segments = []
    first = 0
    while first < frames:
        lo, hi = max(0, first - (_CENTRE - 1)), min(first, last)
        # Past the last window's centre the last window plays to the end.
        window = last if lo > hi else _best_to_play(store, result, roll, first, lo, hi, frames)
        end = frames if window == last else min(window + WINDOW, frames)
        segments.append((first, end, window))
        first = end
    return segments


def _best_to_play(store, result, roll, first: int, lo: int, hi: int, frames: int) -> int:
    """Of windows ``lo..hi``, the one whose match best plays frames ``first..`` (its end)."""
    best, choice = np.inf, hi
    for window in range(hi, lo - 1, -1):
        played = np.arange(first, min(window + WINDOW, frames))
        source = result.match[window] + (played - window)
        cost = np.count_nonzero(store.roll[source] != roll[played]) / len(played)
        if cost < best:
            best, choice = cost, window
    return choice


def _sources(store: MotionStore, result: SearchResult, segments, frames: int):
    """(F, 2) store frames and (F, 2) weights of each score frame (its segment's window, then
    the neighbouring segment's across a cut), and (F,) the segment's own store frame."""
    f = np.arange(frames)
    own = np.empty(frames, dtype=np.int64)
    for first, end, window in segments:
        own[first:end] = result.match[window] + (f[first:end] - window)
    other = own.copy()
    weights = np.zeros((frames, 2))
    weights[:, 0] = 1.0
    for (_, cut, left), (_, _, right) in itertools.pairwise(segments):
        span = np.arange(max(cut - BLEND_FRAMES, 0), min(cut + BLEND_FRAMES, frames))
        # Across the cut the incoming window's share rises linearly from 0 to 1.
        rising = (span - (cut - BLEND_FRAMES) + 0.5) / (2 * BLEND_FRAMES)
        before = span < cut
        neighbour = np.where(before, right, left)
        other[span] = _in_piece(store, result.match[neighbour], span - neighbour)
        weights[span, 1] = np.where(before, rising, 1.0 - rising)
        weights[span, 0] = 1.0 - weights[span, 1]
    return np.stack([own, other], axis=1), weights, own


def _in_piece(store: MotionStore, anchor: NDArray[np.int64], step: NDArray[np.int64]):
    """Store frames ``anchor + step``, kept inside the piece of ``anchor`` (a window extended
    past its ends by a cross-fade stays in its piece)."""
    piece = store.piece_of(anchor)
    return np.clip(anchor + step, store.piece_start[piece], store.piece_start[piece + 1] - 1)


def _clips(store: MotionStore, result: SearchResult, segments) -> tuple[Clip, ...]:
    """The segments, consecutive ones from one stretch of a piece joined into one clip."""
    clips: list[Clip] = []
    for first, end, window in segments:
        offset = int(result.match[window]) - window
        if clips and clips[-1].offset == offset:
            previous = clips[-1]
            clips[-1] = Clip(
                previous.first_frame,
                end,
                previous.piece,
                previous.piece_frame,
                offset,
                (*previous.windows, window),
            )
            continue
        piece = int(store.piece_of(np.array([result.match[window]]))[0])
        start = int(result.match[window]) + first - window - int(store.piece_start[piece])
        clips.append(Clip(first, end, piece, start, offset, (window,)))
    return tuple(clips)


def _blend(
    store: MotionStore,
    sources: NDArray[np.int64],
    weights: NDArray[np.float64],
    primary: NDArray[np.int64],
) -> tuple[NDArray[np.float32], tuple[ManoParams, ManoParams]]:
    """Each frame's weighted mean of its source frames ((F, K) store frames and weights, rows
    summing to 1); frames with one source are copied as they are."""
    joints = np.asarray(store.joints[primary], dtype=np.float64)
    translation = np.asarray(store.translation[primary], dtype=np.float64)
    rotation = np.asarray(store.rotation[primary], dtype=np.float64)
    pose = np.asarray(store.pose[primary], dtype=np.float64)
    mixed = np.flatnonzero(((sources != primary[:, None]) & (weights > 0)).any(axis=1))
    if len(mixed):
        w, src = weights[mixed], sources[mixed]  # (k, K)
        joints[mixed] = np.einsum("fk,fk...->f...", w, np.asarray(store.joints[src], np.float64))
        translation[mixed] = np.einsum(
            "fk,fk...->f...", w, np.asarray(store.translation[src], np.float64)
        )
        rotation[mixed] = _mean_rotation(np.asarray(store.rotation[src], np.float64), w)
        pose[mixed] = _mean_pose(np.asarray(store.pose[src], np.float64), w)
    shapes = _shapes(store, primary)
    mano = tuple(
        ManoParams(
            global_translation=translation[:, h].astype(np.float32),
            global_rotation=rotation[:, h].astype(np.float32),
            pose=pose[:, h].astype(np.float32),
            shape=shapes[h],
        )
        for h in range(2)
    )
    return joints.astype(np.float32), (mano[0], mano[1])


def _mean_rotation(matrices: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """(f, K, ..., 3, 3) rotations, (f, K) weights -> (f, ..., 3, 3): the chordal L2 mean."""
    summed = np.einsum("fk,fk...->f...", w, matrices)
    u, _, vt = np.linalg.svd(summed)
    fix = np.ones(summed.shape[:-1])
    fix[..., -1] = np.sign(np.linalg.det(u @ vt))  # a proper rotation, not a reflection
    return (u * fix[..., None, :]) @ vt


def _mean_pose(pose: NDArray[np.float64], w: NDArray[np.float64]) -> NDArray[np.float64]:
    """(f, K, 2, 45) axis-angle poses -> (f, 2, 45), joint by joint through rotation matrices."""
    f, k = pose.shape[:2]
    matrices = axis_angle_to_matrix(torch.from_numpy(pose.reshape(f, k, 2, 15, 3))).numpy()
    mean = _mean_rotation(matrices, w)
    return matrix_to_axis_angle(torch.from_numpy(mean)).numpy().reshape(f, 2, 45)


def _shapes(store: MotionStore, primary: NDArray[np.int64]) -> tuple[NDArray, NDArray]:
    """Each hand's shape: that of the piece supplying the most frames."""
    pieces = store.piece_of(primary)
    most = int(np.bincount(pieces).argmax())
    shape = np.asarray(store.shape[most], dtype=np.float32)
    return shape[0].copy(), shape[1].copy()
