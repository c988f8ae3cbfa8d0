"""The RANSAC inspector built from bare arrays: counts, filters, sorting, going to detections."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt

from pipeline.reconstruction.inspection import list_detections, rejections_per_bin
from widgets.ransac_inspector import (
    CAMERA_COLUMN,
    ERROR_COLUMN,
    FINGER_OF_JOINT,
    FRAME_COLUMN,
    HAND_COLUMN,
    JOINT_COLUMN,
    JOINT_NAMES,
    SORT_ROLE,
    RansacInspector,
    time_bin_starts,
)

CAMERAS = ("left", "top", "right")
FPS = 30.0
FRAMES = 150


def triangulation(seed: int, cameras=CAMERAS, frames=FRAMES) -> dict:
    """Random per-detection arrays (C, F, 2, 21) as a triangulation would give them."""
    rng = np.random.default_rng(seed)
    shape = (len(cameras), frames, 2, 21)
    detected = rng.random(shape) < 0.9
    inliers = detected & (rng.random(shape) < 0.85)
    error = np.where(detected, rng.gamma(1.5, 6.0, shape), np.nan)
    error[detected & (rng.random(shape) < 0.02)] = np.nan  # detections never triangulated
    force_in = detected & (rng.random(shape) < 0.01)
    force_out = detected & ~force_in & (rng.random(shape) < 0.01)
    inliers = (inliers | force_in) & ~force_out
    return {
        "cameras": cameras,
        "detected": detected,
        "inliers": inliers,
        "reproj_error": error,
        "score": np.where(detected, rng.random(shape), 0.0),
        "force_in": force_in,
        "force_out": force_out,
        "fps": FPS,
    }


def listed(data) -> np.ndarray:
    """(C, F, 2, 21) the detections the table lists: rejected or overridden."""
    detected = data["detected"]
    return detected & (~data["inliers"] | data["force_in"] | data["force_out"])


def set_data(widget: RansacInspector, data: dict) -> None:
    widget.set_data(
        data["cameras"],
        data["detected"],
        data["inliers"],
        data["reproj_error"],
        data["score"],
        force_in=data["force_in"],
        force_out=data["force_out"],
        fps=data["fps"],
    )


@pytest.fixture
def inspector(qtbot):
    widget = RansacInspector()
    qtbot.addWidget(widget)
    widget.resize(900, 700)
    data = triangulation(1)
    set_data(widget, data)
    return widget, data


def shown_column(widget: RansacInspector, column: int) -> list:
    model = widget.model
    return [model.index(row, column).data(SORT_ROLE) for row in range(model.rowCount())]


def test_builds_from_a_bare_model_with_nothing_to_show(qtbot):
    widget = RansacInspector()
    qtbot.addWidget(widget)
    assert widget.model.rowCount() == 0
    assert widget.rejected_count() == 0
    assert not widget.heatmap.has_data()
    assert "No detections" in widget.summary_label.text()
    assert not widget.grab().isNull()


def test_counts_and_summary(inspector):
    widget, data = inspector
    rejected = data["detected"] & ~data["inliers"] & ~data["force_out"]
    assert widget.rejected_count() == np.count_nonzero(rejected)
    assert widget.model.rowCount() == np.count_nonzero(listed(data))
    shares = rejected.sum(axis=(1, 2, 3)) / data["detected"].sum(axis=(1, 2, 3))
    assert widget.rejection_rates() == pytest.approx(dict(zip(CAMERAS, shares, strict=True)))
    text = widget.summary_label.text()
    assert f"{np.count_nonzero(rejected):,}" in text
    assert f"right {shares[2]:.1%}" in text
    assert f"{np.count_nonzero(data['force_out']):,} forced out" in text


@pytest.mark.parametrize(
    ("control", "value", "expected"),
    [
        ("hand", 2, lambda a: a["hand"] == 1),
        ("finger", 2, lambda a: a["finger"] == 1),  # the thumb
        ("finger", 1, lambda a: a["finger"] == 0),  # the wrist
        ("camera", 3, lambda a: a["camera"] == 2),
        ("min_error", 12.5, lambda a: a["error"] >= 12.5),
        ("overridden", True, lambda a: a["forced"]),
    ],
)
def test_each_filter_leaves_the_matching_rows(inspector, control, value, expected):
    widget, data = inspector
    camera, _, hand, joint = np.nonzero(listed(data))
    where = np.nonzero(listed(data))
    error = data["reproj_error"][where]
    with np.errstate(invalid="ignore"):
        attributes = {
            "hand": hand,
            "finger": FINGER_OF_JOINT[joint],
            "camera": camera,
            "error": np.nan_to_num(error, nan=-1.0),
            "forced": (data["force_in"] | data["force_out"])[where],
        }
    if control == "min_error":
        widget.min_error_box.setValue(value)
    elif control == "overridden":
        widget.overridden_only_box.setChecked(value)
    else:
        getattr(widget, f"{control}_filter").setCurrentIndex(value)
    count = int(np.count_nonzero(expected(attributes)))
    assert 0 < count < len(camera)
    assert widget.model.rowCount() == count
    assert widget.shown_label.text() == f"{count:,} of {len(camera):,} shown"


def test_filters_combine(inspector):
    widget, data = inspector
    widget.hand_filter.setCurrentIndex(1)  # left
    widget.camera_filter.setCurrentIndex(2)  # top
    widget.min_error_box.setValue(5.0)
    mask = listed(data)[1, :, 0] & (data["reproj_error"][1, :, 0] >= 5.0)
    assert widget.model.rowCount() == np.count_nonzero(mask)
    frames = shown_column(widget, FRAME_COLUMN)
    assert sorted(frames) == sorted(np.nonzero(mask)[0].tolist())


@pytest.mark.parametrize("order", [Qt.SortOrder.AscendingOrder, Qt.SortOrder.DescendingOrder])
def test_sorting_by_error_orders_the_rows_with_missing_errors_last(inspector, order):
    widget, data = inspector
    widget.table.sortByColumn(ERROR_COLUMN, order)
    errors = np.array(shown_column(widget, ERROR_COLUMN))
    finite = errors[np.isfinite(errors)]
    assert np.isnan(errors[len(finite) :]).all() and len(finite) < len(errors)
    step = np.diff(finite)
    assert (step >= 0).all() if order == Qt.SortOrder.AscendingOrder else (step <= 0).all()
    expected = data["reproj_error"][listed(data)]
    np.testing.assert_array_equal(np.sort(finite), np.sort(expected[np.isfinite(expected)]))


def test_sorting_keeps_working_under_a_filter(inspector):
    widget, _ = inspector
    widget.camera_filter.setCurrentIndex(3)
    widget.table.sortByColumn(FRAME_COLUMN, Qt.SortOrder.DescendingOrder)
    frames = shown_column(widget, FRAME_COLUMN)
    assert frames == sorted(frames, reverse=True)
    assert set(shown_column(widget, CAMERA_COLUMN)) == {2}


@pytest.mark.parametrize("row", [0, 7, 42])
def test_activating_a_row_goes_to_its_detection(qtbot, inspector, row):
    widget, _ = inspector
    widget.show()
    qtbot.waitExposed(widget)
    table = widget.table
    index = widget.model.index(row, 0)
    table.setCurrentIndex(index)
    texts = [widget.model.index(row, c).data() for c in range(widget.model.columnCount())]
    with qtbot.waitSignal(widget.goTo) as blocker:
        qtbot.keyClick(table, Qt.Key.Key_Return)
    frame, camera, hand, joint = blocker.args
    assert str(frame) == texts[FRAME_COLUMN]
    assert camera == texts[CAMERA_COLUMN]
    assert "LR"[hand] == texts[HAND_COLUMN]
    assert JOINT_NAMES[joint] == texts[JOINT_COLUMN]


def per_cell_expectation(data, bin_s, by_joint):
    """Counts (C, 2, G, B) of rejections and the worst frame of each cell, computed naively."""
    rejected = data["detected"] & ~data["inliers"] & ~data["force_out"]
    groups = (
        [[j] for j in range(21)]
        if by_joint
        else [[0], *[list(range(1 + 4 * d, 5 + 4 * d)) for d in range(5)]]
    )
    per_frame = np.stack([rejected[..., g].sum(axis=-1) for g in groups], axis=-1)
    step = round(bin_s * FPS)
    bins = -(-FRAMES // step)
    counts = np.zeros((len(CAMERAS), 2, len(groups), bins), dtype=int)
    worst = np.zeros_like(counts)
    for b in range(bins):
        chunk = per_frame[:, b * step : (b + 1) * step]  # (C, n, 2, G)
        counts[..., b] = chunk.sum(axis=1)
        worst[..., b] = b * step + chunk.argmax(axis=1)
    return counts, worst


@pytest.mark.parametrize(("bin_s", "by_joint"), [(1.0, False), (2.0, True), (0.5, False)])
def test_heat_map_counts_rejections_per_row_and_time_bin(inspector, bin_s, by_joint):
    widget, data = inspector
    widget.set_bin_seconds(bin_s)
    widget.set_rows_by_joint(by_joint)
    counts, _ = per_cell_expectation(data, bin_s, by_joint)
    np.testing.assert_array_equal(widget.heatmap.values, counts.reshape(-1, counts.shape[-1]))


@pytest.mark.parametrize("by_joint", [False, True])
def test_clicking_a_heat_map_cell_goes_to_its_worst_frame(qtbot, inspector, by_joint):
    widget, data = inspector
    widget.show()
    qtbot.waitExposed(widget)
    widget.set_rows_by_joint(by_joint)
    counts, worst = per_cell_expectation(data, 1.0, by_joint)
    camera, hand, group, column = np.unravel_index(np.argmax(counts), counts.shape)
    row = (camera * 2 + hand) * counts.shape[2] + group
    centre = widget.heatmap.cell_rect(int(row), int(column)).center().toPoint()
    with qtbot.waitSignal(widget.goTo) as blocker:
        qtbot.mouseClick(widget.heatmap, Qt.MouseButton.LeftButton, pos=centre)
    joint = int(group) if by_joint else (0 if group == 0 else -1)
    assert blocker.args == [
        int(worst[camera, hand, group, column]),
        CAMERAS[camera],
        int(hand),
        joint,
    ]


def test_set_data_again_keeps_filters_and_sort_order(inspector):
    widget, _ = inspector
    widget.hand_filter.setCurrentIndex(2)  # right
    widget.camera_filter.setCurrentIndex(3)  # "right" camera
    widget.min_error_box.setValue(8.0)
    widget.table.sortByColumn(ERROR_COLUMN, Qt.SortOrder.DescendingOrder)
    # A new triangulation, with the cameras in another order.
    data = triangulation(2, cameras=("right", "left", "top"), frames=120)
    set_data(widget, data)
    assert widget.hand_filter.currentIndex() == 2
    assert widget.camera_filter.currentText() == "right"
    assert widget.min_error_box.value() == 8.0
    mask = listed(data)[0, :, 1] & (data["reproj_error"][0, :, 1] >= 8.0)
    assert widget.model.rowCount() == np.count_nonzero(mask)
    errors = shown_column(widget, ERROR_COLUMN)
    assert errors == sorted(errors, reverse=True)
    assert widget.table.horizontalHeader().sortIndicatorSection() == ERROR_COLUMN


def test_a_camera_filter_for_a_camera_that_is_gone_falls_back_to_all(inspector):
    widget, _ = inspector
    widget.camera_filter.setCurrentIndex(2)  # "top"
    data = triangulation(3, cameras=("a", "b"))
    set_data(widget, data)
    assert widget.camera_filter.currentText() == "All cameras"
    assert widget.model.rowCount() == np.count_nonzero(listed(data))


def test_refuses_arrays_of_the_wrong_shape(inspector):
    widget, data = inspector
    with pytest.raises(ValueError, match="detected must be"):
        widget.set_data(
            CAMERAS[:2], data["detected"], data["inliers"], data["reproj_error"], data["score"]
        )
    with pytest.raises(ValueError, match="score must have the shape"):
        widget.set_data(
            CAMERAS, data["detected"], data["inliers"], data["reproj_error"], data["score"][:, :10]
        )
    with pytest.raises(ValueError, match="fps must be positive"):
        set_data(widget, {**data, "fps": 0.0})


def test_time_bins_hold_whole_frames_at_fractional_rates():
    starts = time_bin_starts(1317, 1.0, 59.94)
    assert len(starts) == 22 and starts[0] == 0
    assert set(np.diff(starts).tolist()) <= {59, 60}
    rejected = np.ones((1, 1317, 2, 21), dtype=bool)
    rows = list_detections(rejected, ~rejected, np.zeros(rejected.shape), np.ones(rejected.shape))
    counts = rejections_per_bin(rows, starts, by_joint=False)
    assert counts.shape == (1, 2, 6, 22) and counts.sum() == 1317 * 42
    assert counts[0, 0, 1, :].tolist() == [4 * n for n in np.diff([*starts, 1317])]


def test_the_selected_detection_stays_selected_when_sorting(inspector):
    widget, _ = inspector
    table = widget.table
    table.selectRow(10)
    chosen = widget.model.detection(table.currentIndex().row())
    table.sortByColumn(FRAME_COLUMN, Qt.SortOrder.AscendingOrder)
    current = table.currentIndex()
    assert current.isValid() and current.row() != 10
    assert widget.model.detection(current.row()) == chosen


def test_the_selected_detection_follows_a_filter_or_leaves_with_it(inspector):
    widget, _ = inspector
    table = widget.table
    table.selectRow(5)
    chosen = widget.model.detection(table.currentIndex().row())
    widget.camera_filter.setCurrentIndex(chosen.camera + 1)  # only its camera
    assert table.currentIndex().isValid()
    assert widget.model.detection(table.currentIndex().row()) == chosen
    other = (chosen.camera + 1) % len(widget.cameras)
    widget.camera_filter.setCurrentIndex(other + 1)  # filtered out: nothing stays selected
    assert not table.currentIndex().isValid()
