"""Where each fingertip and wrist should be over time, before any kinematics.

Each finger follows keyframes interpolated with a PCHIP spline per coordinate. PCHIP never
overshoots: between two keyframes it stays between their values. That gives two guarantees by
construction:

- a fingertip crosses its key's press depth exactly at the note's onset and offset, because the
  keyframes at those times sit a hair beyond and before the threshold and the neighbouring ones on
  the other side;
- a fingertip that is not pressing is never lower than ``TouchParams.clear_z`` (above the black
  keys' tops), since every keyframe outside a press is at least that high, and presses descend
  vertically onto the key's target point.

A finger that has no note for a while returns to its place in the hand (the hand's lateral
position plus the finger's natural offset), hovering. So does a finger between two quick notes
when the hand leaps away and back in between (its place in the hand then lies beyond
``TouchParams.follow_keys`` white keys of both keys, half the hand's reach, as the
articulation counts a leap): it travels with the hand, as a pianist's idle fingers do, instead
of reaching for a key two octaves from the others.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import PchipInterpolator
from scipy.ndimage import gaussian_filter1d

from pipeline.core.piano import GRAND, PianoGeometry, key_target_point, key_top_z

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class TouchParams:
    """Timings (s) and heights (m) of a key stroke. Heights are absolute z in the piano frame."""

    clear_z: float = 0.017
    rest_z: float = 0.021
    lift_per_velocity: float = 0.010
    bottom_depth: float = 0.008
    threshold_margin: float = 1e-7
    max_speed: float = 0.6
    down_s: float = 0.075
    down_s_fast: float = 0.045
    bottom_s: float = 0.012
    up_s: float = 0.06
    idle_s: float = 0.25
    precise_s: float = 0.025
    rest_step_s: float = 0.05
    follow_keys: float = 4.0
    follow_step_s: float = 0.02
    hand_lead_s: float = 0.06
    hand_smooth_s: float = 0.05
    finger_spacing: float = 0.0235
    idle_hand_x: float = 0.3


@dataclass(frozen=True)
class HandTargets:
    """Targets of one hand on the frame times.

    Attributes
    ----------
    tips
        (F, 5, 3) fingertip targets, thumb to little finger, metres.
    pressing
        (F, 5) bool: the finger is holding a key down at that frame, or is within
        ``TouchParams.precise_s`` of pressing or releasing one (where the fingertip's height
        decides whether the key counts as pressed, so it must be exact).
    active
        (F, 5) float in [0, 1]: how much the finger's target matters (1 near its notes).
    centre
        (F, 3) the hand's reference point: lateral position of the middle finger, the mean
        depth of its targets, at key level.
    press_z, down
        (F, 5) the press depth's height (m) of the key a pressing finger plays (NaN where the
        finger is not pressing), and whether the key must be down at that frame (the note
        sounds) or up (the frames just before its onset and after its offset).
    """

    tips: NDArray[np.float64]
    pressing: NDArray[np.bool_]
    active: NDArray[np.float64]
    centre: NDArray[np.float64]
    press_z: NDArray[np.float64]
    down: NDArray[np.bool_]


def hand_targets(
    times_s: NDArray[np.float64],
    onset_s: NDArray[np.float64],
    offset_s: NDArray[np.float64],
    key: NDArray[np.int64],
    velocity: NDArray[np.float64],
    finger: NDArray[np.int64],
    *,
    hand: int,
    hand_scale: float = 1.0,
    touch: TouchParams | None = None,
    geometry: PianoGeometry = GRAND,
) -> HandTargets:
    """Fingertip targets of one hand for its notes (already fingered).

    Parameters
    ----------
    times_s
        (F,) frame times in seconds, increasing.
    onset_s, offset_s, key, velocity, finger
        (n,) this hand's notes: times in seconds, key index 0..87, MIDI velocity, finger 1..5.
    hand
        0 left, 1 right.
    """
    touch = touch or TouchParams()
    natural = _natural_offsets(hand, hand_scale, touch)
    centre = _hand_centre(times_s, onset_s, key, finger, natural, touch, geometry)
    tips = np.empty((len(times_s), 5, 3))
    pressing = np.zeros((len(times_s), 5), dtype=bool)
    active = np.zeros((len(times_s), 5))
    press_z = np.full((len(times_s), 5), np.nan)
    down = np.zeros((len(times_s), 5), dtype=bool)
    for f in range(1, 6):
        mine = np.flatnonzero(finger == f)
        mine = mine[np.argsort(onset_s[mine], kind="stable")]
        rest = centre + np.array([natural[f], 0.0, 0.0])
        rest[:, 2] = touch.rest_z
        keys = _finger_keyframes(
            onset_s[mine],
            offset_s[mine],
            key[mine],
            velocity[mine],
            times_s,
            rest,
            touch,
            geometry,
            follow_m=touch.follow_keys * touch.finger_spacing * hand_scale,
        )
        tips[:, f - 1] = _interpolate(keys, times_s)
        pressing[:, f - 1] = _pressing(times_s, onset_s[mine], offset_s[mine], touch)
        active[:, f - 1] = _activity(times_s, onset_s[mine], offset_s[mine], touch)
        press_z[:, f - 1], down[:, f - 1] = _press_depths(
            times_s, onset_s[mine], offset_s[mine], key[mine], touch, geometry
        )
    return HandTargets(tips, pressing, active, centre, press_z, down)


def _natural_offsets(hand: int, scale: float, touch: TouchParams) -> NDArray[np.float64]:
    """(6,) x of each finger's tip relative to the middle finger (index 0 unused), metres."""
    direction = 1.0 if hand == RIGHT else -1.0
    return direction * np.array([0.0, -2.1, -1.0, 0.0, 0.95, 1.85]) * touch.finger_spacing * scale


