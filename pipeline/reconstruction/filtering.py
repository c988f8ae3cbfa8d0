"""The filter stage: a zero-phase Butterworth low-pass over every joint coordinate.

Triangulated joints carry white noise from the 2D detector (one frame at a time, so nothing ties
neighbouring frames together); the paper smooths every joint with a Butterworth filter before
fitting the hand model. This stage does that with ``scipy.signal.butter`` and ``sosfiltfilt``
(forward and backward, so the output has no lag and the magnitude response is squared).

Per joint (hand ``h``, joint ``j``) over the common timeline:

1. A joint is present in a frame when its three coordinates are finite (a partly NaN joint counts
   as missing).
2. A first pass (steps 3 and 4 on the raw samples) gives a smooth reference. Samples farther from
   it than ``spike_factor`` times the median distance (and at least :data:`MIN_SPIKE_M`) are
   spikes: wrong triangulations that RANSAC let through, which a low-pass would only smear over
   their neighbours. Every sample is judged again against a reference computed without those
   (a spike pulls the first reference towards it, so its neighbours look wrong too), and the
   reference is computed once more without the spikes of that second look.
3. Interior gaps of at most ``max_gap_frames`` missing frames are bridged by a PCHIP interpolant
   (monotone between samples, so it never overshoots) through the reference, not through the
   raw samples, whose noise would set the slopes at the gap's ends. Longer gaps, and frames
   before the first or after the last present frame, stay NaN.
4. Each run of consecutive (present or bridged) frames is filtered on its own, so a long gap never
   leaks into its neighbours. The edges are padded by odd reflection (the default of
   ``sosfiltfilt``), shortened for runs too short for the full padding; a run of one or two frames
   is kept as it is.

The defaults (17 Hz, 4th order, spikes beyond 8 median distances, gaps up to 0.1 s bridged) come
from the measurements in ``docs/filter_fit.md``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator
from scipy.signal import butter, sosfiltfilt

from pipeline.core.atomic import atomic_path
from pipeline.core.errors import InputError
from pipeline.core.npz_io import read_npz
from pipeline.core.progress import Progress, no_progress
from pipeline.data.layout import FILTERED_FILE, KEYPOINTS3D_FILE, results_file
from pipeline.data.session import load_session

__all__ = [
    "DEFAULT_CUTOFF_HZ",
    "DEFAULT_MAX_GAP_S",
    "DEFAULT_ORDER",
    "DEFAULT_SPIKE_FACTOR",
    "MIN_SPIKE_M",
    "FilterResult",
    "default_cutoff_hz",
    "default_max_gap_frames",
    "filter_joints",
    "filter_parameters",
    "lowpass_runs",
    "read_joints_npz",
    "run_filter",
    "write_filtered",
]

#: Default cutoff (Hz); see the sweep in ``docs/filter_fit.md``.
DEFAULT_CUTOFF_HZ = 17.0
#: Default Butterworth order (applied twice by ``sosfiltfilt``: 8th-order magnitude response).
DEFAULT_ORDER = 4
#: Longest gap bridged by default, in seconds (6 frames at 59.94 fps).
DEFAULT_MAX_GAP_S = 0.1
#: Runs shorter than this are returned unfiltered (filtfilt needs at least a little padding).
MIN_RUN_FRAMES = 3
#: Default spike threshold, in multiples of the median distance from a first filtered pass.
DEFAULT_SPIKE_FACTOR = 8.0
#: A sample closer than this to the first pass is never a spike (metres).
MIN_SPIKE_M = 0.004


@dataclass(frozen=True)
class FilterResult:
    """What :func:`run_filter` returns.

    Attributes
    ----------
    xyz
        ``(F, 2, 21, 3)`` float32 filtered joints, metres; NaN where missing.
    fps
        Frame rate of the common timeline.
    cutoff_hz, order, max_gap_frames
        The parameters used (defaults resolved).
    spike_factor
        The spike threshold used (``None``: no spike removal).
    bridged
        ``(F, 2, 21)`` bool: joint-frames missing from the input (or dropped as spikes) that were
        filled by bridging a short gap.
    spikes
        ``(F, 2, 21)`` bool: input samples dropped as spikes.
    """

    xyz: NDArray[np.float32]
    fps: float
    cutoff_hz: float
    order: int
    max_gap_frames: int
    spike_factor: float | None
    bridged: NDArray[np.bool_]
    spikes: NDArray[np.bool_]

    @property
    def parameters(self) -> dict[str, Any]:
        """The parameters as the stage record stores them."""
        return filter_parameters(
            self.fps, self.cutoff_hz, self.order, self.max_gap_frames, self.spike_factor
        )

    def summary_lines(self) -> list[str]:
        """What the stage did, for a terminal."""
        missing = int((~np.isfinite(self.xyz).all(axis=-1)).sum())
        return [
            f"Butterworth order {self.order}, cutoff {self.cutoff_hz:g} Hz (zero phase)",
            f"{int(self.spikes.sum())} spikes dropped, {int(self.bridged.sum())} joint-frames "
            f"bridged (gaps up to {self.max_gap_frames} frames), {missing} left missing",
        ]


def default_cutoff_hz(fps: float) -> float:
    """The default cutoff for a frame rate: :data:`DEFAULT_CUTOFF_HZ`, at most 0.4 ``fps``
    (4/5 of the Nyquist frequency, for slower cameras)."""
    return min(DEFAULT_CUTOFF_HZ, 0.4 * fps)


def default_max_gap_frames(fps: float) -> int:
    """The default longest bridged gap for a frame rate: :data:`DEFAULT_MAX_GAP_S` in frames."""
    return max(1, round(DEFAULT_MAX_GAP_S * fps))


def filter_parameters(
    fps: float,
    cutoff_hz: float | None = None,
    order: int = DEFAULT_ORDER,
    max_gap_frames: int | None = None,
    spike_factor: float | None = DEFAULT_SPIKE_FACTOR,
) -> dict[str, Any]:
    """The stage's parameters with defaults resolved (what the record holds).

    Raises
    ------
    ValueError
        ``fps`` not positive, ``cutoff_hz`` not in ``(0, fps / 2)``, ``order`` below 1,
        ``max_gap_frames`` negative or ``spike_factor`` not above 1.
    """
    if not (math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be positive, got {fps}")
    cutoff = default_cutoff_hz(fps) if cutoff_hz is None else float(cutoff_hz)
    if not (0 < cutoff < fps / 2):
        raise ValueError(f"cutoff_hz must be in (0, {fps / 2:g}) at {fps:g} fps, got {cutoff:g}")
    if int(order) != order or order < 1:
        raise ValueError(f"order must be a positive integer, got {order}")
    gap = default_max_gap_frames(fps) if max_gap_frames is None else int(max_gap_frames)
    if gap < 0:
        raise ValueError(f"max_gap_frames must be >= 0, got {max_gap_frames}")
    if spike_factor is not None and not spike_factor > 1:
        raise ValueError(f"spike_factor must be above 1 (or None), got {spike_factor}")
    return {
        "fps": float(fps),
        "cutoff_hz": cutoff,
        "order": int(order),
        "max_gap_frames": gap,
        "spike_factor": None if spike_factor is None else float(spike_factor),
    }


# ------------------------------------------------------------------------------ the filter


def _runs(present: NDArray[np.bool_]) -> list[tuple[int, int]]:
    """``[start, stop)`` of each run of True in a 1-D mask."""
    edges = np.diff(np.concatenate([[0], present.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True))


def _bridge_short_gaps(
    series: NDArray[np.float64],
    present: NDArray[np.bool_],
    max_gap_frames: int,
    guide: NDArray[np.float64] | None = None,
) -> NDArray[np.bool_]:
    """Fill interior gaps of at most ``max_gap_frames`` in ``series`` ``(F, 3)`` in place by PCHIP
    through the present frames of ``guide`` (``series`` itself when ``None``); return the mask
    of frames that hold a value afterwards."""
    filled = present.copy()
    if max_gap_frames <= 0 or present.sum() < 2:
        return filled
    gaps = _runs(~present)
    first, last = np.flatnonzero(present)[[0, -1]]
    targets = [
        np.arange(start, stop)
        for start, stop in gaps
        if start > first and stop <= last and stop - start <= max_gap_frames
    ]
    if not targets:
        return filled
    frames = np.flatnonzero(present)
    where = np.concatenate(targets)
    source = series if guide is None else guide
    series[where] = PchipInterpolator(frames, source[frames], axis=0)(where)
    filled[where] = True
    return filled


def lowpass_runs(
    series: NDArray[np.float64], valid: NDArray[np.bool_], sos: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Zero-phase filter each run of valid frames of ``series`` separately.

    Parameters
    ----------
    series
        ``(F, D)`` samples; values outside ``valid`` are ignored.
    valid
        ``(F,)`` bool.
    sos
        Second-order sections of the filter (``scipy.signal.butter(..., output="sos")``).

    Returns
    -------
    numpy.ndarray
        ``(F, D)``: filtered inside the runs, NaN outside. Runs shorter than
        :data:`MIN_RUN_FRAMES` are copied unfiltered; the odd-reflection padding of a short run is
        cut to its length minus one.
    """
    out = np.full_like(series, np.nan)
    full_pad = 3 * (2 * len(sos) + 1)  # sosfiltfilt's default for a low-pass
    for start, stop in _runs(valid):
        run = series[start:stop]
        if len(run) < MIN_RUN_FRAMES:
            out[start:stop] = run
            continue
        out[start:stop] = sosfiltfilt(sos, run, axis=0, padlen=min(full_pad, len(run) - 1))
    return out


