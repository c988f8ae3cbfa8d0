"""The 88-key keyboard of a concert grand, in the piano frame of the contract.

Frame (see ``docs/piano.md``): metres; x along the keyboard, increasing with pitch, with x = 0 at
the centre of middle C (C4, MIDI 60) across its front; y away from the player, with y = 0 at the
front edge of the white keys and the keys reaching back to y = ``white_key_length``; z up, with the
white-key top surface at z = 0 at rest. The frame is right-handed.

Keys are numbered by key index = MIDI pitch - 21 (A0 = 0, C8 = 87). Every array function that takes
a key accepts -1 (no key) and answers NaN (or -1, or False) for it, so that the result of
:func:`key_under_point` can be passed straight on.

A key is modelled as a box that slides straight down by up to ``key_travel``. A real key is a
lever on the balance rail some 250 mm behind its front (the simulation models it as a hinge), so
its dip shrinks further back: with that lever, 9.1 mm at the target point and 7.6 mm at 60 mm from
the front for 10 mm at the front. Fingers strike near the front, so one depth per key is used; see
``docs/piano.md``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

KEY_COUNT = 88
LOWEST_PITCH = 21  # A0
HIGHEST_PITCH = LOWEST_PITCH + KEY_COUNT - 1  # C8
MIDDLE_C_PITCH = 60  # C4

_NAMES = ("C", "C#", "D", "D#", "E", "F", "F#", "G", "G#", "A", "A#", "B")
_BLACK_PITCH_CLASSES = (1, 3, 6, 8, 10)
# Position of each pitch class's white key within its octave (C = 0 ... B = 6); for a black key,
# the white key on its left.
_WHITE_ORDINAL_IN_OCTAVE = np.array([0, 0, 1, 1, 2, 3, 3, 4, 4, 5, 5, 6])


def is_black_pitch(pitch: ArrayLike) -> NDArray[np.bool_] | bool:
    """Whether a MIDI pitch is a black key.

    Parameters
    ----------
    pitch
        (...,) int MIDI pitches.

    Returns
    -------
    (...,) bool; a plain ``bool`` for a scalar pitch.
    """
    result = np.isin(np.asarray(pitch) % 12, _BLACK_PITCH_CLASSES)
    return bool(result) if result.ndim == 0 else result


def pitch_name(pitch: int) -> str:
    """Scientific pitch name with sharps: 60 -> ``"C4"``, 61 -> ``"C#4"``, 21 -> ``"A0"``."""
    pitch = int(pitch)
    return f"{_NAMES[pitch % 12]}{pitch // 12 - 1}"


def key_name(key: int) -> str:
    """Pitch name of a key index: 0 -> ``"A0"``, 39 -> ``"C4"``, 87 -> ``"C8"``."""
    return pitch_name(int(key) + LOWEST_PITCH)


def _readonly(array: NDArray) -> NDArray:
    array.flags.writeable = False
    return array


@dataclass(frozen=True)
class PianoGeometry:
    """Every dimension of the keyboard, in metres.

    Defaults describe a modern grand (sources in ``docs/piano.md``):

    ========================  =======  ===============================================
    field                     default  meaning
    ========================  =======  ===============================================
    ``white_key_pitch``       0.0235   centre-to-centre spacing of white keys (octave
                                       164.5 mm, 52 white keys 1.222 m)
    ``white_key_gap``         0.001    gap between neighbouring white keys
    ``white_key_length``      0.150    visible length of a white key (front to fallboard)
    ``white_key_height``      0.022    thickness drawn below the top (drawing only)
    ``black_key_width``       0.0125   width of a black key (one width, no taper)
    ``black_key_length``      0.095    length of a black key, flush with the white keys
                                       at the back
    ``black_key_rise``        0.012    black-key top above the white-key top
    ``black_key_height``      0.020    thickness drawn below the black top (drawing only)
    ``key_travel``            0.010    key dip at the front, white and black keys alike
    ``press_fraction``        0.5      a fingertip presses a key when it is more than
                                       this share of the travel below the key's rest top
    ``sound_fraction``        0.9      share of the travel at which a simulated key
                                       sounds (paper, section 4.3)
    ``target_fraction``       0.85     the key's target point lies this share of its
                                       length from its back (pivot) end
    ``black_key_offsets``     below    x offset of C#, D#, F#, G#, A# from the boundary
                                       of the two white keys it sits between, in white
                                       pitches
    ========================  =======  ===============================================

    ``black_key_offsets`` defaults to (-1/10, +1/10, -1/7, 0, +1/7): the layout in which the back
    ends of C..E share three white pitches in five equal parts and F..B share four in seven, so
    the two groups of black keys sit spread apart as on a real keyboard.
    """

    white_key_pitch: float = 0.0235
    white_key_gap: float = 0.001
    white_key_length: float = 0.150
    white_key_height: float = 0.022
    black_key_width: float = 0.0125
    black_key_length: float = 0.095
    black_key_rise: float = 0.012
    black_key_height: float = 0.020
    key_travel: float = 0.010
    press_fraction: float = 0.5
    sound_fraction: float = 0.9
    target_fraction: float = 0.85
    black_key_offsets: tuple[float, float, float, float, float] = (
        -1 / 10,
        1 / 10,
        -1 / 7,
        0.0,
        1 / 7,
    )

    def __post_init__(self) -> None:
        self._check_positive()
        self._check_fractions()
        self._check_black_layout()

    def _check_positive(self) -> None:
        for name in (
            "white_key_pitch",
            "white_key_length",
            "white_key_height",
            "black_key_width",
            "black_key_length",
            "black_key_height",
            "key_travel",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"piano geometry: {name} must be positive")
        if not 0 <= self.white_key_gap < self.white_key_pitch:
            raise ValueError("piano geometry: white_key_gap must lie in [0, white_key_pitch)")
        if not 0 < self.black_key_length < self.white_key_length:
            raise ValueError("piano geometry: black keys must be shorter than white keys")

    def _check_fractions(self) -> None:
        for name in ("press_fraction", "sound_fraction", "target_fraction"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(f"piano geometry: {name} must lie in (0, 1]")

    def _check_black_layout(self) -> None:
        # key_under_point assigns a back-region point outside every black key to the white key
        # whose front cell holds it; that is right only while each black key straddles the
        # boundary it belongs to and no two black keys overlap.
        if len(self.black_key_offsets) != 5:
            raise ValueError("piano geometry: black_key_offsets needs 5 values (C# D# F# G# A#)")
        half = self.black_key_width / 2
        if max(abs(o) * self.white_key_pitch for o in self.black_key_offsets) >= half:
            raise ValueError("piano geometry: a black key must straddle its white-key boundary")
        centres = self.key_center_x[self.black_key_indices]
        if np.min(np.diff(centres)) <= self.black_key_width:
            raise ValueError("piano geometry: black keys overlap")

    # Derived quantities. cached_property writes to the instance __dict__ directly, which a
    # frozen dataclass allows; every array is made read-only so no caller can alter the cache.

    @property
    def white_key_width(self) -> float:
        """Width of a white key's front part in metres (pitch minus gap)."""
        return self.white_key_pitch - self.white_key_gap

    @property
    def press_threshold(self) -> float:
        """Depth below a key's rest top, in metres, beyond which a fingertip presses it."""
        return self.press_fraction * self.key_travel

    @property
    def black_region_y(self) -> float:
        """y (metres) where the black keys begin; behind it black keys may lie under a point."""
        return self.white_key_length - self.black_key_length

    @cached_property
    def is_black(self) -> NDArray[np.bool_]:
        """(88,) bool: True for the 36 black keys."""
        return _readonly(is_black_pitch(np.arange(KEY_COUNT) + LOWEST_PITCH))

    @cached_property
    def white_key_indices(self) -> NDArray[np.int64]:
        """(52,) int: key indices of the white keys, left to right."""
        return _readonly(np.flatnonzero(~self.is_black))

    @cached_property
    def black_key_indices(self) -> NDArray[np.int64]:
        """(36,) int: key indices of the black keys, left to right."""
        return _readonly(np.flatnonzero(self.is_black))

    @cached_property
    def key_center_x(self) -> NDArray[np.float64]:
        """(88,) float: x of each key's centre line in metres (white keys: their front part)."""
        pitch = np.arange(KEY_COUNT) + LOWEST_PITCH
        pitch_class = pitch % 12
        # White ordinal relative to middle C: 7 white keys per octave.
        ordinal = 7 * (pitch // 12 - MIDDLE_C_PITCH // 12) + _WHITE_ORDINAL_IN_OCTAVE[pitch_class]
        x = ordinal * self.white_key_pitch
        black = np.isin(pitch_class, _BLACK_PITCH_CLASSES)
        offsets = np.zeros(12)
        offsets[list(_BLACK_PITCH_CLASSES)] = self.black_key_offsets
        # A black key sits at the right edge of the white key on its left, shifted.
        x = np.where(black, x + self.white_key_pitch * (0.5 + offsets[pitch_class]), x)
        return _readonly(x)

    @cached_property
    def x_range(self) -> tuple[float, float]:
        """(x_min, x_max) in metres: the left edge of A0's cell and the right edge of C8's."""
        centres = self.key_center_x
        half = self.white_key_pitch / 2
        return float(centres[0] - half), float(centres[-1] + half)

    @cached_property
    def key_boxes(self) -> NDArray[np.float64]:
        """(88, 6) float: each key's box at rest, ``x0 x1 y0 y1 z0 z1`` in metres, for drawing.

        White keys are drawn full width and full length (their narrower back parts are hidden
        under the black keys, which stand ``black_key_rise`` higher); the gap between white keys
        is left open.
        """
        black = self.is_black
        half_width = np.where(black, self.black_key_width, self.white_key_width) / 2
        y0 = np.where(black, self.black_region_y, 0.0)
        top = np.where(black, self.black_key_rise, 0.0)
        depth = np.where(black, self.black_key_height, self.white_key_height)
        x = self.key_center_x
        y1 = np.full(KEY_COUNT, self.white_key_length)
        boxes = np.stack([x - half_width, x + half_width, y0, y1, top - depth, top], axis=-1)
        return _readonly(boxes)

    @cached_property
    def key_back_x(self) -> NDArray[np.float64]:
        """(88, 2) float: x extent of each key beside the black keys (y >= ``black_region_y``).

        A white key is narrower there: it ends half a gap short of each neighbouring black key
        (or of its cell's edge where no black key borders it). A black key's extent is its box.
        """
        half_gap = self.white_key_gap / 2
        centres = self.key_center_x
        cell_half = self.white_key_pitch / 2
        left = centres - cell_half + half_gap
        right = centres + cell_half - half_gap
        black = self.is_black
        half_black = self.black_key_width / 2
        for key in range(KEY_COUNT):
            if black[key]:
                left[key], right[key] = centres[key] - half_black, centres[key] + half_black
                continue
            if key > 0 and black[key - 1]:
                left[key] = centres[key - 1] + half_black + half_gap
            if key < KEY_COUNT - 1 and black[key + 1]:
                right[key] = centres[key + 1] - half_black - half_gap
        return _readonly(np.stack([left, right], axis=-1))

    @cached_property
    def _black_centres_sorted(self) -> NDArray[np.float64]:
        return _readonly(self.key_center_x[self.black_key_indices])


GRAND = PianoGeometry()
"""The default keyboard (a modern concert grand)."""


def white_keys(*, geometry: PianoGeometry = GRAND) -> NDArray[np.int64]:
    """(52,) int: key indices of the white keys, left to right (A0 first, C8 last)."""
    return geometry.white_key_indices


def black_keys(*, geometry: PianoGeometry = GRAND) -> NDArray[np.int64]:
    """(36,) int: key indices of the black keys, left to right (A#0 first)."""
    return geometry.black_key_indices


def key_outlines(
    *, geometry: PianoGeometry = GRAND, points_per_edge: int = 6
) -> NDArray[np.float64]:
    """(88, 4 * points_per_edge + 1, 3) float: each key's top outline at rest, a closed
    polygon in metres (the drawn box's top, :attr:`PianoGeometry.key_boxes`), with points along
    each edge so that a lens' distortion bends it as it bends the key's edge."""
    x0, x1, y0, y1, _, z1 = np.moveaxis(geometry.key_boxes, -1, 0)
    t = np.arange(points_per_edge) / points_per_edge
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1), (x0, y0)]
    edges = []
    for (ax, ay), (bx, by) in itertools.pairwise(corners):
        edges.append(
            np.stack(
                [ax[:, None] + (bx - ax)[:, None] * t, ay[:, None] + (by - ay)[:, None] * t], -1
            )
        )
    outline = np.concatenate([*edges, np.stack([x0, y0], -1)[:, None]], axis=1)
    z = np.broadcast_to(z1[:, None, None], (*outline.shape[:2], 1))
    return np.concatenate([outline, z], axis=-1)


