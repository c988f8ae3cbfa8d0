"""The RANSAC inspector: which 2D detections the triangulation rejected, where and when.

:class:`RansacInspector` takes the per-detection arrays of a triangulation on the common timeline
and shows

- a summary line: how many detections were rejected, and the share per camera;
- a heat map of rejections per (camera, hand, finger or joint) row and time bin column; clicking
  a cell goes to the frame with the most rejections in it;
- a table of the rejected (and the overridden) detections, sortable and filtered by hand, finger,
  camera, a minimum reprojection error and "overridden only".

Going to a detection (activating a table row, clicking a heat-map cell) emits
:attr:`RansacInspector.goTo`. Rejected means detected and not an inlier; a detection the user
forced out is counted apart ("forced out"), not as a RANSAC rejection.

The table holds one row per rejected or overridden detection (a long session has hundreds of
thousands): the model serves them from numpy arrays and filters and sorts them with numpy (a
QSortFilterProxyModel would call back into Python for every row, and Qt's own sort for every
comparison: seconds for a ten-minute session).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from PySide6.QtCore import (
    QAbstractTableModel,
    QModelIndex,
    QPersistentModelIndex,
    Qt,
    Signal,
)
from PySide6.QtGui import QFontMetrics
from PySide6.QtWidgets import (
    QAbstractItemView,
    QCheckBox,
    QComboBox,
    QDoubleSpinBox,
    QHBoxLayout,
    QHeaderView,
    QLabel,
    QSplitter,
    QTableView,
    QVBoxLayout,
    QWidget,
)

from pipeline.core.skeleton import JOINT_NAMES
from pipeline.reconstruction.inspection import (
    GROUP_NAMES,
    GROUP_OF_JOINT,
    DetectionRows,
    Override,
    list_detections,
    rejections_per_bin,
    rejections_per_frame,
)
from widgets.plots import HeatMap

__all__ = [
    "COLUMNS",
    "FINGER_NAMES",
    "FINGER_OF_JOINT",
    "HAND_NAMES",
    "JOINT_NAMES",
    "OVERRIDE_NAMES",
    "SORT_ROLE",
    "Detection",
    "DetectionRows",
    "RansacInspector",
    "RejectionTableModel",
    "time_bin_starts",
]

#: The 21 joints in MediaPipe's order.
JOINT_NAMES: tuple[str, ...] = JOINT_NAMES
#: The groups of joints the filters and the heat map's coarse rows use: the wrist, then the digits.
FINGER_NAMES: tuple[str, ...] = GROUP_NAMES
#: ``(21,)`` index into :data:`FINGER_NAMES` of each joint (wrist 0; thumb 1-4 -> 1; ...).
FINGER_OF_JOINT: NDArray[np.intp] = GROUP_OF_JOINT
#: Hand 0 is the left hand, 1 the right.
HAND_NAMES: tuple[str, ...] = ("L", "R")
#: The override column's text for 0 (none), 1 (forced in) and 2 (forced out).
OVERRIDE_NAMES: tuple[str, ...] = ("", "forced in", "forced out")
#: The table's columns, in order.
COLUMNS: tuple[str, ...] = (
    "Frame",
    "Time (s)",
    "Camera",
    "Hand",
    "Finger",
    "Joint",
    "Error (px)",
    "Score",
    "Override",
)
(
    FRAME_COLUMN,
    TIME_COLUMN,
    CAMERA_COLUMN,
    HAND_COLUMN,
    FINGER_COLUMN,
    JOINT_COLUMN,
    ERROR_COLUMN,
    SCORE_COLUMN,
    OVERRIDE_COLUMN,
) = range(len(COLUMNS))
#: The item data role holding a cell's raw value (int or float; NaN for a missing error).
SORT_ROLE = Qt.ItemDataRole.UserRole


class Detection(NamedTuple):
    """One row of the table: a single detection of one joint by one camera in one frame."""

    frame: int
    camera: int
    hand: int
    joint: int
    error_px: float
    score: float
    override: int


def _column(rows: DetectionRows, column: int) -> NDArray:
    """``(N,)`` the raw values of a table column (frames for the time column)."""
    return {
        FRAME_COLUMN: rows.frame,
        TIME_COLUMN: rows.frame,
        CAMERA_COLUMN: rows.camera,
        HAND_COLUMN: rows.hand,
        FINGER_COLUMN: rows.finger,
        JOINT_COLUMN: rows.joint,
        ERROR_COLUMN: rows.error,
        SCORE_COLUMN: rows.score,
        OVERRIDE_COLUMN: rows.override,
    }[column]


def _sorted_order(rows: DetectionRows, column: int, order: Qt.SortOrder) -> NDArray[np.intp]:
    """Row indices sorted by ``column``; ties keep the canonical order, missing values go last."""
    ascending = order == Qt.SortOrder.AscendingOrder
    if column < 0 or (column in (FRAME_COLUMN, TIME_COLUMN) and ascending):
        return np.arange(len(rows))  # the canonical order is frame-major
    if column == ERROR_COLUMN:
        return rows.by_error(descending=not ascending)
    key = _column(rows, column).astype(np.float64)
    if order == Qt.SortOrder.DescendingOrder:
        key = -key
    return np.argsort(np.where(np.isnan(key), np.inf, key), kind="stable")


# ----------------------------------------------------------------------------------------------
# Models


class RejectionTableModel(QAbstractTableModel):
    """The rejected and overridden detections, one row each (see :data:`COLUMNS`), filtered and
    sorted.

    Serves every cell from numpy arrays; :meth:`sort` and :meth:`set_filters` choose the rows
    with numpy too. The model's rows are those the filters let through, in the sort order; a
    view never calls back into Python per row (a long session lists hundreds of thousands).

    Parameters
    ----------
    parent
        The Qt parent.
    """

    def __init__(self, parent=None) -> None:
        super().__init__(parent)
        self._rows = DetectionRows.empty()
        self._order = np.arange(0)
        self._cameras: tuple[str, ...] = ()
        self._fps = 1.0
        self._sort: tuple[int, Qt.SortOrder] = (-1, Qt.SortOrder.AscendingOrder)
        self._filters: dict[str, Any] = {
            "hand": None,
            "finger": None,
            "camera": None,
            "min_error_px": 0.0,
            "overridden_only": False,
        }

    # Data -------------------------------------------------------------------------------------

    @property
    def rows(self) -> DetectionRows:
        """Every row in canonical order, filtered or not (what :meth:`canonical_row` indexes)."""
        return self._rows

    @property
    def cameras(self) -> tuple[str, ...]:
        return self._cameras

    def set_rows(self, rows: DetectionRows, cameras: Sequence[str], fps: float) -> None:
        """Show ``rows`` (keeping the filters and the sort order)."""
        self.beginResetModel()
        self._rows, self._cameras, self._fps = rows, tuple(cameras), float(fps)
        self._order = self._chosen_order()
        self.endResetModel()

    @property
    def row_order(self) -> NDArray[np.intp]:
        """``(n,)`` the canonical index of each model row (a new array after each change)."""
        return self._order

    def canonical_row(self, row: int) -> int:
        """The canonical index (into :attr:`rows`) of the model's row ``row``."""
        return int(self._order[row])

    def detection(self, row: int) -> Detection:
        """The detection shown in the model's row ``row``."""
        i = self._order[row]
        rows = self._rows
        return Detection(
            int(rows.frame[i]),
            int(rows.camera[i]),
            int(rows.hand[i]),
            int(rows.joint[i]),
            float(rows.error[i]),
            float(rows.score[i]),
            int(rows.override[i]),
        )

    def filters(self) -> dict[str, Any]:
        """The current filters: ``hand``, ``finger``, ``camera`` (indices or ``None`` for all),
        ``min_error_px`` (float) and ``overridden_only`` (bool)."""
        return dict(self._filters)

    def set_filters(self, **filters: Any) -> None:
        """Change some filters (keywords as in :meth:`filters`). The minimum error keeps rows
        with an error at or above it; above 0 it also drops rows without an error."""
        unknown = set(filters) - set(self._filters)
        if unknown:
            raise TypeError(f"unknown filters: {sorted(unknown)}")
        if all(self._filters[name] == value for name, value in filters.items()):
            return
        self._filters.update(filters)
        self._reorder()

    # Qt's model interface ---------------------------------------------------------------------

    def rowCount(self, parent: QModelIndex | QPersistentModelIndex = QModelIndex()) -> int:  # noqa: B008
        return 0 if parent.isValid() else len(self._order)

    def columnCount(self, parent: QModelIndex | QPersistentModelIndex = QModelIndex()) -> int:  # noqa: B008
        return 0 if parent.isValid() else len(COLUMNS)

    def headerData(self, section: int, orientation: Qt.Orientation, role: int = 0) -> Any:
        if orientation == Qt.Orientation.Horizontal and role == Qt.ItemDataRole.DisplayRole:
            return COLUMNS[section]
        return None

    def data(self, index: QModelIndex | QPersistentModelIndex, role: int = 0) -> Any:
        if not index.isValid():
            return None
        if role == Qt.ItemDataRole.DisplayRole:
            return self._text(self._order[index.row()], index.column())
        if role == SORT_ROLE:
            return self._raw(self._order[index.row()], index.column())
        if role == Qt.ItemDataRole.TextAlignmentRole:
            column = index.column()
            if column in (FRAME_COLUMN, TIME_COLUMN, ERROR_COLUMN, SCORE_COLUMN):
                return Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter
            return Qt.AlignmentFlag.AlignLeft | Qt.AlignmentFlag.AlignVCenter
        return None

    def _raw(self, i: int, column: int) -> int | float:
        value = _column(self._rows, column)[i]
        if column == TIME_COLUMN:
            return float(value) / self._fps
        return float(value) if column in (ERROR_COLUMN, SCORE_COLUMN) else int(value)

    def _text(self, i: int, column: int) -> str:
        rows = self._rows
        if column == FRAME_COLUMN:
            return str(rows.frame[i])
        if column == TIME_COLUMN:
            return f"{rows.frame[i] / self._fps:.3f}"
        if column == CAMERA_COLUMN:
            return self._cameras[rows.camera[i]]
        if column == HAND_COLUMN:
            return HAND_NAMES[rows.hand[i]]
        if column == FINGER_COLUMN:
            return FINGER_NAMES[rows.finger[i]]
        if column == JOINT_COLUMN:
            return JOINT_NAMES[rows.joint[i]]
        if column == ERROR_COLUMN:
            return "—" if np.isnan(rows.error[i]) else f"{rows.error[i]:.1f}"
        if column == SCORE_COLUMN:
            return f"{rows.score[i]:.2f}"
        return OVERRIDE_NAMES[rows.override[i]]

    def sort(self, column: int, order: Qt.SortOrder = Qt.SortOrder.AscendingOrder) -> None:
        """Reorder the rows by ``column`` (``-1``: canonical order), keeping persistent indexes."""
        self._sort = (int(column), Qt.SortOrder(order))
        self._reorder()

    def sort_order(self) -> tuple[int, Qt.SortOrder]:
        """The ``(column, order)`` of the last :meth:`sort` (column ``-1``: unsorted)."""
        return self._sort

    def _chosen_order(self) -> NDArray[np.intp]:
        """The canonical indices of the rows the filters let through, in the sort order."""
        order = _sorted_order(self._rows, *self._sort)
        return order[_filter_mask(self._rows, self._filters)[order]]

    def _reorder(self) -> None:
        """Apply a new sort or filter as one layout change: persistent indexes (the selection)
        follow their detection, or become invalid where it is filtered out."""
        self.layoutAboutToBeChanged.emit()
        persistent = self.persistentIndexList()
        canonical = [int(self._order[index.row()]) for index in persistent]
        self._order = self._chosen_order()
        row_of = np.full(len(self._rows), -1, dtype=np.intp)
        row_of[self._order] = np.arange(len(self._order))
        moved = [
            self.index(int(row_of[i]), index.column()) if row_of[i] >= 0 else QModelIndex()
            for i, index in zip(canonical, persistent, strict=True)
        ]
        self.changePersistentIndexList(persistent, moved)
        self.layoutChanged.emit()


