"""Piano registration: the calibration's unit, and where the keyboard lies in its world.

A lab's calibration is not in the piano frame: anipose calibrates with a board, so its world is
the board's and its unit the board square's (usually millimetres). The register stage finds both
from the capture itself, before triangulation, and stores them in ``session.json`` (``units``,
``piano_pose``: world in metres to the piano frame of :mod:`pipeline.core.piano`), so that every
later stage works in the piano frame, in metres (:func:`pipeline.data.capture.in_piano_frame`).

**The unit** is the session's ``units`` when set (``process --units``), else the calibration
file's ``[metadata] units``, else inferred: a first triangulation of the onset frames in the
unit the rig's size suggests gives the hands' length (wrist to middle fingertip along the
bones), which is about :data:`TYPICAL_HAND_LENGTH_M` for any adult; a hand ten times too large or
small names the unit. A length no unit explains is refused: the user says ``--units``.

**The pose** comes from the MIDI: at each note's onset the key passes its press threshold, so
one triangulated fingertip lies at that key's target point (:func:`key_target_point`, the
paper's strike point) at the threshold's depth. Which fingertip is unknown, so the fit is robust
in three steps, each a RANSAC over those correspondences:

1. *the key plane*: the hands' palms face the keys, which gives a rough "up"; the three lowest
   fingertips along it at each onset are the candidates of planes through three onsets, and the
   plane on which most onsets have a fingertip (at their key's height: black keys stand higher)
   wins;
2. *the keyboard in that plane*: two onsets far apart and a fingertip of each fix a rotation and
   a shift in the plane; the one that puts most onsets' fingertips on their own key wins. A
   pitch names one key, so a hypothesis an octave off finds no support: many notes and both
   hands resolve that ambiguity;
3. *least squares over all onsets* (Kabsch), each onset with its fingertip nearest its target,
   repeated until the inliers settle.

A calibration whose identity already puts the onsets on their keys is refined from there, and
kept as it is when it explains the onsets about as well as the refinement does
(:attr:`RegistrationOptions.identity_margin_m`). A fit that
leaves too many onsets off their keys is refused, not used (:class:`RegistrationError`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.core.atomic import atomic_write_text
from pipeline.core.errors import InputError
from pipeline.core.midi import Notes
from pipeline.core.piano import GRAND, PianoGeometry, key_target_point
from pipeline.core.progress import Progress, no_progress
from pipeline.core.rigid import (
    apply_rigid,
    fit_rigid,
    invert_rigid,
    rigid_from,
    rotation_angle_deg,
)
from pipeline.core.skeleton import FINGERTIPS
from pipeline.data.calibration import METRES_PER_UNIT, Calibration, stated_units
from pipeline.data.capture import Capture
from pipeline.data.layout import REGISTRATION_FILE, results_file

__all__ = [
    "TYPICAL_HAND_LENGTH_M",
    "Registration",
    "RegistrationError",
    "RegistrationOptions",
    "TooFewOnsets",
    "UnitsChoice",
    "read_pose_file",
    "read_registration",
    "register_capture",
    "register_piano",
    "write_registration",
]

#: Wrist to middle fingertip along the bones (m): adult hands span about 0.15-0.21.
TYPICAL_HAND_LENGTH_M = 0.18
#: A hand length more than this factor from :data:`TYPICAL_HAND_LENGTH_M` names no unit.
HAND_LENGTH_FACTOR = 2.0
#: The middle finger's chain from the wrist: its bones' lengths sum to the hand's length.
_HAND_CHAIN = (0, 9, 10, 11, 12)
#: Frames sampled per note while its key is held: the pressing fingertip rests on the key bed
#: at the key's target, which adds samples at the same depth for every key (the black keys'
#: targets stand 46 mm behind the white keys': the tilt of the keyboard needs many).
HOLD_SAMPLES = 4
#: ... from this long after the onset (s: the finger has reached the key bed) ...
HOLD_SETTLE_S = 0.06
#: ... to this long before the release (s).
HOLD_RELEASE_S = 0.04
#: How far (m) the black keys' strike points stand behind the white keys' (the lever that
#: turns a height difference into the keyboard's tilt).
BLACK_DEPTH_M = GRAND.target_fraction * (GRAND.white_key_length - GRAND.black_key_length)
#: The least height noise (m) assumed of the onsets' fingertips when judging the tilt.
TILT_NOISE_FLOOR_M = 0.001
#: Frames spread over the recording that the unit's inference sees besides the onsets'.
UNIT_FRAMES = 120
#: Onsets enough to confirm that a calibration is in the piano frame already (not to refine it).
MIN_CHECKED_ONSETS = 3
#: The distance (m) between two cameras of a piano rig, for a first guess of the unit.
TYPICAL_CAMERA_SPACING_M = 1.2


class RegistrationError(InputError):
    """The keyboard could not be found: too many onsets far from their keys.

    ``units`` is the calibration's unit when it was told before the pose failed (it holds on
    its own), else ``None``.
    """

    units: UnitsChoice | None = None


class TooFewOnsets(RegistrationError):
    """Too few onsets (or too narrow a range of keys) to find the keyboard at all."""


@dataclass(frozen=True)
class RegistrationOptions:
    """Settings of the registration (docs/calibration.md gives the reasons).

    Attributes
    ----------
    max_onsets
        Onsets used at most (spread evenly over the recording).
    plane_band_m
        A fingertip within this distance of its key's press height counts as on the plane.
    lateral_tolerance_m, along_tolerance_m, vertical_tolerance_m
        An onset is an inlier when its fingertip lies within these of its key's target, across
        the key (a key is 22.5 mm wide), along it (a finger strikes anywhere from the front to
        the black keys) and vertically.
    min_pitch_span
        The onsets must span at least this many keys, or the keyboard's direction is unknown.
    min_inlier_share, max_median_residual_m
        A registration is used when at least this share of the onsets are inliers and their
        median distance to the target is at most this.
    identity_margin_m, min_identity_share
        The identity is kept when it puts this share of the fit's inliers on their keys and
        their median residual is at most this much above the fit's. The fit absorbs the
        detections' and the hands' systematic errors into the pose (the keyboard's tilt is seen
        only through the black keys, 46 mm behind the white keys' strike points), so on
        synthetic sessions in the piano frame it lowers the median by up to 0.4 mm while
        turning the keyboard by up to a degree; an offset of 2 mm raises it by more than 1 mm.
    max_tilt_sigma_deg
        A pose is used when the onsets fix the keyboard's tilt about its own axis to within
        this (degrees, one standard deviation, from the black and white keys' onsets).
    hypotheses
        RANSAC hypotheses per step.
    seed
        Seeds the RANSAC's sampling: a registration is reproducible.
    """

    max_onsets: int = 1500
    plane_band_m: float = 0.005
    lateral_tolerance_m: float = 0.009
    along_tolerance_m: float = 0.04
    vertical_tolerance_m: float = 0.008
    min_pitch_span: int = 12
    min_onsets: int = 12
    min_inlier_share: float = 0.6
    max_median_residual_m: float = 0.008
    identity_margin_m: float = 0.001
    min_identity_share: float = 0.95
    max_tilt_sigma_deg: float = 2.0
    hypotheses: int = 2000
    seed: int = 0

    def to_json_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class UnitsChoice:
    """The calibration's unit and how it was told."""

    units: str
    source: str
    hand_length_m: float | None = None

    def line(self, calibration_path: str) -> str:
        if self.hand_length_m is None:
            return f"{calibration_path}: units {self.units} ({self.source})"
        return (
            f"{calibration_path}: units inferred as {self.units} from the hands' size "
            f"(wrist to middle fingertip {1000 * self.hand_length_m:.0f} mm)"
        )


@dataclass(frozen=True)
class Registration:
    """Where the keyboard is.

    Attributes
    ----------
    world_to_piano
        ``(4, 4)`` from the calibration's world, in metres, to the piano frame.
    units
        How the calibration's unit was told.
    onsets
        Onsets with a triangulated fingertip.
    inliers
        ``(onsets,)`` bool: the onsets whose fingertip lies on its key.
    residuals_m
        ``(onsets,)`` distance (m) of each onset's nearest fingertip to its key's target.
    kept_identity
        The calibration was in the piano frame already and is kept as it is.
    """

    world_to_piano: NDArray[np.float64]
    units: UnitsChoice
    onsets: int
    inliers: NDArray[np.bool_]
    residuals_m: NDArray[np.float64]
    kept_identity: bool = False
    parameters: dict[str, Any] = field(default_factory=dict)

    @property
    def inlier_share(self) -> float:
        return float(self.inliers.mean()) if self.onsets else 0.0

    @property
    def median_residual_mm(self) -> float:
        inlying = self.residuals_m[self.inliers]
        return float(1000 * np.median(inlying)) if inlying.size else math.nan

    def summary_lines(self) -> list[str]:
        pose = self.world_to_piano
        where = (
            "the calibration is in the piano frame already: kept"
            if self.kept_identity
            else f"keyboard found: turned {rotation_angle_deg(pose):.2f} deg, "
            f"moved {np.linalg.norm(pose[:3, 3]):.3f} m"
        )
        return [
            where,
            f"{self.inliers.sum()} of {self.onsets} onsets on their keys "
            f"({100 * self.inlier_share:.0f}%), median residual {self.median_residual_mm:.1f} mm",
        ]

    def to_json_dict(self) -> dict[str, Any]:
        return {
            "world_to_piano": self.world_to_piano.tolist(),
            "units": self.units.units,
            "units_source": self.units.source,
            "hand_length_m": self.units.hand_length_m,
            "kept_identity": self.kept_identity,
            "onsets": self.onsets,
            "inliers": int(self.inliers.sum()),
            "inlier_share": self.inlier_share,
            "median_residual_mm": self.median_residual_mm,
            "residual_mm_percentiles": _percentiles_mm(self.residuals_m[self.inliers]),
            "parameters": self.parameters,
        }


def _percentiles_mm(residuals_m: NDArray) -> dict[str, float] | None:
    if residuals_m.size == 0:
        return None
    values = np.percentile(1000 * residuals_m, [50, 90, 99])
    return {"p50": float(values[0]), "p90": float(values[1]), "p99": float(values[2])}


# ----------------------------------------------------------------------------------------------
# The stage's entry point


def register_capture(
    capture: Capture,
    keypoints: Mapping[str, Any],
    options: RegistrationOptions | None = None,
    progress: Progress | None = None,
) -> Registration:
    """The unit and the keyboard's pose of a session, from its keypoints and its MIDI.

    Raises
    ------
    InputError
        A unit no evidence tells (set ``units``), or a keyboard that cannot be found
        (:class:`RegistrationError`).
    """
    from pipeline.reconstruction.triangulation import common_timeline_detections

    options = options or RegistrationOptions()
    progress = progress or no_progress()
    session = capture.session
    progress(0.0, "sampling the onsets")
    detections = common_timeline_detections(capture, keypoints)
    notes = capture.performance.notes
    notes = notes[notes.on_keyboard].shifted(session.sync.midi_offset_s)
    onsets = _onsets(notes, detections.frame_count, session.fps, options)
    file_calibration = capture.file_calibration or capture.calibration
    view = _OnsetView(detections, onsets, session.fps)
    progress(0.1, "telling the unit")
    units = _choose_units(file_calibration, session.units, view)
    world = file_calibration.in_frame(np.eye(4), METRES_PER_UNIT[units.units])
    progress(0.4, "triangulating the fingertips at the onsets")
    tips, held = view.fingertips(world)
    progress(0.7, "fitting the keyboard")
    try:
        found = register_piano(
            tips, onsets.pitch, world, options, held=held, source=session.calibration_path
        )
    except RegistrationError as failed:
        failed.units = units
        raise
    return Registration(
        found.world_to_piano,
        units,
        found.onsets,
        found.inliers,
        found.residuals_m,
        found.kept_identity,
        options.to_json_dict(),
    )


def _onsets(notes: Notes, frame_count: int, fps: float, options) -> Notes:
    """The notes whose onset lies inside the timeline, at most ``max_onsets`` spread evenly."""
    inside = (notes.onset_s >= 0) & (notes.onset_s * fps <= frame_count - 1)
    notes = notes[inside]
    if len(notes) > options.max_onsets:
        keep = np.linspace(0, len(notes) - 1, options.max_onsets).round().astype(int)
        notes = notes[np.unique(keep)]
    return notes


def _bracketing_frames(onset_frames: NDArray, frame_count: int) -> NDArray[np.int64]:
    """``(N, 2)`` the common frames before and after each fractional onset frame."""
    before = np.clip(np.floor(onset_frames).astype(np.int64), 0, frame_count - 1)
    return np.stack([before, np.minimum(before + 1, frame_count - 1)], axis=1)


def _hold_frames(notes: Notes, fps: float, frame_count: int) -> NDArray[np.int64]:
    """``(N, HOLD_SAMPLES)`` frames while each key is held down (-1 where the note is too
    short): after the finger reached the key bed, before it lets go."""
    start = (notes.onset_s + HOLD_SETTLE_S) * fps
    end = (notes.offset_s - HOLD_RELEASE_S) * fps
    fractions = (np.arange(HOLD_SAMPLES) + 0.5) / HOLD_SAMPLES
    frames = np.round(start[:, None] + fractions * (end - start)[:, None]).astype(np.int64)
    valid = (end - start >= HOLD_SAMPLES)[:, None] & (frames >= 0) & (frames < frame_count)
    return np.where(valid, frames, -1)


class _OnsetView:
    """The detections of the frames around the onsets and while the keys are held,
    triangulated on demand."""

    def __init__(self, detections, notes: Notes, fps: float) -> None:
        count = detections.frame_count
        brackets = _bracketing_frames(notes.onset_s * fps, count)
        holds = _hold_frames(notes, fps, count)
        spread = np.linspace(0, count - 1, min(count, UNIT_FRAMES)).round().astype(np.int64)
        self.unique, inverse = np.unique(
            np.concatenate([brackets.ravel(), np.maximum(holds, 0).ravel(), spread]),
            return_inverse=True,
        )
        self.bracket_index = inverse[: brackets.size].reshape(brackets.shape)
        held = inverse[brackets.size : brackets.size + holds.size].reshape(holds.shape)
        self.hold_index = np.where(holds >= 0, held, -1)
        self.weight = np.clip(notes.onset_s * fps - brackets[:, 0], 0.0, 1.0)
        self.xy = detections.xy[:, self.unique]
        self.score = detections.score[:, self.unique]
        self.uncertainty = detections.uncertainty_px[:, self.unique]

    def joints(self, calibration: Calibration) -> NDArray[np.float64]:
        """``(U, 2, 21, 3)`` the joints of the frames in ``calibration``'s world."""
        from pipeline.reconstruction.triangulation import triangulate

        result = triangulate(self.xy, self.score, calibration, uncertainty_px=self.uncertainty)
        return result.xyz.astype(np.float64)

    def fingertips(self, calibration: Calibration) -> tuple[NDArray, NDArray]:
        """The ten fingertips (m), ``(N, 10, 3)`` at each onset (interpolated between its
        frames) and ``(N, HOLD_SAMPLES, 10, 3)`` while its key is held (NaN where not)."""
        tips = self.joints(calibration)[:, :, list(FINGERTIPS)].reshape(len(self.unique), 10, 3)
        before, after = tips[self.bracket_index[:, 0]], tips[self.bracket_index[:, 1]]
        w = self.weight[:, None, None]
        held = np.where(
            (self.hold_index >= 0)[..., None, None], tips[np.maximum(self.hold_index, 0)], np.nan
        )
        return (1.0 - w) * before + w * after, held


# ----------------------------------------------------------------------------------------------
# Units


def _choose_units(calibration: Calibration, session_units: str | None, view) -> UnitsChoice:
    if session_units is not None:
        return _checked(UnitsChoice(session_units, "the session's units"), calibration, view)
    stated = stated_units(calibration)
    if stated is not None:
        return _checked(UnitsChoice(stated, "stated by the calibration file"), calibration, view)
    return _infer_units(calibration, view)


def _checked(choice: UnitsChoice, calibration: Calibration, view) -> UnitsChoice:
    """A stated unit, refused when another one, and not it, gives hands of a human size."""
    if _human_size(_measured_length(calibration, choice.units, view)):
        return choice
    for other in METRES_PER_UNIT:
        if other != choice.units and _human_size(_measured_length(calibration, other, view)):
            raise InputError(
                calibration.path,
                f"the calibration's unit is {choice.units} ({choice.source}), but the hands "
                f"are of a human size only in {other}: give the unit with --units",
            )
    return choice


def _measured_length(calibration: Calibration, units: str, view) -> float:
    world = calibration.in_frame(np.eye(4), METRES_PER_UNIT[units])
    return hand_length_m(view.joints(world))


def _human_size(length_m: float) -> bool:
    return math.isfinite(length_m) and abs(
        math.log10(length_m / TYPICAL_HAND_LENGTH_M)
    ) <= math.log10(HAND_LENGTH_FACTOR)


def _infer_units(calibration: Calibration, view: _OnsetView) -> UnitsChoice:
    """The unit under which the hands are of a human size (see the module's docstring)."""
    guess = _unit_from_rig(calibration)
    for _attempt in range(2):
        world = calibration.in_frame(np.eye(4), METRES_PER_UNIT[guess])
        length = hand_length_m(view.joints(world))
        if not math.isfinite(length):
            break
        # A hand k times too long means a unit k times smaller than guessed.
        metres_per_unit = METRES_PER_UNIT[guess] * TYPICAL_HAND_LENGTH_M / length
        best = min(
            METRES_PER_UNIT, key=lambda u: abs(math.log10(METRES_PER_UNIT[u] / metres_per_unit))
        )
        if best == guess:
            if abs(math.log10(metres_per_unit / METRES_PER_UNIT[best])) <= math.log10(
                HAND_LENGTH_FACTOR
            ):
                return UnitsChoice(best, "inferred from the hands' size", length)
            break
        guess = best
    raise InputError(
        calibration.path,
        "the calibration's unit cannot be told (no unit gives hands of a human size): "
        "give it with --units mm|cm|m",
    )


def _unit_from_rig(calibration: Calibration) -> str:
    """The unit in which the cameras stand about a piano rig's spacing apart."""
    centres = calibration.centers()
    pairs = [np.linalg.norm(a - b) for i, a in enumerate(centres) for b in centres[i + 1 :]]
    spacing = float(np.median(pairs)) if pairs else 1.0
    return min(
        METRES_PER_UNIT,
        key=lambda u: abs(
            math.log10(max(spacing * METRES_PER_UNIT[u], 1e-12) / TYPICAL_CAMERA_SPACING_M)
        ),
    )


def hand_length_m(joints: NDArray) -> float:
    """The median length (in the joints' unit) from wrist to middle fingertip along the bones.

    ``joints`` is ``(F, 2, 21, 3)``; NaN where a joint was not triangulated.
    """
    chain = list(_HAND_CHAIN)
    bones = np.linalg.norm(joints[:, :, chain[1:]] - joints[:, :, chain[:-1]], axis=-1)
    medians = (
        np.nanmedian(bones.reshape(-1, len(chain) - 1), axis=0)
        if np.isfinite(bones).any()
        else np.full(len(chain) - 1, np.nan)
    )
    return float(np.sum(medians))


# ----------------------------------------------------------------------------------------------
# The pose


@dataclass(frozen=True)
class _Fit:
    world_to_piano: NDArray[np.float64]
    onsets: int
    inliers: NDArray[np.bool_]
    residuals_m: NDArray[np.float64]
    kept_identity: bool


def register_piano(
    fingertips: NDArray,
    pitch: NDArray,
    calibration: Calibration,
    options: RegistrationOptions | None = None,
    *,
    held: NDArray | None = None,
    geometry: PianoGeometry = GRAND,
    source: str | os.PathLike[str] | None = None,
) -> _Fit:
    """The keyboard's pose from the fingertips at the note onsets.

    Parameters
    ----------
    fingertips
        ``(N, 10, 3)`` the ten fingertips at each onset, in the calibration's world, metres;
        NaN where not triangulated.
    pitch
        ``(N,)`` MIDI pitch of each onset's key.
    calibration
        The cameras in that world (they stand above the keys: that fixes which side is up).
    options
        Tolerances and RANSAC settings.
    held
        ``(N, H, 10, 3)`` the fingertips at frames while each onset's key is held (NaN where
        none), or ``None``: they refine the pose at the key bed's depth, which the fit finds.
    geometry
        The keyboard.
    source
        Named in the error when no keyboard is found.

    Returns
    -------
    The pose (world to piano), the inliers and residuals per onset.
    """
    options = options or RegistrationOptions()
    seen = np.isfinite(fingertips).all(axis=-1).any(axis=1)
    tips, pitch = fingertips[seen], np.asarray(pitch)[seen]
    held = None if held is None else held[seen]
    targets = _press_targets(pitch, geometry)
    identity = _score(np.eye(4), tips, targets, options)
    kept = len(tips) >= MIN_CHECKED_ONSETS and identity.inliers.mean() >= options.min_inlier_share
    if kept and not _spread_enough(pitch, options):
        # Too few notes to refine a pose, enough to see the identity holds: keep it.
        return _Fit(np.eye(4), len(tips), identity.inliers, identity.residuals, True)
    _check_spread(tips, pitch, options, source)
    rng = np.random.default_rng(options.seed)
    start = np.eye(4) if kept else _ransac_pose(tips, targets, calibration, options, rng)
    pose, fit = _refine(start, tips, held, targets, options, geometry)
    if not kept:
        pose = _search_tilt(pose, tips, targets, options, geometry)
        pose, fit = _refine(pose, tips, held, targets, options, geometry)
    if kept and _identity_explains(fit, _score(np.eye(4), tips, targets, options), options):
        pose, fit = np.eye(4), _score(np.eye(4), tips, targets, options)
    else:
        kept = False
    median = np.median(fit.residuals[fit.inliers]) if fit.inliers.any() else math.inf
    if fit.inliers.mean() < options.min_inlier_share or median > options.max_median_residual_m:
        raise RegistrationError(
            source,
            f"no keyboard found: the best fit puts {100 * fit.inliers.mean():.0f}% of "
            f"{len(tips)} onsets on their keys (median {1000 * median:.1f} mm off; needs "
            f"{100 * options.min_inlier_share:.0f}% within tolerance): check the unit, the sync "
            "and the keypoints, or set the piano's pose by hand",
        )
    if not kept:
        _check_determined(pose, fit, tips, targets, pitch, calibration, options, source)
    return _Fit(pose, len(tips), fit.inliers, fit.residuals, kept)


def _check_determined(pose, fit: _Score, tips, targets, pitch, calibration, options, source):
    """Refuse a pose the onsets do not fix: the keyboard's tilt about its own axis is seen only
    through the black keys (their strike points stand 46 mm behind the white keys'), so notes
    nearly all on white keys leave it free, up to turning the keyboard over; and the cameras
    look down on the keys."""
    from pipeline.core.piano import is_black_pitch

    rows = np.flatnonzero(fit.inliers)
    black = np.asarray(is_black_pitch(pitch[rows]))
    dz = (apply_rigid(pose, tips[rows, fit.chosen[rows]]) - targets[rows])[:, 2]
    sigma_z = max(float(np.std(dz)), TILT_NOISE_FLOOR_M)
    black_count, white_count = int(black.sum()), int((~black).sum())
    sigma = (
        math.degrees(sigma_z * math.sqrt(1 / black_count + 1 / white_count) / BLACK_DEPTH_M)
        if black_count and white_count
        else math.inf
    )
    if sigma > options.max_tilt_sigma_deg:
        raise RegistrationError(
            source,
            f"no keyboard found: {black_count} of {len(rows)} onsets are on black keys, too few "
            f"to tell the keyboard's tilt (+-{sigma:.1f} deg; at most "
            f"{options.max_tilt_sigma_deg:g}): set the piano's pose by hand or load one",
        )
    heights = apply_rigid(pose, calibration.centers())[:, 2]
    if np.median(heights) <= 0:
        raise RegistrationError(
            source, "no keyboard found: the best fit puts the cameras below the keys"
        )


def _spread_enough(pitch, options: RegistrationOptions) -> bool:
    return len(pitch) >= options.min_onsets and int(np.ptp(pitch)) >= options.min_pitch_span


def _check_spread(tips, pitch, options: RegistrationOptions, source) -> None:
    if len(tips) < options.min_onsets:
        raise TooFewOnsets(
            source,
            f"only {len(tips)} onsets have a triangulated fingertip: too few to find the "
            f"keyboard (at least {options.min_onsets}); is the keyboard in view?",
        )
    span = int(np.ptp(pitch)) if len(pitch) else 0
    if span < options.min_pitch_span:
        raise TooFewOnsets(
            source,
            f"the notes span only {span} keys: too few to find the keyboard's direction "
            f"(at least {options.min_pitch_span}); set the piano's pose by hand",
        )


def _press_targets(pitch: NDArray, geometry: PianoGeometry) -> NDArray[np.float64]:
    """``(N, 3)`` where the pressing fingertip is at the onset: the key's target point at its
    press threshold (the depth at which a key press begins, :func:`pressed_keys`)."""
    targets = key_target_point(np.asarray(pitch, dtype=np.int64) - 21, geometry=geometry)
    targets[:, 2] -= geometry.press_threshold
    return targets


@dataclass(frozen=True)
class _Score:
    inliers: NDArray[np.bool_]
    residuals: NDArray[np.float64]
    chosen: NDArray[np.int64]
    cost: float


def _score(pose, tips, targets, options: RegistrationOptions) -> _Score:
    """Each onset's fingertip nearest its target under ``pose``, and whether it is on the key."""
    offsets = apply_rigid(pose, tips) - targets[:, None, :]
    scale = np.array(
        [options.lateral_tolerance_m, options.along_tolerance_m, options.vertical_tolerance_m]
    )
    normalized = np.sum((offsets / scale) ** 2, axis=-1)
    normalized = np.where(np.isfinite(normalized), normalized, np.inf)
    chosen = np.argmin(normalized, axis=1)
    best = normalized[np.arange(len(tips)), chosen]
    inliers = best <= 1.0
    residuals = np.linalg.norm(offsets[np.arange(len(tips)), chosen], axis=-1)
    return _Score(inliers, residuals, chosen, float(np.sum(np.minimum(best, 1.0))))


def _refine(pose, tips, held, targets, options: RegistrationOptions, geometry, rounds=20):
    """Least squares (Kabsch) over the inlier onsets and their held samples, re-choosing each
    onset's fingertip each round, until the pose settles."""
    fit = _score(pose, tips, targets, options)
    for _round in range(rounds):
        if fit.inliers.sum() < 3:
            break
        rows = np.flatnonzero(fit.inliers)
        source, target = tips[rows, fit.chosen[rows]], targets[rows]
        if held is not None:
            more = _held_pairs(pose, fit, held, targets, options, geometry)
            source, target = np.concatenate([source, more[0]]), np.concatenate([target, more[1]])
        new_pose = fit_rigid(source, target)
        new_fit = _score(new_pose, tips, targets, options)
        if new_fit.inliers.sum() < fit.inliers.sum():
            break
        step = new_pose @ invert_rigid(pose)
        pose, fit = new_pose, new_fit
        if np.linalg.norm(step[:3, 3]) < 1e-6 and rotation_angle_deg(step) < 1e-4:
            break
    return pose, fit


#: The tilts (degrees) tried about the keyboard's axis around a fitted pose: a pose tilted
#: too far leaves the black keys' onsets off their keys, and the white keys' alone, on one line
#: along the keys, cannot turn it back.
TILT_SEARCH_DEG = np.arange(-30.0, 30.5, 1.0)


def _search_tilt(pose, tips, targets, options: RegistrationOptions, geometry) -> NDArray:
    """The pose turned about the white keys' strike line to the tilt that puts most onsets on
    their keys."""
    y, z = geometry.white_key_length * (1 - geometry.target_fraction), -geometry.press_threshold
    best, best_key = pose, None
    for degrees in TILT_SEARCH_DEG:
        angle = math.radians(degrees)
        c, s = math.cos(angle), math.sin(angle)
        turn = rigid_from([[1, 0, 0], [0, c, -s], [0, s, c]], [0.0, 0.0, 0.0])
        about_line = (
            rigid_from(np.eye(3), [0.0, y, z]) @ turn @ rigid_from(np.eye(3), [0.0, -y, -z])
        )
        candidate = about_line @ pose
        score = _score(candidate, tips, targets, options)
        key = (int(score.inliers.sum()), -score.cost)
        if best_key is None or key > best_key:
            best, best_key = candidate, key
    return best


def _held_pairs(pose, fit: _Score, held, targets, options, geometry):
    """``(source (M, 3), target (M, 3))``: each inlier onset's pressing fingertip while its key
    is held lies at its key's target at one common depth, estimated here with the pose (it
    depends on the fingertip's pad, not on the key)."""
    rows = np.flatnonzero(fit.inliers)
    samples = held[rows, :, fit.chosen[rows]]  # (n, H, 3)
    top = targets[rows, 2] + geometry.press_threshold  # (n,) the key's rest top
    moved = apply_rigid(pose, samples)
    if not np.isfinite(moved).any():
        return np.empty((0, 3)), np.empty((0, 3))
    depth = np.nanmedian(top[:, None] - moved[..., 2])
    hold_targets = np.broadcast_to(targets[rows, None, :], moved.shape).copy()
    hold_targets[..., 2] = top[:, None] - depth
    scale = np.array(
        [options.lateral_tolerance_m, options.along_tolerance_m, options.vertical_tolerance_m]
    )
    error = np.sum(((moved - hold_targets) / scale) ** 2, axis=-1)
    use = np.isfinite(error) & (error <= 1.0)
    return samples[use], hold_targets[use]


def _identity_explains(fit: _Score, identity: _Score, options: RegistrationOptions) -> bool:
    """Whether the identity puts the fit's inlier onsets on their keys about as well as the fit
    (:attr:`RegistrationOptions.identity_margin_m`): a refinement within the registration's
    own precision is not applied."""
    rows = fit.inliers
    if not rows.any() or identity.inliers[rows].mean() < options.min_identity_share:
        return False
    margin = np.median(identity.residuals[rows]) - np.median(fit.residuals[rows])
    return bool(margin <= options.identity_margin_m)


def _ransac_pose(tips, targets, calibration: Calibration, options, rng) -> NDArray[np.float64]:
    """A first pose from nothing: the key plane, then the keyboard within it."""
    up, offset = _key_plane(tips, targets[:, 2], calibration, options, rng)
    basis = _plane_basis(up)
    on_plane = np.abs(tips @ up - offset - targets[:, None, 2]) <= options.plane_band_m
    plane_xy = tips @ basis[:2].T  # (N, 10, 2) in-plane coordinates
    best_pose, best_score = None, None
    for rotation, shift in _in_plane_hypotheses(plane_xy, on_plane, targets, options, rng):
        world_to_piano = _compose(basis, offset, rotation, shift)
        score = _score(world_to_piano, tips, targets, options)
        if best_score is None or (score.inliers.sum(), -score.cost) > (
            best_score.inliers.sum(),
            -best_score.cost,
        ):
            best_pose, best_score = world_to_piano, score
    if best_pose is None:
        raise RegistrationError(
            calibration.path, "no keyboard found: no fingertips lie on a common key plane"
        )
    return best_pose


def _key_plane(tips, heights, calibration: Calibration, options, rng):
    """``(up (3,), offset)`` with ``up . p - offset = height`` for the pressing fingertips."""
    rough_up = _rough_up(tips, calibration)
    along = tips @ rough_up
    along = np.where(np.isfinite(along), along, np.inf)
    lowest = np.argsort(along, axis=1)[:, :3]  # (N, 3): the likeliest pressing fingertips
    n = len(tips)
    floor = -GRAND.key_travel - options.plane_band_m
    best, best_count = None, -1
    for _ in range(options.hypotheses):
        rows = rng.choice(n, 3, replace=False)
        points = tips[rows, lowest[rows, rng.integers(0, 3, 3)]]
        if not np.isfinite(points).all():
            continue
        normal = np.cross(points[1] - points[0], points[2] - points[0])
        length = np.linalg.norm(normal)
        if length < 1e-9:
            continue
        normal /= length
        if normal @ rough_up < 0:
            normal = -normal
        offset = float(np.mean(points @ normal - heights[rows]))
        count = _plane_support(tips @ normal - offset, heights, floor, options.plane_band_m)
        if count > best_count:
            best, best_count = (normal, offset), count
    if best is None:
        raise RegistrationError(
            calibration.path, "no keyboard found: the fingertips lie on no plane"
        )
    return _refit_plane(*best, tips, heights, options)


def _plane_support(height, key_heights, floor: float, band: float) -> int:
    """Onsets with a fingertip at their key's press height, less those with one below the
    key bed (a plane through the hands rather than under them has fingertips on both sides).

    ``height`` is ``(N, 10)`` every fingertip's height above the plane; ``key_heights`` ``(N,)``.
    """
    height = np.where(np.isfinite(height), height, np.nan)
    near = np.nanmin(np.abs(height - key_heights[:, None]), axis=1) <= band
    below = np.nanmin(height, axis=1) < floor
    return int(near.sum() - below.sum())


def _refit_plane(normal, offset, tips, heights, options):
    """The plane refitted by least squares through each onset's fingertip nearest it."""
    for _round in range(3):
        residual = np.abs(tips @ normal - offset - heights[:, None])
        residual = np.where(np.isfinite(residual), residual, np.inf)
        nearest = np.argmin(residual, axis=1)
        rows = np.flatnonzero(residual[np.arange(len(tips)), nearest] <= options.plane_band_m)
        if len(rows) < 3:
            break
        points = tips[rows, nearest[rows]] - np.outer(heights[rows], normal)
        centre = points.mean(axis=0)
        _, _, vt = np.linalg.svd(points - centre)
        new_normal = vt[2] if vt[2] @ normal > 0 else -vt[2]
        normal, offset = new_normal, float(centre @ new_normal)
    return normal, offset


def _rough_up(tips, calibration: Calibration) -> NDArray[np.float64]:
    """A direction roughly up: from the fingertips towards the cameras, which look down on the
    keys from above and around (their mean direction from the hands is close to up)."""
    centre = np.nanmedian(tips.reshape(-1, 3), axis=0)
    directions = calibration.centers() - centre
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    up = directions.mean(axis=0)
    return up / np.linalg.norm(up)


def _plane_basis(up: NDArray) -> NDArray[np.float64]:
    """``(3, 3)`` rows ``e1, e2, up``, right-handed (``e1 x e2 = up``)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(up[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = helper - (helper @ up) * up
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(up, e1), up])


def _in_plane_hypotheses(plane_xy, on_plane, targets, options, rng):
    """2D rotations and shifts, each from two onsets far apart and a fingertip of each."""
    rows = np.flatnonzero(on_plane.any(axis=1))
    if len(rows) < 2:
        return
    target_xy = targets[:, :2]
    for _ in range(options.hypotheses):
        a, b = rng.choice(rows, 2, replace=False)
        if abs(target_xy[a, 0] - target_xy[b, 0]) < 0.15:
            continue
        qa = plane_xy[a, rng.choice(np.flatnonzero(on_plane[a]))]
        qb = plane_xy[b, rng.choice(np.flatnonzero(on_plane[b]))]
        dq, dt = qb - qa, target_xy[b] - target_xy[a]
        if abs(np.linalg.norm(dq) - np.linalg.norm(dt)) > 0.03:
            continue
        angle = math.atan2(dq[0] * dt[1] - dq[1] * dt[0], dq @ dt)
        c, s = math.cos(angle), math.sin(angle)
        rotation = np.array([[c, -s], [s, c]])
        yield rotation, target_xy[a] - rotation @ qa


def _compose(basis, offset, rotation2, shift2) -> NDArray[np.float64]:
    """World to piano from the plane's basis and a 2D rotation and shift within it."""
    rows = np.zeros((3, 3))
    rows[:2] = rotation2 @ basis[:2]
    rows[2] = basis[2]
    return rigid_from(rows, [shift2[0], shift2[1], -offset])


# ----------------------------------------------------------------------------------------------
# The result file


def write_registration(session_root: str | os.PathLike[str], registration: Registration) -> Path:
    """Write ``results/registration.json`` atomically; returns the file."""
    path = results_file(session_root, REGISTRATION_FILE)
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(registration.to_json_dict(), indent=2, allow_nan=False, default=_plain)
    atomic_write_text(path, text + "\n")
    return path


def _plain(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def read_pose_file(path: str | os.PathLike[str]) -> tuple[NDArray[np.float64], str | None]:
    """A piano pose saved as JSON: ``world_to_piano`` (4x4, the calibration's world in metres
    to the piano frame) and, optionally, ``units`` (``registration.json`` has both).

    Raises
    ------
    InputError
        Naming the file: unreadable, not JSON, or without a rigid 4x4 ``world_to_piano``.
    """
    from pipeline.core import json_limits
    from pipeline.core.rigid import rigid_problem

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, f"cannot be read ({type(error).__name__})") from None
    data = json_limits.loads(text, path)
    value = data.get("world_to_piano") if isinstance(data, dict) else None
    problem = "is missing" if value is None else rigid_problem(value)
    if problem is not None:
        raise InputError(path, f"'world_to_piano' {problem} (a 4x4 rigid transform)")
    units = data.get("units")
    if units is not None and units not in METRES_PER_UNIT:
        raise InputError(path, f"'units' must be one of {', '.join(METRES_PER_UNIT)}")
    return np.asarray(value, dtype=np.float64), units


def read_registration(session_root: str | os.PathLike[str]) -> dict[str, Any] | None:
    """``results/registration.json`` as written, or ``None`` when there is none."""
    from pipeline.core import json_limits

    path = results_file(session_root, REGISTRATION_FILE)
    if not path.is_file():
        return None
    return json_limits.loads(path.read_text(encoding="utf-8"), path)


# ----------------------------------------------------------------------------------------------
# By hand: corners of keys clicked in two or more views


#: The corners a person may click, each a key's top surface corner at rest: ``(key name, side,
#: end)``. The front corners lie on one line; a black key's or a back corner leaves it.
LANDMARKS: tuple[tuple[str, str, str], ...] = (
    ("A0", "left", "front"),
    ("C8", "right", "front"),
    ("C4", "left", "front"),
    ("C#4", "left", "front"),
    ("F#4", "left", "front"),
    ("A0", "left", "back"),
    ("C8", "right", "back"),
)


def landmark_name(landmark: tuple[str, str, str]) -> str:
    """``("A0", "left", "front")`` -> ``"A0 front left"``."""
    key, side, end = landmark
    return f"{key} {end} {side}"


def landmark_point(landmark: tuple[str, str, str], geometry: PianoGeometry = GRAND):
    """``(3,)`` the corner in the piano frame (m): a key's top surface at rest (a white key's
    front is its full width; a black key's front stands where the black keys begin)."""
    from pipeline.core.piano import LOWEST_PITCH, pitch_name

    key_name_, side, end = landmark
    names = [pitch_name(LOWEST_PITCH + k) for k in range(88)]
    x0, x1, y0, y1, _, z1 = geometry.key_boxes[names.index(key_name_)]
    return np.array([x0 if side == "left" else x1, y0 if end == "front" else y1, z1])


#: Clicked corners whose spacing differs from the keys' by more than this factor are refused.
CLICK_SCALE_FACTOR = 1.25


def _check_click_scale(world: NDArray, piano: NDArray) -> None:
    """Refuse clicks whose spacing says the calibration is in another unit than assumed."""
    i, j = np.triu_indices(len(piano), 1)
    ratio = np.median(
        np.linalg.norm(world[i] - world[j], axis=1) / np.linalg.norm(piano[i] - piano[j], axis=1)
    )
    if not np.isfinite(ratio):
        raise InputError(None, "a corner could not be triangulated from its clicks")
    if abs(math.log10(ratio)) <= math.log10(CLICK_SCALE_FACTOR):
        return
    likely = min(METRES_PER_UNIT, key=lambda u: abs(math.log10(ratio * METRES_PER_UNIT[u])))
    raise InputError(
        None,
        f"the corners lie {ratio:.3g} times as far apart as the keys' corners: the "
        f"calibration's unit looks like {likely}; set it first (Calibration Units)",
    )


def pose_from_clicks(
    calibration: Calibration,
    clicks: Mapping[tuple[str, str, str], Mapping[str, tuple[float, float]]],
    geometry: PianoGeometry = GRAND,
) -> tuple[NDArray[np.float64], dict[tuple[str, str, str], float]]:
    """The keyboard's pose from corners clicked in the camera views.

    Parameters
    ----------
    calibration
        The cameras in their own world, in metres (:attr:`Capture.world_calibration`).
    clicks
        ``{landmark: {camera: (x, y) distorted pixels}}``; a landmark needs two views.
    geometry
        The keyboard.

    Returns
    -------
    ``(4, 4)`` world to piano, and each landmark's residual (m) after the fit.

    Raises
    ------
    InputError
        Fewer than three corners seen twice, or all of them on one line (the front corners).
    """
    from pipeline.reconstruction.triangulation import triangulate

    chosen = [mark for mark, views in clicks.items() if len(views) >= 2]
    if len(chosen) < 3:
        raise InputError(None, "click at least three corners, each in two or more views")
    names = list(calibration.names)
    xy = np.full((len(names), len(chosen), 2, 21, 2), np.nan)
    score = np.zeros((len(names), len(chosen), 2, 21))
    for i, mark in enumerate(chosen):
        for camera, pixel in clicks[mark].items():
            xy[names.index(camera), i, 0, 0] = pixel
            score[names.index(camera), i, 0, 0] = 1.0
    world = triangulate(xy, score, calibration, threshold_px=1e6).xyz[:, 0, 0]
    piano = np.stack([landmark_point(mark, geometry) for mark in chosen])
    spread = np.linalg.svd(piano - piano.mean(axis=0), compute_uv=False)
    if spread[1] < 0.01:
        raise InputError(
            None, "the corners clicked lie on one line: add a black key's or a back corner"
        )
    _check_click_scale(world, piano)
    pose = fit_rigid(world, piano)
    residuals = np.linalg.norm(apply_rigid(pose, world) - piano, axis=1)
    return pose, dict(zip(chosen, residuals.tolist(), strict=True))