def key_under_point(points: ArrayLike, *, geometry: PianoGeometry = GRAND) -> NDArray[np.int64]:
    """The key whose top lies under each point, seen from above.

    In the front region (y below where the black keys begin) a point belongs to the white key
    whose cell (one white pitch wide, gap included, so no point falls between keys) holds its x.
    Behind it a black key takes the point when its x lies within the black key's width;
    otherwise the narrow back part of the white key on that side does.

    Parameters
    ----------
    points
        (..., 2) or (..., 3) positions in metres in the piano frame; z is ignored.
    geometry
        The keyboard.

    Returns
    -------
    (...,) int64 key index, -1 where the point lies off the keyboard (x outside A0..C8, y
    outside [0, white_key_length)) or is not finite.
    """
    points = np.asarray(points, dtype=float)
    x, y = points[..., 0], points[..., 1]
    x_min, x_max = geometry.x_range
    on_board = (x >= x_min) & (x < x_max) & (y >= 0) & (y < geometry.white_key_length)
    # NaN compares False everywhere, so NaN points are already off the board.
    x_safe = np.where(on_board, x, x_min)
    cell = np.floor((x_safe - x_min) / geometry.white_key_pitch).astype(np.int64)
    cell = np.clip(cell, 0, geometry.white_key_indices.size - 1)  # guards rounding at x_max
    key = geometry.white_key_indices[cell]
    black = _black_key_at_x(x_safe, geometry)
    key = np.where((y >= geometry.black_region_y) & (black >= 0), black, key)
    return np.where(on_board, key, -1)


