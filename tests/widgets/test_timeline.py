"""The timeline: time <-> x geometry, scrubbing, lanes placed at common time, cached painting."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import QPoint, QPointF, Qt
from PySide6.QtGui import QColor, QWheelEvent
from PySide6.QtWidgets import QApplication

from pipeline.core.midi import Notes
from widgets.timeline import (
    ENVELOPE,
    NOTE_DEFAULT,
    Timeline,
    column_density,
    column_maxima,
    format_time,
    marker_levels,
)

FPS = 60.0
FRAMES = 600  # 10 s


@pytest.fixture
def timeline(qtbot):
    view = Timeline(FRAMES, FPS)
    qtbot.addWidget(view)
    view.resize(900, 320)
    view.show()
    qtbot.waitExposed(view)
    return view


def pixel(view: Timeline, x: float, y: float) -> QColor:
    return view.grab().toImage().pixelColor(round(x), round(y))


def close_to(color: QColor, target: QColor, tolerance: int = 40) -> bool:
    return all(
        abs(a - b) <= tolerance
        for a, b in zip(color.getRgb()[:3], target.getRgb()[:3], strict=True)
    )


def filled(color: QColor) -> bool:
    """Whether a pixel of an envelope lane lies under the envelope (its green fill)."""
    return color.green() - color.red() > 0.5 * (ENVELOPE.green() - ENVELOPE.red())


def test_builds_from_a_bare_model_and_paints(qtbot):
    view = Timeline()
    qtbot.addWidget(view)
    view.resize(400, 200)
    image = view.grab().toImage()
    assert not image.isNull()
    view.set_frame(5)
    assert view.frame == 0  # an empty timeline has only frame 0


def test_time_and_x_convert_both_ways(timeline):
    timeline.set_view(2.0, 4.0)
    start, end = timeline.visible_range()
    assert (start, end) == pytest.approx((2.0, 4.0))
    assert timeline.time_to_x(2.0) == pytest.approx(timeline.plot_left)
    x = timeline.frame_to_x(180)  # 3 s
    assert timeline.x_to_time(x) == pytest.approx(3.0)
    assert timeline.x_to_frame(x) == 180
    assert timeline.x_to_frame(timeline.time_to_x(-5.0)) == 0
    assert timeline.x_to_frame(timeline.time_to_x(50.0)) == FRAMES - 1


def test_pressing_and_dragging_request_the_frame_under_the_mouse(qtbot, timeline):
    timeline.set_view(0.0, 2.0)  # about 6 px per frame: a rounded x lands on its frame
    y = round(timeline.lane_rect("notes").center().y())
    requested = []
    timeline.frameRequested.connect(requested.append)
    qtbot.mousePress(
        timeline, Qt.MouseButton.LeftButton, pos=QPoint(round(timeline.frame_to_x(10)), y)
    )
    for frame in (20, 20, 30):
        qtbot.mouseMove(timeline, QPoint(round(timeline.frame_to_x(frame)), y))
    qtbot.mouseRelease(
        timeline, Qt.MouseButton.LeftButton, pos=QPoint(round(timeline.frame_to_x(30)), y)
    )
    qtbot.mouseMove(timeline, QPoint(round(timeline.frame_to_x(40)), y))  # released: no seek
    assert requested == [10, 20, 30]
    assert timeline.frame == 0  # the owner moves the playhead, with set_frame


def test_set_frame_moves_the_playhead_without_emitting(qtbot, timeline):
    requested = []
    timeline.frameRequested.connect(requested.append)
    timeline.set_frame(250)
    timeline.set_frame(10_000)
    assert timeline.frame == FRAMES - 1
    assert requested == []


def test_arrow_keys_request_neighbouring_frames(qtbot, timeline):
    timeline.set_frame(100)
    requested = []
    timeline.frameRequested.connect(requested.append)
    qtbot.keyClick(timeline, Qt.Key.Key_Right)
    qtbot.keyClick(timeline, Qt.Key.Key_Left)
    qtbot.keyClick(timeline, Qt.Key.Key_End)
    qtbot.keyClick(timeline, Qt.Key.Key_Home)
    assert requested == [101, 99, FRAMES - 1, 0]


def test_midi_offset_moves_the_notes(qtbot, timeline):
    timeline.set_notes(Notes([1.0], [1.5], [60]))
    timeline.set_view(0.0, 4.0)
    y = timeline.pitch_to_y(60)
    before = float(timeline.time_to_x(timeline.note_time_s(1.25)))
    assert close_to(pixel(timeline, before, y), NOTE_DEFAULT)
    timeline.set_midi_offset(1.0)
    after = float(timeline.time_to_x(timeline.note_time_s(1.25)))
    assert after - before == pytest.approx(
        1.0 * (timeline.time_to_x(1.0) - timeline.time_to_x(0.0))
    )
    assert not close_to(pixel(timeline, before, y), NOTE_DEFAULT)
    assert close_to(pixel(timeline, after, y), NOTE_DEFAULT)


def test_notes_coloured_by_hand_and_checked(timeline):
    notes = Notes([0.5, 1.0], [0.9, 1.4], [48, 72])
    timeline.set_notes(notes, hand=[0, 1])
    assert timeline.pitch_range() == (47, 73)
    with pytest.raises(ValueError, match="shape"):
        timeline.set_notes(notes, hand=[0])
    with pytest.raises(ValueError, match="left"):
        timeline.set_notes(notes, hand=[0, 2])


def test_envelope_is_drawn_at_camera_time_minus_offset(timeline):
    values = np.zeros(2000, np.float32)  # 10 s at 200 Hz
    values[398:403] = 1.0  # a spike at 2.0 s on the camera's clock
    timeline.set_envelopes({"cam1": (values, 200.0, 30.0)})  # 30 frames = 0.5 s at 60 fps
    timeline.set_view(0.0, 4.0)
    assert timeline.envelope_cameras() == ["cam1"]
    assert timeline.envelope_time_s("cam1", 2.0) == pytest.approx(1.5)
    lane = timeline.lane_rect("envelope", "cam1")
    y = lane.top() + lane.height() * 0.4
    assert filled(pixel(timeline, timeline.time_to_x(1.5), y))
    assert not filled(pixel(timeline, timeline.time_to_x(2.0), y))
    timeline.set_camera_offsets({"cam1": -30.0})  # now at 2.5 s
    assert filled(pixel(timeline, timeline.time_to_x(2.5), y))
    assert not filled(pixel(timeline, timeline.time_to_x(1.5), y))


@pytest.mark.parametrize(
    "envelope",
    [
        (np.zeros((10, 2)), 200.0, 0.0),
        (np.array([0.0, np.nan]), 200.0, 0.0),
        (np.zeros(10), 0.0, 0.0),
        (np.zeros(10), 200.0, np.inf),
    ],
)
def test_bad_envelopes_are_refused(timeline, envelope):
    with pytest.raises(ValueError, match="cam0"):
        timeline.set_envelopes({"cam0": envelope})
    assert timeline.envelope_cameras() == []


def test_markers_show_their_cluster(timeline):
    frames = np.r_[np.full(20, 240), 241, 242, 420]
    timeline.set_markers("rejections", frames, color="#ff0000")
    timeline.set_view(0.0, 10.0)
    lane = timeline.lane_rect("markers", "rejections")
    top = lane.top() + 4
    assert pixel(timeline, timeline.frame_to_x(240), top).red() > 200
    assert pixel(timeline, timeline.frame_to_x(420), top).red() < 100  # a lone marker: short
    assert pixel(timeline, timeline.frame_to_x(420), lane.bottom() - 2).red() > 150
    assert pixel(timeline, timeline.frame_to_x(330), lane.bottom() - 2).red() < 100
    timeline.set_markers("IK corrections", [1, 2], weights=[0.5, 2.0])
    assert timeline.marker_names() == ["rejections", "IK corrections"]
    timeline.remove_markers("rejections")
    assert timeline.marker_names() == ["IK corrections"]


@pytest.mark.parametrize(
    ("frames", "weights", "match"),
    [
        (np.zeros((2, 2), int), None, "shape"),
        ([1.5, 2.0], None, "integers"),
        ([1, 2], [1.0], "weights"),
        ([1, 2], [1.0, -1.0], ">= 0"),
        ([1, 2], [1.0, np.nan], "finite"),
    ],
)
def test_bad_markers_are_refused(timeline, frames, weights, match):
    with pytest.raises(ValueError, match=match):
        timeline.set_markers("rejections", frames, weights)
    assert timeline.marker_names() == []


def test_wheel_zooms_around_the_cursor(qtbot, timeline):
    x = timeline.time_to_x(3.0)
    start, end = timeline.visible_range()
    event = QWheelEvent(
        QPointF(x, 50),
        timeline.mapToGlobal(QPointF(x, 50)),
        QPoint(0, 0),
        QPoint(0, 240),
        Qt.MouseButton.NoButton,
        Qt.KeyboardModifier.ControlModifier,
        Qt.ScrollPhase.NoScrollPhase,
        False,
    )
    QApplication.sendEvent(timeline, event)
    new_start, new_end = timeline.visible_range()
    assert new_end - new_start == pytest.approx((end - start) / 2)
    assert timeline.x_to_time(x) == pytest.approx(3.0)


def test_fit_all_shows_the_timeline_and_the_data(timeline):
    timeline.set_notes(Notes([11.0], [12.0], [60]))  # after the last frame
    timeline.zoom(8.0)
    timeline.fit_all()
    start, end = timeline.visible_range()
    assert start <= 0.0 and end >= 12.0


def test_the_view_pages_to_follow_the_playhead(timeline):
    timeline.set_view(0.0, 2.0)
    timeline.set_frame(59)
    assert timeline.visible_range()[0] == pytest.approx(0.0)
    timeline.set_frame(300)  # 5 s: outside the view
    start, end = timeline.visible_range()
    assert start < 5.0 < end
    assert end - start == pytest.approx(2.0)
    timeline.set_follow_playhead(False)
    timeline.set_frame(550)
    assert timeline.visible_range() == pytest.approx((start, end))


def test_moving_the_playhead_reuses_the_cached_layers(qtbot, timeline, monkeypatch):
    timeline.set_notes(Notes([1.0], [2.0], [60]))
    timeline.set_view(0.0, 10.0)
    timeline.grab()  # the cache is built
    renders = []
    original = Timeline._render_static
    monkeypatch.setattr(
        Timeline, "_render_static", lambda self, r: renders.append(r) or original(self, r)
    )
    for frame in range(0, 500, 25):
        timeline.set_frame(frame)
        timeline.repaint()
    assert renders == []
    x = timeline.frame_to_x(475)
    assert pixel(timeline, x, timeline.lane_rect("notes").bottom() - 2).red() > 200  # playhead
    timeline.set_midi_offset(0.5)  # data changed: the layers are redrawn once
    timeline.repaint()
    assert len(renders) == 1


def test_a_long_session_paints(qtbot):
    rng = np.random.default_rng(0)
    onset = np.sort(rng.uniform(0, 600, 5000))
    notes = Notes(onset, onset + rng.uniform(0.05, 1.0, 5000), rng.integers(21, 109, 5000))
    view = Timeline(round(600 * 59.94), 59.94)
    qtbot.addWidget(view)
    view.resize(1200, 400)
    view.set_notes(notes)
    view.set_envelopes({"cam0": (rng.random(120_000).astype(np.float32), 200.0, 0.0)})
    view.set_markers("rejections", rng.integers(0, 35_000, 2000))
    image = view.grab().toImage()
    colors = {image.pixel(x, y) for x in range(0, 1200, 7) for y in range(0, 400, 7)}
    assert len(colors) > 20


def test_column_maxima_matches_a_naive_twin():
    rng = np.random.default_rng(3)
    values = rng.random(1000).astype(np.float32)
    rate, start = 100.0, -0.3  # samples from -0.3 s to 9.69 s
    # Several samples per column, from before the signal to after it.
    t0, dt, n = -1.0001234, 0.0371357, 300
    got = column_maxima(values, rate, start, t0, dt, n)
    t = start + np.arange(1000) / rate
    for c in range(n):
        inside = (t >= t0 + c * dt) & (t < t0 + (c + 1) * dt)
        if inside.any():
            assert got[c] == pytest.approx(values[inside].max())
    assert np.isnan(got[0]) and np.isnan(got[-1])


def test_column_maxima_zoomed_in_interpolates_between_samples():
    values = np.array([0.0, 1.0, 0.0], np.float32)
    got = column_maxima(values, 1.0, 0.0, 0.0, 0.25, 10)  # four columns per sample
    expected = [0.0, 0.375, 0.625, 0.875, 1.0, 0.625, 0.375, 0.125, 0.0]
    assert got[:9] == pytest.approx(expected)
    assert np.isnan(got[9])  # centred at 2.375 s, after the last sample


def test_column_density_sums_weights_per_column():
    times = np.array([0.05, 0.06, 0.15, 0.95, 1.5])
    weights = np.array([1.0, 2.0, 0.5, 1.0, 9.0])
    assert column_density(times, weights, 0.0, 0.1, 10).tolist() == [
        3.0, 0.5, 0, 0, 0, 0, 0, 0, 0, 1.0,
    ]  # fmt: skip


def test_a_sparse_marker_lane_keeps_single_markers_visible():
    density = np.zeros(100)
    density[[10, 50]] = [1.0, 16.0]
    levels = marker_levels(density)
    assert levels[50] == 1.0 and levels[10] == pytest.approx(0.25)  # square root of 1/16
    assert np.count_nonzero(levels) == 2


def test_a_dense_marker_lane_shows_where_markers_exceed_the_usual():
    # A few rejections in every column and a burst: the burst stands out, not a solid bar.
    density = np.random.default_rng(0).poisson(8.0, 400).astype(float) + 1.0
    density[200:204] = 40.0
    levels = marker_levels(density)
    assert np.all(levels[200:204] == 1.0)
    assert np.median(levels) < 0.3 and np.all(levels > 0)


@pytest.mark.parametrize(
    ("seconds", "step", "text"),
    [(65.2, 0.1, "1:05.2"), (5.0, 1.0, "0:05"), (59.96, 1.0, "1:00"), (-0.5, 0.5, "-0:00.5")],
)
def test_format_time(seconds, step, text):
    assert format_time(seconds, step) == text
