"""The session document: edits as undoable commands, save, autosave and recovery."""

from __future__ import annotations

import json
import os
import threading

import pytest

pytest.importorskip("pytestqt")

from app.document import SessionDocument, autosave_path, recovery_available
from app.jobs import JobRunner
from pipeline.core.errors import InputError
from pipeline.data.session import SyncOffsets, load_session
from tests.sessions import write_minimal_session

CAMERAS = ("cam0", "cam1", "cam2")


@pytest.fixture
def document(qtbot, tmp_path):
    folder = write_minimal_session(tmp_path / "take", cameras=CAMERAS)
    return SessionDocument.open(folder)


def test_a_camera_offset_edit_undoes_and_redoes(document, qtbot):
    with qtbot.waitSignal(document.offsetsChanged):
        document.set_camera_offset("cam1", 2.5)
    assert document.offsets.camera_offsets["cam1"] == 2.5
    assert document.dirty
    document.undo_stack.undo()
    assert document.offsets.camera_offsets["cam1"] == 0.0
    assert not document.dirty
    document.undo_stack.redo()
    assert document.offsets.camera_offsets["cam1"] == 2.5


def test_nudges_of_one_camera_merge_into_one_step(document):
    for value in (1.0, 2.0, 3.0):
        document.set_camera_offset("cam1", value)
    document.set_camera_offset("cam2", -1.0)
    assert document.undo_stack.count() == 2
    document.undo_stack.undo()
    document.undo_stack.undo()
    assert document.offsets.camera_offsets["cam1"] == 0.0


def test_the_reference_camera_cannot_move(document):
    with pytest.raises(ValueError, match="reference"):
        document.set_camera_offset("cam0", 1.0)
    assert document.undo_stack.count() == 0


def test_midi_offset_and_auto_sync_are_undoable(document):
    document.set_midi_offset(0.25)
    assert document.offsets.midi_offset_s == 0.25
    found = SyncOffsets({"cam0": 0.0, "cam1": 4.2, "cam2": -3.1}, 0.5)
    document.set_offsets(found)
    assert document.offsets.camera_offsets["cam1"] == 4.2
    assert document.undo_stack.text(1) == "Auto-sync"
    document.undo_stack.undo()
    assert document.offsets.camera_offsets["cam1"] == 0.0
    assert document.offsets.midi_offset_s == 0.25
    document.undo_stack.undo()
    assert document.offsets.midi_offset_s == 0.0


def test_overrides_are_undoable_and_written_to_the_session_keys(document, qtbot):
    with qtbot.waitSignal(document.overridesChanged) as blocker:
        document.set_override("cam1", 12, 1, 8, "out")
    assert blocker.args == [[12]]
    assert document.override("cam1", 12, 1, 8) == "out"
    assert document.session.extra["overrides"] == {"cam1": [[12, 1, 8, "out"]]}
    document.set_override("cam1", 12, 1, 8, "in")
    force_in, force_out = document.override_masks(20)
    assert force_in[1, 12, 1, 8] and not force_out.any()
    document.undo_stack.undo()
    assert document.override("cam1", 12, 1, 8) == "out"
    document.undo_stack.undo()
    assert document.override("cam1", 12, 1, 8) is None
    assert "overrides" not in document.session.extra


def test_a_bad_override_is_refused(document):
    with pytest.raises(ValueError):
        document.set_override("cam9", 1, 0, 0, "out")
    with pytest.raises(ValueError):
        document.set_override("cam1", 1, 0, 0, "maybe")


def test_the_document_and_the_triangulation_read_the_same_overrides(document, tmp_path):
    from pipeline.reconstruction.triangulation import overrides_from_session

    document.set_overrides([("cam1", 3, 0, 8), ("cam2", 5, 1, 4)], "out")
    document.set_override("cam0", 2, 1, 20, "in")
    document.save()
    reopened = SessionDocument.open(document.root)
    masks, warnings = overrides_from_session(load_session(document.root), 10)
    force_in, force_out = reopened.override_masks(10)
    assert warnings == []
    assert (masks.force_in == force_in).all() and (masks.force_out == force_out).all()
    assert force_out.sum() == 2 and force_in[0, 2, 1, 20]