def _black_key_at_x(x: NDArray[np.float64], geometry: PianoGeometry) -> NDArray[np.int64]:
    """(...,) key index of the black key whose width holds x, else -1 (y not considered)."""
    centres = geometry._black_centres_sorted
    right = np.clip(np.searchsorted(centres, x), 0, centres.size - 1)
    left = np.clip(right - 1, 0, centres.size - 1)
    nearer = np.where(np.abs(x - centres[left]) < np.abs(x - centres[right]), left, right)
    inside = np.abs(x - centres[nearer]) <= geometry.black_key_width / 2
    return np.where(inside, geometry.black_key_indices[nearer], -1)


def key_top_z(
    key: ArrayLike, depression: ArrayLike = 0.0, *, geometry: PianoGeometry = GRAND
) -> NDArray[np.float64]:
    """Height of a key's top surface in metres.

    Parameters
    ----------
    key
        (...,) int key index; -1 gives NaN.
    depression
        How far the key is pushed down, in metres (0 = at rest, ``key_travel`` = fully down);
        broadcast against ``key``.
    geometry
        The keyboard.

    Returns
    -------
    (...,) float: 0 - depression for a white key, ``black_key_rise`` - depression for a black one.
    """
    key = np.asarray(key)
    valid = (key >= 0) & (key < KEY_COUNT)
    rest = np.where(geometry.is_black[np.where(valid, key, 0)], geometry.black_key_rise, 0.0)
    return np.where(valid, rest - np.asarray(depression, dtype=float), np.nan)