def filter_joints(
    xyz: NDArray,
    fps: float,
    *,
    cutoff_hz: float | None = None,
    order: int = DEFAULT_ORDER,
    max_gap_frames: int | None = None,
    spike_factor: float | None = DEFAULT_SPIKE_FACTOR,
    progress: Progress | None = None,
) -> NDArray[np.float32]:
    """Low-pass every joint coordinate with a zero-phase Butterworth filter.

    Parameters
    ----------
    xyz
        ``(F, 2, 21, 3)`` joints in metres on the common timeline; NaN where missing.
    fps
        Frame rate (Hz).
    cutoff_hz
        -3 dB point of each pass of the filter (the forward-backward response is -6 dB there);
        ``None`` for :func:`default_cutoff_hz`. Must be below ``fps / 2``.
    order
        Butterworth order of each pass.
    max_gap_frames
        Longest run of missing frames bridged by interpolation; ``None`` for
        :data:`DEFAULT_MAX_GAP_S` at ``fps``; 0 bridges nothing.
    spike_factor
        Samples farther from a first filtered pass than this many times the median distance
        (and at least :data:`MIN_SPIKE_M`) are dropped as spikes before the final pass (and
        bridged like any gap); ``None`` keeps every sample.
    progress
        Reports once per pass and hand; cancellation raises
        :class:`~pipeline.core.progress.Cancelled`.

    Returns
    -------
    numpy.ndarray
        ``(F, 2, 21, 3)`` float32, NaN where the joint is missing and not bridged.

    Raises
    ------
    ValueError
        ``xyz`` of the wrong shape, or a parameter out of range (see :func:`filter_parameters`).
    """
    params = filter_parameters(fps, cutoff_hz, order, max_gap_frames, spike_factor)
    return _filter(xyz, params, progress).xyz