def _hand_centre(times_s, onset_s, key, finger, natural, touch, geometry) -> NDArray[np.float64]:
    """(F, 3) where the hand is: the x its fingering implies, planned ahead and smoothed."""
    if len(key) == 0:
        # A hand with nothing to play rests on its own side, clear of the other hand.
        side = -1.0 if natural[1] > 0 else 1.0
        return np.tile([side * touch.idle_hand_x, 0.03, 0.0], (len(times_s), 1))
    targets = key_target_point(key, geometry=geometry)
    implied_x = targets[:, 0] - natural[finger]
    order = np.argsort(onset_s, kind="stable")
    # The hand arrives a little before each note: step to the implied position at onset - lead.
    steps = np.searchsorted(onset_s[order] - touch.hand_lead_s, times_s, side="right") - 1
    steps = np.clip(steps, 0, len(order) - 1)
    # Follow the running mean of the chord's implied positions (notes at the same onset).
    x = _chord_mean(onset_s[order], implied_x[order])[steps]
    y = _chord_mean(onset_s[order], targets[order, 1])[steps]
    dt = np.median(np.diff(times_s)) if len(times_s) > 1 else 1 / 60
    sigma = touch.hand_smooth_s / dt
    x = gaussian_filter1d(x, sigma, mode="nearest")
    y = gaussian_filter1d(y, sigma, mode="nearest")
    return np.stack([x, y, np.zeros_like(x)], axis=-1)


def _chord_mean(onset_s, values, window_s: float = 0.03) -> NDArray[np.float64]:
    """Each note's value replaced by the mean over the notes starting with it."""
    groups = np.concatenate([[0], np.cumsum(np.diff(onset_s) > window_s)])
    sums = np.bincount(groups, weights=values)
    counts = np.bincount(groups)
    return (sums / counts)[groups]


