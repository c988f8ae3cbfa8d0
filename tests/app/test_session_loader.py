"""The session's arrays read off the GUI thread: the same arrays, through files, nothing left."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from app.session_loader import FILE_BYTES, SessionArrays, adopt_arrays, load_arrays, to_files
from pipeline.core.progress import no_progress
from pipeline.data.capture import load_capture
from pipeline.data.keypoints2d import load_keypoints2d
from pipeline.reconstruction.triangulation import common_timeline_detections, read_keypoints3d


def test_large_arrays_travel_as_files_that_are_mapped_and_removed(tmp_path):
    big = np.arange(FILE_BYTES // 4, dtype=np.float32).reshape(-1, 4)
    small = np.ones(3)
    value = SessionArrays({"cam1": 1.5}, 0.25, detections={"big": big, "small": small})
    sent = to_files(value, tmp_path)
    assert len(list(tmp_path.glob("*.npy"))) == 1  # the small one went by value
    assert sent.detections["small"] is small
    back = adopt_arrays(sent)
    assert not tmp_path.exists()  # mapped, then its folder removed
    assert isinstance(back.detections["big"], np.memmap)
    np.testing.assert_array_equal(back.detections["big"], big)
    back.detections["big"][0, 0] = -1.0  # copy-on-write: the views may edit
    assert back.offsets == {"cam1": 1.5} and back.midi_offset_s == 0.25


def test_the_loader_reads_what_the_views_would_read(processed_synthetic_session):
    capture = load_capture(processed_synthetic_session)
    camera = capture.session.cameras[1]
    overrides = {(camera, 3, 1, 8): "out", (camera, 4, 0, 0): "in"}
    arrays = adopt_arrays(load_arrays(capture, True, overrides, no_progress()))
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    expected = common_timeline_detections(capture, keypoints)
    np.testing.assert_array_equal(arrays.detections.score, expected.score)
    np.testing.assert_array_equal(arrays.detections.xy, expected.xy)
    triangulation = read_keypoints3d(capture.session.root, capture.calibration)
    np.testing.assert_array_equal(arrays.triangulation.inliers, triangulation.inliers)
    rows = arrays.detection_rows
    forced = {(int(rows.frame[i]), int(rows.override[i])) for i in np.flatnonzero(rows.override)}
    assert forced == {(3, 2), (4, 1)}  # the verdicts given to the read
    assert len(rows) >= np.count_nonzero((expected.score > 0) & ~triangulation.inliers)
    assert arrays.motion.stage == "ik" and arrays.motion.pressed.shape[1] == 88
    fingering, _statistics = arrays.fingering
    assert len(fingering.finger) == len(capture.performance.notes)
    assert not list(Path(processed_synthetic_session).glob("**/*.npy"))


def test_a_session_without_keypoints_says_why(processed_synthetic_session, tmp_path):
    import shutil

    from pipeline.data.session import load_session, save_session

    folder = tmp_path / "copy"
    shutil.copytree(processed_synthetic_session, folder)
    session = load_session(folder)
    session.keypoints2d = None
    save_session(session)
    arrays = adopt_arrays(load_arrays(load_capture(folder), True, {}, no_progress()))
    assert arrays.keypoints is None and "no 2D keypoints" in arrays.keypoints_error
    assert arrays.motion is not None  # the results are read all the same