@pytest.mark.parametrize(
    "entries",
    [{"cam9": [[1, 0, 3, "in"]]}, {"cam1": [[1, 2, 3, "in"]]}, {"cam1": [[1, 0, 3, "maybe"]]}],
)
def test_a_session_with_a_malformed_override_is_refused_in_one_line(tmp_path, entries):
    folder = write_minimal_session(tmp_path / "take", cameras=CAMERAS)
    data = json.loads((folder / "session.json").read_text())
    data["overrides"] = entries
    (folder / "session.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"session\.json.*override 0") as refused:
        SessionDocument.open(folder)
    assert "\n" not in str(refused.value)


def test_annotations_are_undoable(document):
    document.set_annotation(30, "left hand slips")
    assert document.annotations == {30: "left hand slips"}
    document.set_annotation(30, "")
    assert document.annotations == {}
    document.undo_stack.undo()
    assert document.annotations == {30: "left hand slips"}


def test_save_writes_every_edit_and_makes_the_document_clean(document, qtbot):
    document.set_camera_offset("cam2", 7.25)
    document.set_override("cam2", 3, 0, 4, "in")
    document.set_annotation(5, "check")
    with qtbot.waitSignal(document.saved):
        document.save()
    assert not document.dirty
    saved = load_session(document.root)
    assert saved.sync.camera_offsets["cam2"] == 7.25
    assert saved.extra["overrides"] == {"cam2": [[3, 0, 4, "in"]]}
    assert saved.extra["annotations"] == [{"frame": 5, "text": "check"}]
    reopened = SessionDocument.open(document.root)
    assert reopened.override("cam2", 3, 0, 4) == "in"
    assert reopened.annotations == {5: "check"}


def test_save_as_keeps_the_files_found(document, tmp_path):
    document.set_camera_offset("cam1", 1.5)
    target = tmp_path / "elsewhere"
    target.mkdir()
    document.save_as(target)
    copy = SessionDocument.open(target)  # loads: the MIDI and calibration are found
    assert copy.offsets.camera_offsets["cam1"] == 1.5
    assert copy.session.midi.startswith("..")
    assert not document.dirty


def test_save_as_refuses_a_folder_with_another_session(document, tmp_path):
    other = write_minimal_session(tmp_path / "other", cameras=CAMERAS)
    with pytest.raises(InputError, match="already exists"):
        document.save_as(other)


def test_after_a_crash_the_autosave_is_offered_and_recovered(document):
    document.set_camera_offset("cam1", 9.0)
    document.set_override("cam2", 4, 1, 20, "out")
    assert document.autosave() == autosave_path(document.root)
    root = document.root
    del document  # the application dies without saving
    assert recovery_available(root)
    reopened = SessionDocument.open(root)
    assert reopened.offsets.camera_offsets["cam1"] == 0.0
    assert reopened.recover()
    assert reopened.offsets.camera_offsets["cam1"] == 9.0
    assert reopened.override("cam2", 4, 1, 20) == "out"
    assert reopened.dirty
    reopened.undo_stack.undo()  # recovery is one step that can be taken back
    assert reopened.offsets.camera_offsets["cam1"] == 0.0
    reopened.undo_stack.redo()
    reopened.save()
    assert not recovery_available(root)
    assert not autosave_path(root).exists()


def test_a_clean_document_writes_no_autosave(document):
    assert document.autosave() is None
    assert not recovery_available(document.root)


def test_an_autosave_older_than_the_session_is_not_offered(document):
    document.set_camera_offset("cam1", 2.0)
    side = document.autosave()
    saved = document.root / "session.json"
    old = saved.stat().st_mtime_ns - 10_000_000_000
    os.utime(side, ns=(old, old))
    assert not recovery_available(document.root)


def test_a_corrupt_autosave_is_one_line_and_left_in_place(document):
    autosave_path(document.root).write_text("{not json")
    with pytest.raises(InputError, match="not valid JSON"):
        document.recover()
    assert autosave_path(document.root).exists()
    assert document.undo_stack.count() == 0


def test_an_autosave_with_other_cameras_is_refused(document):
    data = json.loads((document.root / "session.json").read_text())
    data["cameras"] = ["a", "b"]
    data["sync"]["camera_offsets"] = {"a": 0.0, "b": 1.0}
    autosave_path(document.root).write_text(json.dumps(data))
    with pytest.raises(InputError, match="other cameras"):
        document.recover()


# ----------------------------------------------------------------------------------------------
# Jobs


def test_a_job_reports_progress_and_its_result_on_the_gui_thread(qtbot):
    runner = JobRunner()
    gui_thread = threading.get_ident()
    seen = {}

    def work(progress):
        seen["worker"] = threading.get_ident()
        for i in range(5):
            progress(i / 5, f"step {i}")
        return 42

    def on_success(result):
        seen["result"], seen["thread"] = result, threading.get_ident()
        return "all done"

    messages = []
    runner.progressed.connect(lambda name, f, m: messages.append(m))
    with qtbot.waitSignal(runner.finished, timeout=5000) as blocker:
        runner.run("Count", work, on_success)
    assert blocker.args == ["Count", "done", "all done"]
    assert seen["result"] == 42 and seen["thread"] == gui_thread != seen["worker"]
    assert messages == [f"step {i}" for i in range(5)]
    assert not runner.busy


def test_a_job_can_be_cancelled_and_calls_nothing(qtbot):
    runner = JobRunner()
    started, called = threading.Event(), []

    def work(progress):
        started.set()
        while True:
            progress(0.5, "waiting")
            threading.Event().wait(0.005)

    runner.run("Forever", work, lambda result: called.append(result))
    assert started.wait(5)
    with qtbot.waitSignal(runner.finished, timeout=5000) as blocker:
        runner.cancel()
    assert blocker.args[1] == "cancelled"
    assert called == []


def test_bad_input_in_a_job_is_one_line(qtbot, tmp_path):
    runner = JobRunner()

    def work(progress):
        raise InputError(tmp_path / "x.npz", "is truncated")

    with qtbot.waitSignal(runner.finished, timeout=5000) as blocker:
        runner.run("Load", work)
    assert blocker.args[1] == "failed"
    assert blocker.args[2] == f"{tmp_path / 'x.npz'}: is truncated"


def test_one_job_at_a_time(qtbot):
    runner = JobRunner()
    release = threading.Event()
    runner.run("Slow", lambda progress: release.wait(5))
    with pytest.raises(RuntimeError, match="still running"):
        runner.run("Other", lambda progress: None)
    with qtbot.waitSignal(runner.finished, timeout=5000):
        release.set()
