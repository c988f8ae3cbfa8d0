"""The keyboard geometry: layout, key under a point, surfaces, depths and pressed keys."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from pipeline.core import piano
from pipeline.core.piano import GRAND, KEY_COUNT, PianoGeometry

C4, CS4, D4, DS4, E4, F4, FS4, G4, GS4 = range(39, 48)
THRESHOLD = GRAND.press_threshold


def at(x: float, y: float, z: float = 0.0) -> np.ndarray:
    return np.array([x, y, z])


# ----------------------------------------------------------------------------- layout


def test_counts_and_ends():
    assert piano.white_keys().size == 52
    assert piano.black_keys().size == 36
    assert piano.white_keys()[0] == 0 and piano.key_name(0) == "A0"
    assert piano.white_keys()[-1] == KEY_COUNT - 1 and piano.key_name(87) == "C8"
    assert np.argmin(GRAND.key_center_x) == 0
    assert np.argmax(GRAND.key_center_x) == 87


def test_span_and_origin():
    x_min, x_max = GRAND.x_range
    assert x_max - x_min == pytest.approx(52 * 0.0235)
    assert x_max - x_min == pytest.approx(1.222)
    # x = 0 at the centre of middle C; octaves repeat every 7 white pitches.
    assert GRAND.key_center_x[C4] == pytest.approx(0.0)
    assert GRAND.key_center_x[C4 + 12] == pytest.approx(7 * 0.0235)
    assert np.all(np.diff(GRAND.key_center_x) > 0)


def test_pitch_names():
    assert piano.pitch_name(60) == "C4"
    assert piano.pitch_name(61) == "C#4"
    assert piano.pitch_name(21) == "A0"
    assert piano.pitch_name(108) == "C8"
    assert piano.key_name(C4) == "C4"
    assert piano.is_black_pitch(61) is True
    assert piano.is_black_pitch(60) is False
    assert piano.is_black_pitch([21, 22, 23]).tolist() == [False, True, False]


def test_black_keys_are_spread_in_their_groups():
    # C# and D# move apart, F# and A# move apart, G# sits on the G/A boundary.
    pitch = GRAND.white_key_pitch
    boundary = {CS4: 0.5, DS4: 1.5, FS4: 3.5, GS4: 4.5}
    shift = {key: GRAND.key_center_x[key] / pitch - b for key, b in boundary.items()}
    assert shift[CS4] == pytest.approx(-0.1)
    assert shift[DS4] == pytest.approx(0.1)
    assert shift[FS4] == pytest.approx(-1 / 7)
    assert shift[GS4] == pytest.approx(0.0)


def test_key_boxes():
    boxes = GRAND.key_boxes
    assert boxes.shape == (KEY_COUNT, 6)
    black = GRAND.is_black
    assert np.allclose(boxes[~black, 5], 0.0)
    assert np.allclose(boxes[black, 5], 0.012)
    assert np.allclose(boxes[~black, 1] - boxes[~black, 0], 0.0225)
    assert np.allclose(boxes[black, 1] - boxes[black, 0], 0.0125)
    assert np.allclose(boxes[black, 3] - boxes[black, 2], 0.095)
    assert np.allclose(boxes[:, 3], 0.150)
    for group in (boxes[~black], boxes[black]):
        assert np.all(group[1:, 0] > group[:-1, 1])  # neither white nor black keys overlap
    assert piano.key_surface(C4) == pytest.approx((-0.01125, 0.01125, 0.0, 0.15, 0.0))


def test_derived_arrays_are_read_only():
    with pytest.raises(ValueError):
        GRAND.key_boxes[0, 0] = 1.0
    with pytest.raises(ValueError):
        GRAND.is_black[0] = True


def test_geometry_rejects_a_black_key_off_its_boundary():
    with pytest.raises(ValueError, match="straddle"):
        PianoGeometry(black_key_offsets=(-0.4, 0.1, -1 / 7, 0.0, 1 / 7))
    with pytest.raises(ValueError, match="positive"):
        PianoGeometry(key_travel=0.0)


# ----------------------------------------------------------------------------- key under a point


def test_white_key_centres_are_under_themselves():
    keys = piano.white_keys()
    front = np.stack([GRAND.key_center_x[keys], np.full(keys.size, 0.02)], axis=-1)
    assert piano.key_under_point(front).tolist() == keys.tolist()
    back_x = GRAND.key_back_x[keys].mean(axis=-1)
    back = np.stack([back_x, np.full(keys.size, 0.12)], axis=-1)
    assert piano.key_under_point(back).tolist() == keys.tolist()


def test_black_key_centres_are_under_themselves():
    keys = piano.black_keys()
    points = np.stack([GRAND.key_center_x[keys], np.full(keys.size, 0.10)], axis=-1)
    assert piano.key_under_point(points).tolist() == keys.tolist()


def test_back_region_between_and_beside_black_keys():
    half = GRAND.black_key_width / 2
    cs_left = GRAND.key_center_x[CS4] - half
    cs_right = GRAND.key_center_x[CS4] + half
    y_back, y_front = 0.12, 0.03
    # Beside C#4 at the back: the narrow back parts of C4 and D4.
    assert piano.key_under_point(at(cs_left - 1e-4, y_back)) == C4
    assert piano.key_under_point(at(cs_right + 1e-4, y_back)) == D4
    assert piano.key_under_point(at(cs_right - 1e-4, y_back)) == CS4
    # Between C#4 and D#4 lies D4's back part.
    between = (GRAND.key_center_x[CS4] + GRAND.key_center_x[DS4]) / 2
    assert piano.key_under_point(at(between, y_back)) == D4
    # The same x in front of the black keys belongs to the white key by x.
    assert piano.key_under_point(at(cs_right - 1e-4, y_front)) == D4
    assert piano.key_under_point(at(GRAND.key_center_x[CS4], y_front)) == C4
    # Where the black keys begin.
    edge = GRAND.black_region_y
    assert piano.key_under_point(at(GRAND.key_center_x[CS4] + 1e-3, edge - 1e-6)) == C4
    assert piano.key_under_point(at(GRAND.key_center_x[CS4] + 1e-3, edge)) == CS4


def test_points_off_the_keyboard():
    x_min, x_max = GRAND.x_range
    points = np.array(
        [
            [0.0, -1e-4, 0.0],  # in front of the keys
            [0.0, 0.150, 0.0],  # behind them
            [x_min - 1e-4, 0.05, 0.0],
            [x_max, 0.05, 0.0],
            [np.nan, 0.05, 0.0],
            [0.0, np.nan, 0.0],
        ]
    )
    assert piano.key_under_point(points).tolist() == [-1] * len(points)
    assert piano.key_under_point(at(x_min, 0.0)) == 0
    assert piano.key_under_point(at(x_max - 1e-6, 0.149)) == 87


def test_key_under_point_keeps_batch_shape():
    points = np.zeros((4, 5, 3))
    assert piano.key_under_point(points).shape == (4, 5)
    assert piano.key_under_point(np.zeros((7, 2))).shape == (7,)


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-0.7, 0.8, allow_nan=False),
    y=st.floats(-0.05, 0.2, allow_nan=False),
)
def test_key_under_point_lies_in_that_keys_outline(x: float, y: float):
    key = int(piano.key_under_point(at(x, y)))
    if key < 0:
        x_min, x_max = GRAND.x_range
        assert not (x_min <= x < x_max and 0 <= y < 0.150)
        return
    cell = GRAND.white_key_pitch / 2
    if GRAND.is_black[key]:
        assert abs(x - GRAND.key_center_x[key]) <= GRAND.black_key_width / 2 + 1e-12
        assert y >= GRAND.black_region_y
    elif y < GRAND.black_region_y:
        assert abs(x - GRAND.key_center_x[key]) <= cell + 1e-12
    else:
        left, right = GRAND.key_back_x[key]
        half_gap = GRAND.white_key_gap / 2
        assert left - half_gap - 1e-12 <= x <= right + half_gap + 1e-12


# ----------------------------------------------------------------------------- surfaces and depth


def test_key_top_z():
    assert piano.key_top_z([C4, CS4]).tolist() == pytest.approx([0.0, 0.012])
    assert piano.key_top_z(C4, depression=0.01) == pytest.approx(-0.01)
    assert np.isnan(piano.key_top_z(-1))


def test_press_depth_is_relative_to_each_keys_top():
    points = np.array([[0.0, 0.02, -0.004], [0.0, 0.1, 0.004]])
    depth = piano.press_depth(points, [C4, CS4])
    assert depth.tolist() == pytest.approx([0.004, 0.008])
    assert np.isnan(piano.press_depth(points[0], -1))


def test_target_point_is_on_the_surface_at_85_percent():
    keys = np.arange(KEY_COUNT)
    target = piano.key_target_point(keys)
    assert target.shape == (KEY_COUNT, 3)
    boxes = GRAND.key_boxes
    assert np.allclose(target[:, 0], (boxes[:, 0] + boxes[:, 1]) / 2)
    assert np.allclose(target[:, 2], piano.key_top_z(keys))
    # 85 % of the length from the back (y = 0.150), i.e. 15 % behind the front edge.
    length = boxes[:, 3] - boxes[:, 2]
    assert np.allclose(boxes[:, 3] - target[:, 1], 0.85 * length)
    assert target[C4, 1] == pytest.approx(0.0225)
    assert target[CS4, 1] == pytest.approx(0.150 - 0.85 * 0.095)
    assert piano.key_under_point(target).tolist() == keys.tolist()
    assert np.isnan(piano.key_target_point(-1)).all()


@settings(max_examples=100, deadline=None)
@given(key=st.integers(0, KEY_COUNT - 1))
def test_key_under_target_point_is_the_key(key: int):
    assert piano.key_under_point(piano.key_target_point(key)) == key


@settings(max_examples=200, deadline=None)
@given(
    key=st.integers(0, KEY_COUNT - 1),
    point=arrays(np.float64, 3, elements=st.floats(-1.0, 1.0)),
)
def test_projection_lands_on_the_key(key: int, point: np.ndarray):
    projected = piano.project_to_key_top(point, key)
    assert piano.key_under_point(projected) == key
    assert projected[2] == pytest.approx(float(piano.key_top_z(key)))
    # Projecting again changes nothing (the projection is onto the surface).
    again = piano.project_to_key_top(projected, key)
    assert np.allclose(again, projected, atol=1e-9)


def test_projection_of_a_point_above_the_surface_drops_straight_down():
    target = piano.key_target_point(np.arange(KEY_COUNT))
    above = target + np.array([0.0, 0.0, 0.05])
    assert np.allclose(piano.project_to_key_top(above, np.arange(KEY_COUNT)), target)


# ----------------------------------------------------------------------------- pressed keys


def tips_at(*points: np.ndarray) -> np.ndarray:
    return np.stack(points)[None]  # one frame, K fingertips


def test_white_key_press_threshold():
    x, y, _ = piano.key_target_point(C4)
    above = piano.pressed_keys(tips_at(at(x, y, -THRESHOLD + 1e-4)))
    below = piano.pressed_keys(tips_at(at(x, y, -THRESHOLD - 1e-4)))
    assert above.shape == (1, KEY_COUNT)
    assert not above.any()
    assert np.flatnonzero(below[0]).tolist() == [C4]


def test_black_key_press_threshold_is_relative_to_its_own_top():
    x, y, top = piano.key_target_point(CS4)
    assert top == pytest.approx(0.012)
    above = piano.pressed_keys(tips_at(at(x, y, top - THRESHOLD + 1e-4)))
    below = piano.pressed_keys(tips_at(at(x, y, top - THRESHOLD - 1e-4)))
    assert not above.any()
    assert np.flatnonzero(below[0]).tolist() == [CS4]
    # 1 mm under the white tops but over the black key: the black key, never a white one.
    low = piano.pressed_keys(tips_at(at(x, y, -0.001)))
    assert np.flatnonzero(low[0]).tolist() == [CS4]


def test_white_key_pressed_between_black_keys():
    between = (GRAND.key_center_x[CS4] + GRAND.key_center_x[DS4]) / 2
    pressed = piano.pressed_keys(tips_at(at(between, 0.12, -THRESHOLD - 1e-4)))
    assert np.flatnonzero(pressed[0]).tolist() == [D4]


def test_several_tips_and_nan_tips():
    tips = tips_at(
        at(GRAND.key_center_x[C4], 0.02, -0.008),
        at(GRAND.key_center_x[E4], 0.02, -0.008),
        at(GRAND.key_center_x[E4], 0.03, -0.009),  # a second tip on the same key
        at(GRAND.key_center_x[G4], 0.02, 0.010),  # hovering
        at(np.nan, 0.02, -0.008),
        at(GRAND.key_center_x[F4], 0.20, -0.008),  # behind the keys
    )
    assert np.flatnonzero(piano.pressed_keys(tips)[0]).tolist() == [C4, E4]


def test_pressed_keys_rejects_bad_shapes():
    with pytest.raises(ValueError, match="fingertips"):
        piano.pressed_keys(np.zeros((4, 2)))


def naive_pressed_keys(tips: np.ndarray) -> np.ndarray:
    """One fingertip at a time, straight from the definition."""
    out = np.zeros((*tips.shape[:-2], KEY_COUNT), dtype=bool)
    for index in np.ndindex(*tips.shape[:-1]):
        point = tips[index]
        key = int(piano.key_under_point(point))
        if key >= 0 and float(piano.key_top_z(key)) - point[2] > THRESHOLD:
            out[index[:-1]][key] = True
    return out


@settings(max_examples=50, deadline=None)
@given(
    tips=arrays(
        np.float64,
        st.tuples(st.integers(1, 3), st.integers(1, 4), st.just(3)),
        elements=st.floats(-0.6, 0.7) | st.just(np.nan),
    )
)
def test_pressed_keys_matches_naive_twin(tips: np.ndarray):
    # Squash y and z into the region where keys are pressed or nearly so.
    tips = tips * [1.0, 0.15, 0.03]
    assert np.array_equal(piano.pressed_keys(tips), naive_pressed_keys(tips))