def key_surface(
    key: int, *, geometry: PianoGeometry = GRAND
) -> tuple[float, float, float, float, float]:
    """The playing surface of one key at rest: ``(x_min, x_max, y_min, y_max, z_top)`` in metres.

    This is the key's drawn box top (see :attr:`PianoGeometry.key_boxes`); a white key's part
    between the black keys is narrower than this.
    """
    x0, x1, y0, y1, _, z1 = geometry.key_boxes[_check_key(key)]
    return float(x0), float(x1), float(y0), float(y1), float(z1)


def project_to_key_top(
    points: ArrayLike, key: ArrayLike, *, geometry: PianoGeometry = GRAND
) -> NDArray[np.float64]:
    """The point of a key's rest top surface nearest to each point.

    The surface is the key's real outline: a white key's full-width front part joined to its
    narrower back part (:attr:`PianoGeometry.key_back_x`), a black key's rectangle. The paper's
    MIDI-based IK (appendix A.2) projects fingertips onto the key they should press this way.

    Parameters
    ----------
    points
        (..., 3) positions in metres.
    key
        (...,) int key index, broadcast against ``points[..., 0]``; -1 gives NaN.
    geometry
        The keyboard.

    Returns
    -------
    (..., 3) float: a point with ``key_under_point(result) == key``, on the key's rest top.
    """
    points = np.asarray(points, dtype=float)
    key = np.asarray(key)
    valid = (key >= 0) & (key < KEY_COUNT)
    safe = np.where(valid, key, 0)
    x, y = points[..., 0], points[..., 1]
    x0, x1, y0, y1, _, _ = np.moveaxis(geometry.key_boxes[safe], -1, 0)
    back = geometry.key_back_x[safe]
    # The candidates are pulled in by a micrometre from every edge so that rounding never puts
    # the projected point on a neighbour's side of a shared boundary.
    eps = 1e-6
    # Candidate 1: the back part (the whole key for a black key).
    back_x = np.clip(x, back[..., 0] + eps, back[..., 1] - eps)
    back_y = np.clip(y, np.maximum(y0, geometry.black_region_y) + eps, y1 - eps)
    # Candidate 2: a white key's front part, which ends where the black keys begin.
    front_x = np.clip(x, x0 + eps, x1 - eps)
    front_y = np.clip(y, y0 + eps, geometry.black_region_y - eps)
    back_dist = (back_x - x) ** 2 + (back_y - y) ** 2
    front_dist = (front_x - x) ** 2 + (front_y - y) ** 2
    use_front = ~geometry.is_black[safe] & (front_dist < back_dist)
    result = np.stack(
        [
            np.where(use_front, front_x, back_x),
            np.where(use_front, front_y, back_y),
            key_top_z(safe, geometry=geometry),
        ],
        axis=-1,
    )
    return np.where(valid[..., None], result, np.nan)


