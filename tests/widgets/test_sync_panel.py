"""The sync panel: one signal per user edit, none for program updates, and the alignment check."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("pytestqt")

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QApplication

from pipeline.core.midi import Notes
from pipeline.data.session import SyncOffsets
from pipeline.reconstruction.sync import CameraSync, Method, MidiSync, OffsetEstimate, SyncResult
from widgets.sync_panel import (
    SyncPanel,
    SyncStatus,
    camera_to_common_s,
    nearest_pairs,
    sync_status,
)

FPS = 60.0
CAMERAS = ("cam0", "cam1", "cam2")


@pytest.fixture
def panel(qtbot):
    widget = SyncPanel(CAMERAS, FPS)
    qtbot.addWidget(widget)
    widget.set_offsets(SyncOffsets({"cam0": 0.0, "cam1": 3.456, "cam2": -2.0}, 0.25))
    return widget


@pytest.fixture
def edits(panel):
    seen = []
    panel.cameraOffsetEdited.connect(lambda camera, frames: seen.append((camera, frames)))
    panel.midiOffsetEdited.connect(lambda seconds: seen.append(("midi", seconds)))
    return seen


def type_into(qtbot, spin, text: str) -> None:
    spin.lineEdit().selectAll()
    qtbot.keyClicks(spin.lineEdit(), text)


def test_builds_from_a_bare_model(qtbot):
    widget = SyncPanel()
    qtbot.addWidget(widget)
    assert widget.rows == {}
    assert not widget.grab().isNull()
    widget.set_cameras(["a", "b"], 30.0)
    assert list(widget.rows) == ["a", "b"]


def test_set_offsets_shows_values_and_emits_nothing(qtbot, panel, edits):
    panel.set_offsets(SyncOffsets({"cam0": 0.0, "cam1": -8.4306, "cam2": 1.0}, 0.4569))
    assert edits == []
    assert panel.rows["cam1"].spin.value() == pytest.approx(-8.43)
    assert panel.midi_spin.value() == pytest.approx(456.9)
    offsets = panel.offsets()
    assert offsets.camera_offsets == {"cam0": 0.0, "cam1": -8.4306, "cam2": 1.0}
    assert offsets.midi_offset_s == 0.4569  # full precision, not the field's rounding


def test_the_reference_camera_is_fixed_at_zero(panel):
    panel.set_offsets(SyncOffsets({"cam0": 5.0, "cam1": 1.0, "cam2": 2.0}))
    row = panel.rows["cam0"]
    assert row.spin.value() == 0.0 and panel.camera_offset("cam0") == 0.0
    assert not row.spin.isEnabled() and not row.plus.isEnabled() and not row.minus.isEnabled()


def test_typing_an_offset_emits_once_on_enter(qtbot, panel, edits):
    spin = panel.rows["cam1"].spin
    type_into(qtbot, spin, "12.5")
    assert edits == []  # nothing while typing
    qtbot.keyClick(spin.lineEdit(), Qt.Key.Key_Return)
    spin.interpretText()  # committing again (leaving the field) changes nothing
    assert edits == [("cam1", 12.5)]
    assert panel.camera_offset("cam1") == 12.5


def test_typing_the_midi_offset_in_ms_emits_seconds(qtbot, panel, edits):
    type_into(qtbot, panel.midi_spin, "120")
    qtbot.keyClick(panel.midi_spin.lineEdit(), Qt.Key.Key_Enter)
    assert edits == [("midi", pytest.approx(0.12))]


def test_nudges_move_by_one_frame_and_ten_ms_at_full_precision(qtbot, panel, edits):
    qtbot.mouseClick(panel.rows["cam1"].plus, Qt.MouseButton.LeftButton)
    qtbot.mouseClick(panel.rows["cam2"].minus, Qt.MouseButton.LeftButton)
    qtbot.mouseClick(panel.midi_row.plus, Qt.MouseButton.LeftButton)
    qtbot.mouseClick(panel.midi_row.minus, Qt.MouseButton.LeftButton)
    qtbot.mouseClick(panel.midi_row.minus, Qt.MouseButton.LeftButton)
    assert edits == [
        ("cam1", pytest.approx(4.456)),
        ("cam2", pytest.approx(-3.0)),
        ("midi", pytest.approx(0.26)),
        ("midi", pytest.approx(0.25)),
        ("midi", pytest.approx(0.24)),
    ]
    assert panel.rows["cam1"].spin.value() == pytest.approx(4.46)


def test_arrow_and_page_keys_step_the_fields(qtbot, panel, edits):
    spin = panel.rows["cam2"].spin
    qtbot.keyClick(spin, Qt.Key.Key_Up)  # 0.1 frame
    qtbot.keyClick(spin, Qt.Key.Key_PageDown)  # one frame
    qtbot.keyClick(panel.midi_spin, Qt.Key.Key_PageUp)  # 10 ms
    assert edits == [
        ("cam2", pytest.approx(-1.9)),
        ("cam2", pytest.approx(-2.9)),
        ("midi", pytest.approx(0.26)),
    ]


def test_auto_sync_button_emits(qtbot, panel):
    with qtbot.waitSignal(panel.autoSyncRequested, timeout=1000):
        qtbot.mouseClick(panel.auto_sync_button, Qt.MouseButton.LeftButton)
    panel.set_auto_sync_enabled(False)
    assert not panel.auto_sync_button.isEnabled()


def test_tab_goes_through_the_fields_then_the_button(qtbot, panel):
    with qtbot.waitActive(panel):
        panel.show()
        panel.activateWindow()
    panel.rows["cam1"].spin.setFocus()
    order = []
    for _ in range(3):
        widget = QApplication.focusWidget()
        assert widget is not None
        qtbot.keyClick(widget, Qt.Key.Key_Tab)
        order.append(QApplication.focusWidget())
    assert order == [panel.rows["cam2"].spin, panel.midi_spin, panel.auto_sync_button]


def test_sync_status_is_shown_with_its_reason(panel):
    panel.set_sync_result(
        {"cam1": (0.91, "audio", ""), "cam2": (0.0, "kept", "no audio track")},
        (0.6, "audio", "40/42 notes matched"),
    )
    assert "0.91 · audio" in panel.rows["cam1"].status.text()
    assert "not synced" in panel.rows["cam2"].status.text()
    assert "no audio track" in panel.rows["cam2"].status.text()
    assert "40/42 notes matched" in panel.midi_row.status.text()
    assert panel.rows["cam0"].status.text() == ""


def test_sync_status_of_a_sync_result():
    result = SyncResult(
        FPS,
        "cam0",
        {
            "cam0": CameraSync(0.0, 1.0, "reference"),
            "cam1": CameraSync(
                4.0,
                0.0,
                "kept",
                "no estimate can be trusted",
                estimates=(
                    OffsetEstimate(Method.AUDIO, 7.5, 0.1, False, "confidence 0.10 < 0.3"),
                    OffsetEstimate(Method.MIDI, None, 0.0, False, "no audio onset matches"),
                ),
            ),
            "cam2": CameraSync(
                -3.0,
                0.9,
                "midi",
                "outvoted: keypoints says +1.00 frames",
                estimates=(
                    OffsetEstimate(Method.AUDIO, -3.02, 0.2, False, "unsure"),
                    OffsetEstimate(Method.MIDI, -3.0, 0.9, True, "30 of 32 notes"),
                    OffsetEstimate(Method.KEYPOINTS, 1.0, 0.5, True, "epipolar error 3 px"),
                ),
            ),
        },
        MidiSync(0.2, "audio", matched_notes=30, midi_notes=32, residual_ms=1.25, confidence=0.7),
    )
    cameras, midi = sync_status(result)
    assert cameras == {
        "cam0": SyncStatus(1.0, "reference", ""),
        "cam1": SyncStatus(
            0.0,
            "kept",
            "not synced: no estimate can be trusted; set the offset by hand — audio +7.50 ✗",
        ),
        "cam2": SyncStatus(
            0.9,
            "midi",
            "audio -3.02 ✗ · keypoints +1.00 ✓ — outvoted: keypoints says +1.00 frames",
        ),
    }
    # The MIDI row shows the share of its notes matched; the candidate confidence is a detail.
    detail = "30/32 notes matched, 1.2 ms RMS; the next-best offset matches 30% as many"
    assert midi == SyncStatus(30 / 32, "audio", detail)


def test_nearest_pairs_pair_each_onset_with_the_closest_reference():
    references = np.array([3.0, 1.0, 2.0])  # any order
    onsets = np.array([1.0 + 1 / 60, 2.5, 2.99, 0.5])
    pairs = nearest_pairs(onsets, references, max_distance_s=0.1)
    assert pairs.onset_index.tolist() == [0, 2]
    assert pairs.reference_index.tolist() == [1, 0]
    assert pairs.difference_s == pytest.approx([1 / 60, -0.01])
    assert len(nearest_pairs(onsets, [], 0.1).onset_index) == 0
    single = nearest_pairs([0.95, 1.2], [1.0], 0.1)
    assert single.onset_index.tolist() == [0] and single.difference_s == pytest.approx([-0.05])


def test_camera_time_maps_to_common_time():
    common = camera_to_common_s([2.0, 3.0], offset_frames=30.0, fps=FPS, acoustic_delay_s=0.003)
    assert common == pytest.approx([1.497, 2.497])


def aligned_panel(qtbot, error_frames: float) -> SyncPanel:
    """Cameras 1 and 2 hear the MIDI's notes; camera 1 is ``error_frames`` late."""
    tau = np.arange(0.5, 4.0, 0.25)
    midi_offset, offsets, delay = 0.3, {"cam0": 0.0, "cam1": 12.0, "cam2": -6.0}, 0.003
    common = tau + midi_offset
    onsets = {
        "cam1": common + offsets["cam1"] / FPS + delay + error_frames / FPS,
        "cam2": common + offsets["cam2"] / FPS + delay,
    }
    widget = SyncPanel(CAMERAS, FPS)
    qtbot.addWidget(widget)
    widget.set_offsets(SyncOffsets(offsets, midi_offset))
    widget.set_notes(Notes(tau, tau + 0.1, np.full(len(tau), 60)))
    widget.set_onsets(onsets, {"cam1": delay, "cam2": delay})
    widget.set_current_time(2.12)
    return widget