def _filter_mask(rows: DetectionRows, filters: dict[str, Any]) -> NDArray[np.bool_]:
    mask = np.ones(len(rows), dtype=bool)
    for name, values in (("hand", rows.hand), ("finger", rows.finger), ("camera", rows.camera)):
        if filters[name] is not None:
            mask &= values == filters[name]
    if filters["min_error_px"] > 0:
        with np.errstate(invalid="ignore"):
            mask &= rows.error >= filters["min_error_px"]
    if filters["overridden_only"]:
        mask &= rows.override != Override.NONE
    return mask


# ----------------------------------------------------------------------------------------------
# Heat-map counts


def time_bin_starts(frame_count: int, bin_s: float, fps: float) -> NDArray[np.intp]:
    """First frame of each time bin ``[k bin_s, (k + 1) bin_s)`` of a ``frame_count`` timeline.

    Bins hold whole frames, so at a fractional rate (59.94 fps) their frame counts differ by one;
    a bin is at least one frame long.
    """
    frames_per_bin = max(1.0, bin_s * fps)
    bins = max(1, math.ceil(frame_count / frames_per_bin - 1e-9))
    starts = np.ceil(np.arange(bins) * frames_per_bin - 1e-9).astype(np.intp)
    # A last bin shorter than a frame would start at the end of the timeline: none there.
    return starts[(starts < frame_count) | (np.arange(bins) == 0)]