@dataclass(frozen=True)
class _Filtered:
    xyz: NDArray[np.float32]
    bridged: NDArray[np.bool_]
    spikes: NDArray[np.bool_]


def _filter(xyz: NDArray, params: dict[str, Any], progress: Progress | None) -> _Filtered:
    """Filtered joints, the masks of bridged joint-frames and of dropped spikes."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if xyz.ndim != 4 or xyz.shape[1:] != (2, 21, 3):
        raise ValueError(f"xyz must have shape (F, 2, 21, 3), got {xyz.shape}")
    progress = no_progress() if progress is None else progress
    sos = butter(params["order"], params["cutoff_hz"], btype="low", fs=params["fps"], output="sos")
    gap = params["max_gap_frames"]
    present = np.isfinite(xyz).all(axis=-1)  # (F, 2, 21)
    reference, _ = _lowpass_joints(xyz, present, sos, gap, None, progress, 0.0)
    spikes = np.zeros_like(present)
    if params["spike_factor"] is not None:
        distance = np.linalg.norm(xyz - reference, axis=-1)
        known = present & np.isfinite(distance)
        if known.any():
            threshold = max(params["spike_factor"] * np.median(distance[known]), MIN_SPIKE_M)
            spikes = known & (distance > threshold)
        if spikes.any():
            # A spike drags the first reference towards it around itself: judge every sample
            # again against a reference computed without the spikes found.
            reference, _ = _lowpass_joints(xyz, present & ~spikes, sos, gap, None, progress, 0.25)
            distance = np.linalg.norm(xyz - reference, axis=-1)
            spikes = known & ~(distance <= threshold)
            reference, _ = _lowpass_joints(xyz, present & ~spikes, sos, gap, None, progress, 0.5)
    kept = present & ~spikes
    # Gaps are bridged through the smooth reference: PCHIP through raw samples would carry
    # their noise (and the slopes between them) into the gap.
    out, filled = _lowpass_joints(xyz, kept, sos, gap, reference, progress, 0.75)
    progress(1.0, "filtered joints")
    return _Filtered(out.astype(np.float32), filled & ~kept, spikes)


def _lowpass_joints(
    xyz: NDArray[np.float64],
    present: NDArray[np.bool_],
    sos: NDArray[np.float64],
    max_gap_frames: int,
    guide: NDArray[np.float64] | None,
    progress: Progress,
    start: float,
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """One pass over all joints: bridge (through ``guide`` ``(F, 2, 21, 3)`` when given), filter.
    Returns the joints ``(F, 2, 21, 3)`` (NaN where not filled) and the mask ``(F, 2, 21)`` of
    filled frames."""
    out = np.full(xyz.shape, np.nan)
    filled = np.zeros_like(present)
    for hand in range(2):
        progress(start + hand / 8, "filtering joints")
        for joint in range(21):
            series = np.where(present[:, hand, joint, None], xyz[:, hand, joint], np.nan)
            hint = None if guide is None else guide[:, hand, joint]
            valid = _bridge_short_gaps(series, present[:, hand, joint], max_gap_frames, hint)
            filled[:, hand, joint] = valid
            out[:, hand, joint] = lowpass_runs(series, valid, sos)
    return out, filled


# ------------------------------------------------------------------------------ the stage


def read_joints_npz(path: str | os.PathLike[str], key: str = "xyz") -> NDArray[np.float32]:
    """``(F, 2, 21, 3)`` joints from a results file (``keypoints3d.npz``, ``filtered.npz``...).

    Raises
    ------
    InputError
        The file is missing or unreadable, has no ``key``, or the array has the wrong shape or
        holds infinities.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "does not exist (run the stage that writes it first)")
    array = read_npz(path, [key])[key]
    if (
        array.ndim != 4
        or array.shape[1:] != (2, 21, 3)
        or not np.issubdtype(array.dtype, np.floating)
    ):
        raise InputError(path, f"{key!r} must be a float (F, 2, 21, 3) array, got {array.shape}")
    if np.isinf(array).any():
        raise InputError(path, f"{key!r} holds infinite values (missing must be NaN)")
    return array.astype(np.float32, copy=False)


