"""What made each camera's keypoints: recorded in session.json, read for the detector profile."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.data import detector_sources
from pipeline.data.capture import load_capture
from pipeline.data.detector_profile import BUILTIN_PROFILE
from pipeline.data.keypoints2d import load_keypoints2d
from pipeline.data.session import load_session, save_session
from pipeline.reconstruction.landmarks import landmarks_to_joints, pressing_fingertips
from pipeline.reconstruction.triangulation import (
    held_keys_of,
    read_keypoints3d,
    run_triangulation,
    write_keypoints3d,
)
from pipeline.stages import triangulate_inputs


@pytest.fixture
def session_copy(small_synthetic_session, tmp_path):
    folder = tmp_path / "s"
    shutil.copytree(small_synthetic_session, folder)
    return folder


def test_the_demo_says_its_detections_are_the_noise_models(small_synthetic_session):
    session = load_session(small_synthetic_session)
    assert set(session.detectors.values()) == {detector_sources.SYNTHETIC_NOISE}
    assert detector_sources.profile_path(session) is None


def test_detectors_round_trip_and_other_keys_stay(session_copy):
    session = load_session(session_copy)
    session.extra["mine"] = 1
    save_session(session)
    detector_sources.record_detectors(session_copy, {session.cameras[0]: "model:hands.onnx"})
    back = load_session(session_copy)
    assert back.detectors[session.cameras[0]] == "model:hands.onnx"
    assert back.extra["mine"] == 1
    line = detector_sources.detectors_line(back)
    assert f"{session.cameras[0]} model:hands.onnx" in line


@pytest.mark.parametrize(
    "value, problem",
    [([], "must be an object"), ({"nope": "x"}, "not one of 'cameras'"), ({"cam0": 3}, "string")],
)
def test_bad_detectors_are_refused_in_one_line(session_copy, value, problem):
    path = session_copy / "session.json"
    data = json.loads(path.read_text())
    data["detectors"] = value
    path.write_text(json.dumps(data))
    with pytest.raises(InputError, match=problem) as caught:
        load_session(session_copy)
    assert "session.json" in str(caught.value) and "\n" not in str(caught.value)


def test_one_profile_for_all_cameras_or_none():
    from pipeline.data.session import Session, SyncOffsets

    cameras = ["a", "b"]
    session = Session(".", 59.94, cameras, "m.mid", "c.toml", SyncOffsets({"a": 0, "b": 0}, 0))
    session.detectors = {"a": detector_sources.BUILTIN, "b": "imported:mediapipe"}
    assert detector_sources.profile_path(session) == BUILTIN_PROFILE
    session.detectors["b"] = "model:other.onnx"
    assert detector_sources.profile_path(session) is None
    del session.detectors["b"]
    assert detector_sources.profile_path(session) is None  # a camera not told


def test_the_profile_moves_the_triangulated_landmarks_to_joints(session_copy):
    capture = load_capture(session_copy)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    plain = run_triangulation(capture, keypoints)
    before = triangulate_inputs(capture)
    detector_sources.record_detectors(
        session_copy, dict.fromkeys(capture.session.cameras, detector_sources.BUILTIN)
    )
    capture = load_capture(session_copy)
    assert triangulate_inputs(capture)["detector_profile"] != before["detector_profile"]
    moved = run_triangulation(capture, keypoints)
    np.testing.assert_array_equal(moved.landmarks, plain.xyz)
    profile = detector_sources.session_profile(capture.session)
    pressing = pressing_fingertips(plain.xyz, held_keys_of(capture, len(plain.xyz)))
    assert pressing.any()  # the fingertips on held keys take the pressing offsets
    expected = landmarks_to_joints(plain.xyz, profile, pressing)
    np.testing.assert_allclose(moved.xyz, expected, atol=1e-6)
    assert np.nanmedian(np.linalg.norm(moved.xyz - plain.xyz, axis=-1)) > 1e-3
    np.testing.assert_array_equal(moved.reproj_error, plain.reproj_error)
    assert moved.summary["detector_profile"] == profile.detector
    write_keypoints3d(session_copy, moved)
    back = read_keypoints3d(session_copy, capture.calibration)
    np.testing.assert_array_equal(back.landmarks, moved.landmarks)


def test_the_ik_may_move_fingertips_as_far_as_the_detector_misplaces_them(session_copy):
    from pipeline.stages import IK_PARAMETERS, ik_parameters

    assert ik_parameters(load_capture(session_copy)) == IK_PARAMETERS  # the noise model
    cameras = load_session(session_copy).cameras
    detector_sources.record_detectors(session_copy, dict.fromkeys(cameras, "mediapipe_hands"))
    reach = detector_sources.session_profile(load_session(session_copy)).pressing_reach_m
    moved = ik_parameters(load_capture(session_copy))
    assert moved["max_move_m"] == pytest.approx(max(IK_PARAMETERS["max_move_m"], reach), abs=1e-4)
    assert moved["max_move_m"] > IK_PARAMETERS["max_move_m"]