# ----------------------------------------------------------------------------------------------
# The widget


class RansacInspector(QWidget):
    """Rejected detections of a triangulation: a summary, a heat map over time and a table.

    Call :meth:`set_data` with the triangulation's arrays; calling it again (after a new
    triangulation) keeps the filters and the sort order.

    Parameters
    ----------
    parent
        The parent widget.

    Attributes
    ----------
    summary_label
        The summary line.
    heatmap
        The :class:`~widgets.plots.HeatMap` of rejections per row and time bin.
    bin_seconds_box, rows_box
        The heat map's bin width (s) and rows ("Fingers" or "Joints").
    table, model
        The table view and its :class:`RejectionTableModel`.
    hand_filter, finger_filter, camera_filter, min_error_box, overridden_only_box
        The table's filters.
    shown_label
        How many rows the filters let through.
    """

    #: ``(common frame, camera name, hand 0 left / 1 right, joint 0-20 or -1 for several)``.
    goTo = Signal(int, str, int, int)

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._cameras: tuple[str, ...] = ()
        self._fps = 1.0
        self._bin_starts = np.zeros(1, dtype=np.intp)
        self._rates: dict[str, float] = {}
        self.summary_label = QLabel()
        self.summary_label.setWordWrap(True)
        self.summary_label.setTextFormat(Qt.TextFormat.RichText)
        self.heatmap = HeatMap(
            "Rejections over time", x_label="time (s)", colormap="heat",
            value_format="{:g} rejected", colorbar_label="rejections per bin",
        )  # fmt: skip
        self.bin_seconds_box = QDoubleSpinBox()
        self.rows_box = QComboBox()
        self.model = RejectionTableModel(self)
        self.table = QTableView()
        self.hand_filter = QComboBox()
        self.finger_filter = QComboBox()
        self.camera_filter = QComboBox()
        self.min_error_box = QDoubleSpinBox()
        self.overridden_only_box = QCheckBox("Overridden only")
        self.shown_label = QLabel()
        self._set_up_heatmap_controls()
        self._set_up_table()
        self._set_up_filters()
        self._build_layout()
        self.clear()

    # Set-up -----------------------------------------------------------------------------------

    def _set_up_heatmap_controls(self) -> None:
        self.bin_seconds_box.setRange(0.1, 600.0)
        self.bin_seconds_box.setDecimals(1)
        self.bin_seconds_box.setSingleStep(0.5)
        self.bin_seconds_box.setValue(1.0)
        self.bin_seconds_box.setSuffix(" s")
        self.bin_seconds_box.setToolTip("Width of the heat map's time bins")
        self.bin_seconds_box.valueChanged.connect(self._update_heatmap)
        self.rows_box.addItem("Fingers", False)
        self.rows_box.addItem("Joints", True)
        self.rows_box.setToolTip("One heat-map row per finger or per joint of each hand")
        self.rows_box.currentIndexChanged.connect(self._on_rows_changed)
        self.heatmap.setMinimumHeight(180)
        self.heatmap.cellClicked.connect(self._on_cell_clicked)

    def _set_up_table(self) -> None:
        table = self.table
        table.setModel(self.model)
        table.setSelectionBehavior(QAbstractItemView.SelectionBehavior.SelectRows)
        table.setSelectionMode(QAbstractItemView.SelectionMode.SingleSelection)
        table.setEditTriggers(QAbstractItemView.EditTrigger.NoEditTriggers)
        table.setAlternatingRowColors(True)
        table.setWordWrap(False)
        table.verticalHeader().setVisible(False)
        metrics = QFontMetrics(table.font())
        table.verticalHeader().setSectionResizeMode(QHeaderView.ResizeMode.Fixed)
        table.verticalHeader().setDefaultSectionSize(metrics.height() + 6)
        header = table.horizontalHeader()
        header.setHighlightSections(False)
        samples = ("000000", "0000.000", "camera00", "Hand", "middle", "middle_dip", "0000.0")
        for column, sample in enumerate((*samples, "0.00", "forced out")):
            width = max(
                metrics.horizontalAdvance(sample), metrics.horizontalAdvance(COLUMNS[column])
            )
            header.resizeSection(column, width + 28)
        header.setStretchLastSection(True)
        header.setSortIndicator(ERROR_COLUMN, Qt.SortOrder.DescendingOrder)
        table.setSortingEnabled(True)
        table.activated.connect(self._on_activated)

    def _set_up_filters(self) -> None:
        self.hand_filter.addItem("Both hands", None)
        for hand, name in enumerate(("Left hand", "Right hand")):
            self.hand_filter.addItem(name, hand)
        self.finger_filter.addItem("All fingers", None)
        for finger, name in enumerate(FINGER_NAMES):
            self.finger_filter.addItem(name.capitalize(), finger)
        self.camera_filter.addItem("All cameras", None)
        self.min_error_box.setRange(0.0, 100_000.0)
        self.min_error_box.setDecimals(1)
        self.min_error_box.setSuffix(" px")
        self.min_error_box.setSpecialValueText("any error")
        self.min_error_box.setToolTip("Show rejections with at least this reprojection error")
        for combo in (self.hand_filter, self.finger_filter, self.camera_filter):
            combo.currentIndexChanged.connect(self._apply_filters)
        self.min_error_box.valueChanged.connect(self._apply_filters)
        self.overridden_only_box.toggled.connect(self._apply_filters)

    def _build_layout(self) -> None:
        heat_controls = QHBoxLayout()
        heat_controls.addWidget(QLabel("Bins"))
        heat_controls.addWidget(self.bin_seconds_box)
        heat_controls.addWidget(QLabel("Rows"))
        heat_controls.addWidget(self.rows_box)
        heat_controls.addStretch(1)
        heat_controls.addWidget(_hint("Click a cell to go to its worst frame"))
        heat_panel = QWidget()
        heat_layout = QVBoxLayout(heat_panel)
        heat_layout.setContentsMargins(0, 0, 0, 0)
        heat_layout.addLayout(heat_controls)
        heat_layout.addWidget(self.heatmap, stretch=1)
        filters = QHBoxLayout()
        for widget in (self.hand_filter, self.finger_filter, self.camera_filter):
            filters.addWidget(widget)
        filters.addWidget(QLabel("Min error"))
        filters.addWidget(self.min_error_box)
        filters.addWidget(self.overridden_only_box)
        filters.addStretch(1)
        filters.addWidget(self.shown_label)
        table_panel = QWidget()
        table_layout = QVBoxLayout(table_panel)
        table_layout.setContentsMargins(0, 0, 0, 0)
        table_layout.addLayout(filters)
        table_layout.addWidget(self.table, stretch=1)
        splitter = QSplitter(Qt.Orientation.Vertical)
        splitter.addWidget(heat_panel)
        splitter.addWidget(table_panel)
        splitter.setStretchFactor(0, 2)
        splitter.setStretchFactor(1, 3)
        splitter.setChildrenCollapsible(False)
        layout = QVBoxLayout(self)
        layout.addWidget(self.summary_label)
        layout.addWidget(splitter, stretch=1)

    # Data -------------------------------------------------------------------------------------

    def clear(self) -> None:
        """Show nothing (no triangulation yet)."""
        self.set_rows(self._cameras, DetectionRows.empty(len(self._cameras)), self._fps)

    def set_data(
        self,
        cameras: Sequence[str],
        detected: ArrayLike,
        inliers: ArrayLike,
        reproj_error: ArrayLike,
        score: ArrayLike,
        *,
        force_in: ArrayLike | None = None,
        force_out: ArrayLike | None = None,
        fps: float = 59.94,
    ) -> None:
        """Show a triangulation's detections on the common timeline.

        Parameters
        ----------
        cameras
            ``C`` camera names, in the order of the arrays' first axis.
        detected
            ``(C, F, 2, 21)`` bool: a detection exists.
        inliers
            ``(C, F, 2, 21)`` bool: the detection was used by the triangulation.
        reproj_error
            ``(C, F, 2, 21)`` reprojection error in pixels; NaN where there is none.
        score
            ``(C, F, 2, 21)`` detector confidence.
        force_in, force_out
            ``(C, F, 2, 21)`` bool: the user's overrides (none by default). A detection forced
            out is counted apart, not as a rejection; both kinds are listed in the table.
        fps
            Frames per second of the common timeline (for times).

        Raises
        ------
        ValueError
            When the shapes disagree or ``fps`` is not positive.
        """
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        detected = np.asarray(detected, dtype=bool)
        shape = detected.shape
        if detected.ndim != 4 or shape[0] != len(cameras) or shape[2:] != (2, 21):
            raise ValueError(f"detected must be ({len(cameras)}, F, 2, 21), got {shape}")
        none = np.zeros(shape, dtype=bool)
        arrays = {
            "inliers": (inliers, bool),
            "reproj_error": (reproj_error, None),  # converted once indexed (most are not)
            "score": (score, None),
            "force_in": (none if force_in is None else force_in, bool),
            "force_out": (none if force_out is None else force_out, bool),
        }
        checked = {}
        for name, (array, dtype) in arrays.items():
            checked[name] = np.asarray(array, dtype=dtype)
            if checked[name].shape != shape:
                raise ValueError(f"{name} must have the shape of detected {shape}")
        rows = list_detections(
            detected,
            checked["inliers"],
            checked["reproj_error"],
            checked["score"],
            checked["force_in"],
            checked["force_out"],
        )
        self.set_rows(cameras, rows, fps)

    def set_rows(self, cameras: Sequence[str], rows: DetectionRows, fps: float = 59.94) -> None:
        """Show detections already listed (:func:`~pipeline.reconstruction.inspection.
        list_detections`, for instance where the session was read): draws, counts nothing
        over the full masks. Keeps the filters and the sort order."""
        if not fps > 0:
            raise ValueError(f"fps must be positive, got {fps}")
        if rows.camera_count != len(cameras):
            raise ValueError(f"rows of {rows.camera_count} cameras for {len(cameras)} names")
        self._cameras, self._fps = tuple(cameras), float(fps)
        self._keep_camera_filter(self._cameras)
        self.model.set_rows(rows, self._cameras, self._fps)
        shares = rows.shares()
        self._rates = {name: float(share) for name, share in zip(cameras, shares, strict=True)}
        self.summary_label.setText(_summary(self._cameras, rows))
        self._update_heatmap()
        self._update_shown()

    def _keep_camera_filter(self, cameras: tuple[str, ...]) -> None:
        """Refill the camera filter, keeping the chosen camera when it still exists."""
        chosen = self.camera_filter.currentText() if self.camera_filter.currentIndex() > 0 else None
        self.camera_filter.blockSignals(True)
        self.camera_filter.clear()
        self.camera_filter.addItem("All cameras", None)
        for index, name in enumerate(cameras):
            self.camera_filter.addItem(name, index)
        self.camera_filter.setCurrentIndex(cameras.index(chosen) + 1 if chosen in cameras else 0)
        self.camera_filter.blockSignals(False)
        self.model.set_filters(camera=self.camera_filter.currentData())

    # Figures ----------------------------------------------------------------------------------

    @property
    def cameras(self) -> tuple[str, ...]:
        return self._cameras

    def rejected_count(self) -> int:
        """RANSAC rejections (detected, not inliers, not forced out)."""
        return int(np.count_nonzero(self.model.rows.rejected))

    def rejection_rates(self) -> dict[str, float]:
        """Camera name -> the share of its detections that were rejected (NaN: no detections)."""
        return dict(self._rates)

    def bin_seconds(self) -> float:
        return float(self.bin_seconds_box.value())

    def set_bin_seconds(self, seconds: float) -> None:
        """Set the heat map's time-bin width."""
        self.bin_seconds_box.setValue(seconds)

    def set_rows_by_joint(self, by_joint: bool) -> None:
        """One heat-map row per joint (``True``) or per finger of each hand and camera."""
        self.rows_box.setCurrentIndex(1 if by_joint else 0)

    def _by_joint(self) -> bool:
        return bool(self.rows_box.currentData())

    # Heat map ---------------------------------------------------------------------------------

    def _on_rows_changed(self) -> None:
        self._update_heatmap()

    def _update_heatmap(self) -> None:
        rows = self.model.rows
        frames = rows.frame_count
        if rows.camera_count == 0 or frames == 0:
            self.heatmap.set_data(np.zeros((0, 0)))
            return
        self._bin_starts = time_bin_starts(frames, self.bin_seconds(), self._fps)
        counts = rejections_per_bin(rows, self._bin_starts, self._by_joint())
        groups = counts.shape[2]
        names = JOINT_NAMES if self._by_joint() else FINGER_NAMES
        row_labels = [
            f"{HAND_NAMES[h]} {names[g]}"
            for _ in self._cameras
            for h in range(2)
            for g in range(groups)
        ]
        bin_s = max(self.bin_seconds(), 1.0 / self._fps)  # as time_bin_starts has it
        starts = bin_s * np.arange(len(self._bin_starts))
        ends = np.minimum(starts + bin_s, frames / self._fps)
        self.heatmap.set_data(
            counts.reshape(-1, counts.shape[3]),
            row_labels,
            [f"{t:g}" for t in np.round(starts, 2)],
            value_range=(0.0, max(1.0, float(counts.max()))),
            row_groups=[(name, c * 2 * groups) for c, name in enumerate(self._cameras)],
            column_names=[f"{a:.1f}–{b:.1f} s" for a, b in zip(starts, ends, strict=True)],
        )

    def _on_cell_clicked(self, row: int, column: int) -> None:
        """Go to the cell's frame with the most rejections (its first frame when it has none)."""
        rows, by_joint = self.model.rows, self._by_joint()
        groups = len(JOINT_NAMES) if by_joint else len(FINGER_NAMES)
        camera, hand, group = np.unravel_index(row, (len(self._cameras), 2, groups))
        edges = [*self._bin_starts, rows.frame_count]
        frames = range(int(edges[column]), int(edges[column + 1]))
        counts = rejections_per_frame(rows, int(camera), int(hand), int(group), by_joint, frames)
        if counts.size == 0:
            return
        frame = frames.start + int(np.argmax(counts))
        joint = int(group) if self._by_joint() else (0 if group == 0 else -1)
        self.goTo.emit(frame, self._cameras[camera], int(hand), joint)

    # Table ------------------------------------------------------------------------------------

    def _apply_filters(self) -> None:
        self.model.set_filters(
            hand=self.hand_filter.currentData(),
            finger=self.finger_filter.currentData(),
            camera=self.camera_filter.currentData(),
            min_error_px=float(self.min_error_box.value()),
            overridden_only=self.overridden_only_box.isChecked(),
        )
        self._update_shown()

    def _update_shown(self) -> None:
        total, shown = len(self.model.rows), self.model.rowCount()
        self.shown_label.setText(
            f"{shown:,} of {total:,} shown" if shown != total else f"{total:,} rows"
        )

    def _on_activated(self, index: QModelIndex) -> None:
        if not index.isValid():
            return
        detection = self.model.detection(index.row())
        self.goTo.emit(
            detection.frame, self._cameras[detection.camera], detection.hand, detection.joint
        )


def _summary(cameras: Sequence[str], rows: DetectionRows) -> str:
    """The summary line (rich text)."""
    total = int(rows.detected.sum())
    if total == 0:
        return "No detections to inspect: run the triangulation."
    count = int(np.count_nonzero(rows.rejected))
    parts = [f"<b>{count:,}</b> of {total:,} detections rejected ({count / total:.1%})"]
    per_camera = ", ".join(
        f"{name} {'n/a' if np.isnan(share) else f'{share:.1%}'}"
        for name, share in zip(cameras, rows.shares(), strict=True)
    )
    parts.append(f"per camera: {per_camera}")
    overridden = [
        (rows.count(Override.FORCED_OUT), "forced out"),
        (rows.count(Override.FORCED_IN), "forced in"),
    ]
    parts += [f"{n:,} {what}" for n, what in overridden if n]
    return " · ".join(parts)


def _hint(text: str) -> QLabel:
    label = QLabel(text)
    label.setEnabled(False)  # drawn in the palette's disabled (muted) text colour
    return label