def _finger_keyframes(
    onset_s, offset_s, key, velocity, times_s, rest, touch, geometry, *, follow_m: float
):
    """(K, 4) keyframes ``t, x, y, z`` of one finger: its strokes, and rest between them (or
    travel with the hand, where it leaps farther than ``follow_m`` metres from the finger's
    keys: :func:`_travel_frames`)."""
    frames: list[tuple[float, float, float, float]] = []
    busy_until = -np.inf
    # A finger cannot press a key before releasing the previous one: clip overlapping holds.
    offset_s = np.minimum(offset_s, np.append(onset_s[1:] - 1e-3, np.inf))
    offset_s = np.maximum(offset_s, onset_s)
    for i in range(len(onset_s)):
        gap_before = onset_s[i] - offset_s[i - 1] if i > 0 else np.inf
        gap_after = onset_s[i + 1] - offset_s[i] if i + 1 < len(onset_s) else np.inf
        stroke = _stroke(
            onset_s[i], offset_s[i], key[i], velocity[i], gap_before, gap_after, touch, geometry
        )
        if stroke[0][0] - busy_until > touch.idle_s:
            frames += _rest_frames(busy_until, stroke[0][0], times_s, rest, touch)
        elif i > 0:
            frames += _travel_frames(frames[-1], stroke[0], times_s, rest, touch, follow_m)
        frames += stroke
        busy_until = stroke[-1][0]
    frames += _rest_frames(busy_until, np.inf, times_s, rest, touch)
    frames.sort(key=lambda frame: frame[0])
    return _drop_duplicate_times(np.array(frames))


def _stroke(onset, offset, key, velocity, gap_before, gap_after, touch: TouchParams, geometry):
    """Keyframes of one press: approach, threshold crossings at onset and offset, release.

    The approach and the release share the gaps to this finger's neighbouring notes, so that
    the strokes of a quick repetition never overlap.
    """
    target = key_target_point(key, geometry=geometry)
    top = float(key_top_z(key, geometry=geometry))
    threshold = geometry.press_threshold
    loud = float(velocity) / 127.0
    down = min(touch.down_s + (touch.down_s_fast - touch.down_s) * loud, 0.45 * gap_before)
    up = min(touch.up_s, 0.45 * gap_after)
    pressed = top - threshold - touch.threshold_margin
    released = top - threshold + touch.threshold_margin
    bottom = top - touch.bottom_depth
    # Lift as high as the time allows, at most a fingertip's comfortable speed.
    full = max(top + 0.008, touch.clear_z) + touch.lift_per_velocity * loud
    above_before = min(full, released + touch.max_speed * down)
    above_after = min(full, released + touch.max_speed * up)
    x, y = float(target[0]), float(target[1])
    hold = offset - onset
    frames = [(onset - down, x, y, above_before), (onset, x, y, pressed)]
    if hold > 2 * touch.bottom_s:
        frames += [(onset + touch.bottom_s, x, y, bottom), (offset - touch.bottom_s, x, y, bottom)]
    elif hold > 2e-4:
        frames.append((onset + hold / 2, x, y, min(pressed, bottom + 0.002)))
    # A note too short to sample still goes down and up through the threshold.
    frames += [
        (max(offset, onset + 1e-4), x, y, released),
        (max(offset, onset + 1e-4) + up, x, y, above_after),
    ]
    return frames


def _rest_frames(start, end, times_s, rest, touch: TouchParams):
    """Keyframes holding the finger at its place in the hand between ``start`` and ``end``."""
    lo = max(start + touch.idle_s / 2, times_s[0] - 1.0)
    hi = min(end - touch.idle_s / 2, times_s[-1] + 1.0)
    if hi <= lo:
        return []
    sample_t = np.arange(lo, hi + 1e-9, touch.rest_step_s)
    positions = np.stack([np.interp(sample_t, times_s, rest[:, k]) for k in range(3)], axis=-1)
    return [(float(t), *map(float, p)) for t, p in zip(sample_t, positions, strict=True)]


