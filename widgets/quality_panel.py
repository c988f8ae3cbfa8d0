"""The quality panel: a session's quality figures (``evaluate --json``) as a summary and plots.

:class:`QualityPanel` shows

- a one-line summary of the headline figures;
- key-press precision, recall and F1 before and after IK as grouped bars (with the F1 of the
  true motion on synthetic sessions);
- the joint position error (MPJPE) of each stage, where there is ground truth;
- the outlier and sync figures as text;
- a histogram of reprojection errors with the RANSAC threshold, and the share of detections
  rejected per camera (given separately: they come from the triangulation, not the report).

Every figure may be missing or ``null`` (shown as "n/a").
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from PySide6.QtCore import Qt
from PySide6.QtWidgets import (
    QCheckBox,
    QFormLayout,
    QGridLayout,
    QGroupBox,
    QHBoxLayout,
    QLabel,
    QVBoxLayout,
    QWidget,
)

from widgets.plots import BIN_SAMPLE, BarChart, Histogram, nice_ticks

__all__ = ["MPJPE_STAGES", "QualityPanel", "report_summary"]

#: The stages of ``mpjpe_mm`` in pipeline order, with the names the chart gives them.
MPJPE_STAGES: dict[str, str] = {
    "triangulated": "triangulated",
    "filtered": "filtered",
    "fitted": "fitted",
    "ik": "after IK",
}
_KEY_PRESS = ("precision", "recall", "f1")
#: Reprojection errors counted at most (a regular sample of more, each standing for several).
HISTOGRAM_SAMPLE = 500_000
_NA = "n/a"


def _figure(report: Mapping[str, Any] | None, *keys: str) -> float:
    """The number at ``report[keys[0]][keys[1]]...``; NaN when missing, null or not a number."""
    value: Any = report
    for key in keys:
        if not isinstance(value, Mapping):
            return math.nan
        value = value.get(key)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return math.nan
    return float(value)


#: The registration box's rows: name -> title.
_REGISTRATION_ROWS = (
    ("units", "Calibration units"),
    ("pose", "Keyboard pose"),
    ("on_keys", "Onsets on their keys"),
    ("median", "Residual (median)"),
    ("p90", "Residual (90th pct.)"),
)


def _add_figure_rows(form: QFormLayout, rows, labels: dict[str, QLabel]) -> None:
    """One selectable, right-aligned "n/a" label per ``(name, title)`` row, kept in ``labels``."""
    for name, title in rows:
        label = QLabel(_NA)
        label.setAlignment(Qt.AlignmentFlag.AlignRight | Qt.AlignmentFlag.AlignVCenter)
        label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        labels[name] = label
        form.addRow(title, label)


def _number(value: Any) -> float:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    return float(value) if ok else math.nan


def _text(value: float, pattern: str) -> str:
    return _NA if not math.isfinite(value) else pattern.format(value)


def report_summary(report: Mapping[str, Any] | None) -> str:
    """A one-line summary of an ``evaluate --json`` report (figures it lacks say "n/a")."""
    if not report:
        return "No quality figures yet: process the session to compute them."
    frames = _figure(report, "frames")
    before, after = _figure(report, "f1_before_ik"), _figure(report, "f1_after_ik")
    parts = [
        f"{_text(frames, '{:,.0f}')} frames",
        f"key-press F1 {_text(before, '{:.3f}')} → {_text(after, '{:.3f}')} after IK",
    ]
    truth = _figure(report, "f1_ground_truth")
    if math.isfinite(truth):
        parts[-1] += f" (true motion {truth:.3f})"
    mpjpe = _last_mpjpe(report)
    if mpjpe is not None:
        parts.append(f"MPJPE {mpjpe[1]:.2f} mm ({MPJPE_STAGES[mpjpe[0]]})")
    recall, planted = _figure(report, "outliers", "recall"), _figure(report, "outliers", "planted")
    if math.isfinite(recall) or math.isfinite(planted):
        parts.append(
            f"{_text(recall, '{:.1%}')} of {_text(planted, '{:,.0f}')} planted outliers rejected"
        )
    return " · ".join(parts)


def _last_mpjpe(report: Mapping[str, Any]) -> tuple[str, float] | None:
    """The last stage with a finite MPJPE and its value (mm), or ``None``."""
    known = [(s, _figure(report, "mpjpe_mm", s)) for s in MPJPE_STAGES]
    known = [(stage, value) for stage, value in known if math.isfinite(value)]
    return known[-1] if known else None


class QualityPanel(QWidget):
    """Quality figures of a session: a summary line, charts and the outlier and sync figures.

    Parameters
    ----------
    parent
        The parent widget.

    Attributes
    ----------
    summary_label
        The one-line summary.
    key_press_chart, mpjpe_chart, rejection_chart
        :class:`~widgets.plots.BarChart` of the key-press figures, the MPJPE per stage and the
        rejection share per camera.
    reprojection_histogram
        :class:`~widgets.plots.Histogram` of the reprojection errors.
    log_counts_box
        Whether the histogram counts are on a log scale.
    figure_labels
        Name -> the QLabel showing an outlier or sync figure (``planted``, ``rejected``,
        ``recall``, ``inliers_kept``, ``camera_frames_max``, ``midi_ms``).
    registration_labels
        Name -> the QLabel showing a piano registration figure (``units``, ``pose``,
        ``on_keys``, ``median``, ``p90``).
    """

    def __init__(self, parent: QWidget | None = None) -> None:
        super().__init__(parent)
        self._report: dict[str, Any] | None = None
        self.summary_label = QLabel()
        self.summary_label.setWordWrap(True)
        self.summary_label.setTextInteractionFlags(Qt.TextInteractionFlag.TextSelectableByMouse)
        font = self.summary_label.font()
        font.setBold(True)
        self.summary_label.setFont(font)
        self.key_press_chart = BarChart(
            "Key presses vs MIDI", y_label="fraction", value_range=(0.0, 1.0), value_format="{:.3f}"
        )
        self.mpjpe_chart = BarChart("Joint error (MPJPE)", y_label="mm", value_format="{:.2f}")
        self.mpjpe_chart.set_empty_message("Needs ground truth (synthetic sessions)")
        self.reprojection_histogram = Histogram(
            "Reprojection error", x_label="error (px)", log_counts=True
        )
        self.reprojection_histogram.set_empty_message("No reprojection errors")
        self.log_counts_box = QCheckBox("Log counts")
        self.log_counts_box.setChecked(True)
        self.log_counts_box.toggled.connect(self.reprojection_histogram.set_log_counts)
        self.rejection_chart = BarChart(
            "Rejected detections per camera", y_label="share", value_format="{:.1%}"
        )
        self.rejection_chart.set_empty_message("No triangulation yet")
        self.figure_labels: dict[str, QLabel] = {}
        self.registration_labels: dict[str, QLabel] = {}
        self._build_layout()
        self.set_report(None)

    def _build_layout(self) -> None:
        charts = QGridLayout()
        charts.addWidget(self.key_press_chart, 0, 0)
        charts.addWidget(self.mpjpe_chart, 0, 1)
        charts.addWidget(self.reprojection_histogram, 1, 0, 1, 2)
        charts.addWidget(self.log_counts_box, 2, 0, 1, 2, Qt.AlignmentFlag.AlignRight)
        charts.setRowStretch(0, 1)
        charts.setRowStretch(1, 1)
        side = QVBoxLayout()
        side.addWidget(self._figures_box())
        side.addWidget(self._registration_box())
        side.addWidget(self.rejection_chart, stretch=1)
        columns = QHBoxLayout()
        columns.addLayout(charts, stretch=3)
        columns.addLayout(side, stretch=1)
        layout = QVBoxLayout(self)
        layout.addWidget(self.summary_label)
        layout.addLayout(columns, stretch=1)

    def _figures_box(self) -> QGroupBox:
        box = QGroupBox("Outliers and sync")
        form = QFormLayout(box)
        rows = (
            ("planted", "Planted outliers"),
            ("rejected", "Of them rejected"),
            ("recall", "Outlier recall"),
            ("inliers_kept", "Inliers kept"),
            ("camera_frames_max", "Camera sync error (max)"),
            ("midi_ms", "MIDI sync error"),
        )
        _add_figure_rows(form, rows, self.figure_labels)
        return box

    def _registration_box(self) -> QGroupBox:
        box = QGroupBox("Piano registration")
        _add_figure_rows(QFormLayout(box), _REGISTRATION_ROWS, self.registration_labels)
        return box

    def set_registration(self, registration: Mapping[str, Any] | None) -> None:
        """Show the register stage's ``registration.json`` (``None``: not registered)."""
        found = registration or {}
        percentiles = found.get("residual_mm_percentiles") or {}
        onsets, inliers = found.get("onsets"), found.get("inliers")
        on_keys = f"{inliers} of {onsets}" if isinstance(onsets, int) else _NA
        texts = {
            "units": str(found.get("units", _NA)),
            "pose": _NA
            if not found
            else ("kept (piano frame)" if found.get("kept_identity") else "registered"),
            "on_keys": on_keys,
            "median": _text(_number(found.get("median_residual_mm")), "{:.1f} mm"),
            "p90": _text(_number(percentiles.get("p90")), "{:.1f} mm"),
        }
        for name, text in texts.items():
            self.registration_labels[name].setText(text)

    # Report -----------------------------------------------------------------------------------

    def report(self) -> dict[str, Any] | None:
        """The report last given to :meth:`set_report`."""
        return None if self._report is None else dict(self._report)

    def set_report(self, report: Mapping[str, Any] | None) -> None:
        """Show an ``evaluate --json`` report; ``None`` clears it.

        Missing, ``null`` or non-numeric figures are shown as "n/a".
        """
        self._report = None if report is None else dict(report)
        self.summary_label.setText(report_summary(self._report))
        self._show_key_presses()
        self._show_mpjpe()
        self._show_figures()

    def _show_key_presses(self) -> None:
        report = self._report
        if report is None:
            self.key_press_chart.set_data([], {})
            return
        series: dict[str, list[float | None]] = {
            "Before IK": [_figure(report, f"{name}_before_ik") for name in _KEY_PRESS],
            "After IK": [_figure(report, f"{name}_after_ik") for name in _KEY_PRESS],
        }
        truth = _figure(report, "f1_ground_truth")
        if math.isfinite(truth):
            series["True motion"] = [None, None, truth]
        self.key_press_chart.set_data(["Precision", "Recall", "F1"], series)

    def _show_mpjpe(self) -> None:
        stages = self._report.get("mpjpe_mm") if self._report else None
        if not isinstance(stages, Mapping):
            self.mpjpe_chart.set_data([], {})
            return
        present = [stage for stage in MPJPE_STAGES if stage in stages]
        values = [_figure(stages, stage) for stage in present]
        if not any(math.isfinite(v) for v in values):
            self.mpjpe_chart.set_data([], {})
            return
        self.mpjpe_chart.set_data([MPJPE_STAGES[s] for s in present], {"MPJPE": values})

    def _show_figures(self) -> None:
        report = self._report
        texts = {
            "planted": _text(_figure(report, "outliers", "planted"), "{:,.0f}"),
            "rejected": _text(_figure(report, "outliers", "rejected"), "{:,.0f}"),
            "recall": _text(_figure(report, "outliers", "recall"), "{:.1%}"),
            "inliers_kept": _text(_figure(report, "outliers", "inliers_kept"), "{:.1%}"),
            "camera_frames_max": _text(
                _figure(report, "sync_error", "camera_frames_max"), "{:.3f} frames"
            ),
            "midi_ms": _text(_figure(report, "sync_error", "midi_ms"), "{:.2f} ms"),
        }
        for name, text in texts.items():
            self.figure_labels[name].setText(text)

    # Triangulation figures --------------------------------------------------------------------

    def set_reprojection_errors(self, errors: ArrayLike, threshold_px: float | None) -> None:
        """Show a histogram of reprojection errors.

        Parameters
        ----------
        errors
            ``(n,)`` pixels (any shape is flattened; NaN is left out).
        threshold_px
            The RANSAC inlier threshold, drawn as a marker; ``None`` for none.
        """
        errors = np.asarray(errors).ravel()
        # A long session holds millions: a regular sample of them draws the same histogram.
        stride = max(1, errors.size // HISTOGRAM_SAMPLE)
        finite = errors[::stride].astype(np.float64)
        finite = finite[np.isfinite(finite)]
        threshold = None if threshold_px is None else float(threshold_px)
        markers = [] if threshold is None or not math.isfinite(threshold) else [threshold]
        self.reprojection_histogram.set_markers([(t, f"threshold {t:.3g} px") for t in markers])
        if finite.size == 0:
            self.reprojection_histogram.set_data(finite)
            return
        # Gross outliers reach hundreds of pixels and can be several percent of the detections:
        # cover the bulk and well past the threshold, and let the histogram note the rest.
        bulk = float(np.quantile(finite[:: max(1, finite.size // BIN_SAMPLE)], 0.95))
        high = max(1.5 * bulk, *(4.0 * t for t in markers))
        low = min(0.0, float(finite.min()))
        high = float(nice_ticks(low, max(high, low + 1.0), 6)[-1])
        self.reprojection_histogram.set_data(finite, value_range=(low, high), weight=stride)

    def set_rejection_rates(self, rates: Mapping[str, float | None]) -> None:
        """Show camera name -> share of its detections rejected (``None``/NaN: "n/a")."""
        values = [math.nan if v is None else float(v) for v in rates.values()]
        self.rejection_chart.set_data(list(rates), {"Rejected": values} if rates else {})