def test_alignment_shows_a_one_frame_error(qtbot):
    widget = aligned_panel(qtbot, error_frames=1.0)
    view = widget.alignment
    pairs = view.pairs("cam1")
    assert len(pairs.onset_index) == 12  # notes at 0.8 .. 3.55 s, within 2.12 s ± 1.5 s
    assert pairs.difference_s == pytest.approx(np.full(12, 1 / FPS))
    assert view.median_difference_s("cam1") == pytest.approx(1 / FPS)
    assert view.median_difference_s("cam2") == pytest.approx(0.0, abs=1e-9)
    assert np.isnan(view.median_difference_s("cam0"))  # no onsets given
    qtbot.mouseClick(widget.rows["cam1"].plus, Qt.MouseButton.LeftButton)  # one frame later
    assert view.median_difference_s("cam1") == pytest.approx(0.0, abs=1e-9)


def test_alignment_follows_the_midi_offset_and_the_window(qtbot):
    widget = aligned_panel(qtbot, error_frames=0.0)
    view = widget.alignment
    qtbot.mouseClick(widget.midi_row.plus, Qt.MouseButton.LeftButton)  # notes 10 ms later
    assert view.median_difference_s("cam1") == pytest.approx(-0.01)
    assert view.median_difference_s("cam2") == pytest.approx(-0.01)
    view.set_half_window(0.3)
    assert len(view.pairs("cam1").onset_index) == 2  # 2.05 and 2.3 s
    assert len(view.pairs("cam1", window_only=False).onset_index) == 14
    widget.resize(800, 400)
    image = widget.alignment.grab().toImage()
    colors = {image.pixel(x, y) for x in range(0, image.width(), 5) for y in range(0, 100, 3)}
    assert len(colors) > 10


def test_bad_onsets_are_refused(panel):
    with pytest.raises(ValueError, match="cam1"):
        panel.set_onsets({"cam1": np.zeros((3, 2))})
    with pytest.raises(ValueError, match="cam1"):
        panel.set_onsets({"cam1": [0.0, np.nan]})