def _travel_frames(last, first, times_s, rest, touch: TouchParams, follow_m: float):
    """Keyframes carrying an idle finger with its hand between two quick strokes.

    ``last`` is the previous stroke's last keyframe and ``first`` the next one's first, each
    ``(t, x, y, z)`` (seconds, metres). When the hand leaps away in between (the finger's place
    in the hand, ``rest`` (F, 3) metres on ``times_s``, lies farther than ``follow_m`` metres
    from both keys at some frame), the finger keeps its lateral offset from that place, going
    over from the offset it leaves with to the one it arrives with, one keyframe every
    ``follow_step_s``; its depth and height go straight from one keyframe to the other (both
    clear of the keys). None otherwise: the finger keeps to its keys.
    """
    start, end = last[0], first[0]
    inside = (times_s > start) & (times_s < end)
    if not np.any(inside):
        return []
    place = rest[inside, 0]
    away = np.minimum(np.abs(place - last[1]), np.abs(place - first[1]))
    if np.max(away) <= follow_m:
        return []
    step = min(touch.follow_step_s, (end - start) / 3)
    t = np.arange(start + step, end - step / 2, step)
    share = (t - start) / (end - start)
    hand_x = np.interp(np.concatenate([[start, end], t]), times_s, rest[:, 0])
    offset = (1 - share) * (last[1] - hand_x[0]) + share * (first[1] - hand_x[1])
    x = hand_x[2:] + offset
    y = (1 - share) * last[2] + share * first[2]
    z = (1 - share) * last[3] + share * first[3]
    return [tuple(map(float, row)) for row in zip(t, x, y, z, strict=True)]


def _drop_duplicate_times(frames: NDArray[np.float64]) -> NDArray[np.float64]:
    keep = np.concatenate([[True], np.diff(frames[:, 0]) > 1e-6])
    return frames[keep]


def _interpolate(frames: NDArray[np.float64], times_s) -> NDArray[np.float64]:
    """(F, 3) the PCHIP spline through ``frames`` (K, 4), held constant beyond its ends."""
    if len(frames) == 1:
        return np.tile(frames[0, 1:], (len(times_s), 1))
    t = np.clip(times_s, frames[0, 0], frames[-1, 0])
    return PchipInterpolator(frames[:, 0], frames[:, 1:], axis=0)(t)


def _pressing(times_s, onset_s, offset_s, touch) -> NDArray[np.bool_]:
    down = np.zeros(len(times_s), dtype=bool)
    for onset, offset in zip(onset_s, offset_s, strict=True):
        down |= (times_s >= onset - touch.precise_s) & (times_s < offset + touch.precise_s)
    return down


def _press_depths(times_s, onset_s, offset_s, key, touch: TouchParams, geometry):
    """(F,) the press depth's height (m) of the key nearest in time within
    ``TouchParams.precise_s`` of one of this finger's notes (NaN elsewhere), and (F,) bool
    whether that note sounds at the frame (``onset <= t < offset``, as the piano roll counts).

    The nearest note decides a frame between two: the key just released and the key about to
    be struck may lie at different heights (a white and a black key)."""
    press_z = np.full(len(times_s), np.nan)
    down = np.zeros(len(times_s), dtype=bool)
    nearest = np.full(len(times_s), np.inf)
    depth = key_top_z(key, geometry=geometry) - geometry.press_threshold
    for onset, offset, z in zip(onset_s, offset_s, np.atleast_1d(depth), strict=True):
        lo, hi = np.searchsorted(times_s, [onset - touch.precise_s, offset + touch.precise_s])
        t = times_s[lo:hi]
        inside = (t >= onset) & (t < offset)
        distance = np.where(inside, 0.0, np.maximum(onset - t, t - offset))
        closer = distance < nearest[lo:hi]
        nearest[lo:hi] = np.where(closer, distance, nearest[lo:hi])
        press_z[lo:hi] = np.where(closer, z, press_z[lo:hi])
        down[lo:hi] = np.where(closer, inside, down[lo:hi])
    return press_z, down


def _activity(times_s, onset_s, offset_s, touch: TouchParams) -> NDArray[np.float64]:
    """1 from shortly before a note to shortly after it, falling off smoothly outside."""
    activity = np.zeros(len(times_s))
    for onset, offset in zip(onset_s, offset_s, strict=True):
        before = np.clip(1 - (onset - touch.down_s - times_s) / touch.idle_s, 0, 1)
        after = np.clip(1 - (times_s - offset - touch.up_s) / touch.idle_s, 0, 1)
        activity = np.maximum(activity, np.minimum(before, after))
    return activity