def press_depth(
    points: ArrayLike, key: ArrayLike, *, geometry: PianoGeometry = GRAND
) -> NDArray[np.float64]:
    """How far below a key's rest top each point lies, in metres (positive = below).

    Parameters
    ----------
    points
        (..., 3) positions in metres.
    key
        (...,) int key index, broadcast against ``points[..., 0]``; -1 gives NaN.
    geometry
        The keyboard.

    Returns
    -------
    (...,) float depth; the horizontal position is not checked (use :func:`key_under_point`).
    """
    points = np.asarray(points, dtype=float)
    return key_top_z(key, geometry=geometry) - points[..., 2]


def key_target_point(key: ArrayLike, *, geometry: PianoGeometry = GRAND) -> NDArray[np.float64]:
    """The key's target point of the paper's reward (section 4.3, eq. 6).

    Horizontally the centre of the key's surface across its width; along its length,
    ``target_fraction`` (85 %) of the key's length from its back (pivot) end, that is 15 % of the
    length behind its front edge, where a pianist's finger strikes; vertically on the rest top.

    Parameters
    ----------
    key
        (...,) int key index; -1 gives NaN.
    geometry
        The keyboard.

    Returns
    -------
    (..., 3) float position in metres.
    """
    key = np.asarray(key)
    valid = (key >= 0) & (key < KEY_COUNT)
    safe = np.where(valid, key, 0)
    black = geometry.is_black[safe]
    length = np.where(black, geometry.black_key_length, geometry.white_key_length)
    y = geometry.white_key_length - geometry.target_fraction * length
    point = np.stack([geometry.key_center_x[safe], y, key_top_z(safe, geometry=geometry)], axis=-1)
    return np.where(valid[..., None], point, np.nan)


def pressed_keys(fingertips: ArrayLike, *, geometry: PianoGeometry = GRAND) -> NDArray[np.bool_]:
    """The keys the fingertips press.

    A fingertip presses the key under it (:func:`key_under_point`) when it lies more than
    :attr:`PianoGeometry.press_threshold` below that key's rest top, the black keys' tops being
    ``black_key_rise`` higher. A fingertip with a NaN coordinate presses nothing.

    Parameters
    ----------
    fingertips
        (..., K, 3) fingertip positions in metres.
    geometry
        The keyboard.

    Returns
    -------
    (..., 88) bool.
    """
    tips = np.asarray(fingertips, dtype=float)
    if tips.ndim < 2 or tips.shape[-1] != 3:
        raise ValueError(f"fingertips must have shape (..., K, 3), got {tips.shape}")
    batch, count = tips.shape[:-2], tips.shape[-2]
    flat = tips.reshape(-1, count, 3)
    key = key_under_point(flat, geometry=geometry)
    depth = press_depth(flat, key, geometry=geometry)
    with np.errstate(invalid="ignore"):
        pressing = (key >= 0) & (depth > geometry.press_threshold)
    # Scatter into one spare column (index 88) for the tips that press nothing, then drop it.
    rows = np.arange(flat.shape[0])[:, None]
    out = np.zeros((flat.shape[0], KEY_COUNT + 1), dtype=bool)
    out[rows, np.where(pressing, key, KEY_COUNT)] = True
    return out[:, :KEY_COUNT].reshape(*batch, KEY_COUNT)


def _check_key(key: int) -> int:
    key = int(key)
    if not 0 <= key < KEY_COUNT:
        raise ValueError(f"key index must lie in 0..{KEY_COUNT - 1}, got {key}")
    return key