def run_filter(
    source: str | os.PathLike[str] | NDArray,
    *,
    fps: float | None = None,
    cutoff_hz: float | None = None,
    order: int = DEFAULT_ORDER,
    max_gap_frames: int | None = None,
    spike_factor: float | None = DEFAULT_SPIKE_FACTOR,
    progress: Progress | None = None,
) -> FilterResult:
    """The filter stage: computes, writes nothing (see :func:`write_filtered`).

    Parameters
    ----------
    source
        A session folder (its ``results/keypoints3d.npz`` is read, its ``fps`` taken from
        ``session.json`` unless given), or an ``(F, 2, 21, 3)`` array of joints (then ``fps`` is
        required).
    fps, cutoff_hz, order, max_gap_frames, spike_factor, progress
        As in :func:`filter_joints`.

    Raises
    ------
    InputError
        The session or its ``keypoints3d.npz`` cannot be used.
    ValueError
        An array source without ``fps``, or a parameter out of range.
    """
    if isinstance(source, (str, os.PathLike)):
        session = load_session(source)
        xyz = read_joints_npz(results_file(session.root, KEYPOINTS3D_FILE))
        fps = session.fps if fps is None else fps
    else:
        xyz = np.asarray(source)
        if fps is None:
            raise ValueError("fps is required when the joints are given as an array")
    params = filter_parameters(fps, cutoff_hz, order, max_gap_frames, spike_factor)
    filtered = _filter(xyz, params, progress)
    return FilterResult(
        xyz=filtered.xyz,
        fps=params["fps"],
        cutoff_hz=params["cutoff_hz"],
        order=params["order"],
        max_gap_frames=params["max_gap_frames"],
        spike_factor=params["spike_factor"],
        bridged=filtered.bridged,
        spikes=filtered.spikes,
    )


def write_filtered(session_root: str | os.PathLike[str], result: FilterResult | NDArray) -> Path:
    """Write ``results/filtered.npz`` atomically.

    Keys: ``xyz`` float32 ``(F, 2, 21, 3)``; from a :class:`FilterResult` also ``bridged`` and
    ``spikes``, bool ``(F, 2, 21)`` (the fit stage trusts bridged joints less).

    The stage record (:func:`pipeline.data.results.write_record`) is the caller's: it knows the
    input
    fingerprints; :attr:`FilterResult.parameters` gives the parameters to record.

    Parameters
    ----------
    session_root
        The session folder; ``results/`` is created when missing.
    result
        A :class:`FilterResult` or a bare ``(F, 2, 21, 3)`` array.

    Returns
    -------
    pathlib.Path
        The file written.
    """
    xyz = result.xyz if isinstance(result, FilterResult) else np.asarray(result)
    if xyz.ndim != 4 or xyz.shape[1:] != (2, 21, 3):
        raise ValueError(f"xyz must have shape (F, 2, 21, 3), got {xyz.shape}")
    target = results_file(Path(session_root), FILTERED_FILE)
    target.parent.mkdir(parents=True, exist_ok=True)
    arrays = {"xyz": xyz.astype(np.float32)}
    if isinstance(result, FilterResult):
        arrays["bridged"] = np.asarray(result.bridged, dtype=bool)
        arrays["spikes"] = np.asarray(result.spikes, dtype=bool)
    with atomic_path(target) as tmp:
        np.savez(tmp, **arrays)
    return target
