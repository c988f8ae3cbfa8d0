"""Piano registration: the calibration's unit and the keyboard's pose, found from the capture."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.core.midi import Notes, read_midi, write_midi
from pipeline.core.rigid import (
    apply_rigid,
    fit_rigid,
    invert_rigid,
    rigid_from,
    rigid_problem,
    rotation_angle_deg,
)
from pipeline.data.calibration import METRES_PER_UNIT, load_calibration, save_calibration
from pipeline.data.session import load_session
from pipeline.process import process_session
from pipeline.reconstruction.evaluation import evaluate_session, registration_report
from pipeline.reconstruction.registration import read_registration
from tests.test_cli import run_main

KEYBOARD_CENTRE = np.array([0.0, 0.075, 0.0])


def random_rigid(seed: int):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=4)
    w, x, y, z = q / np.linalg.norm(q)
    rotation = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return rigid_from(rotation, rng.uniform(-1.5, 1.5, 3))


def reexpress(session, out, piano_to_board, units: str):
    """A copy of ``session`` whose calibration's world is ``piano_to_board``'s, in ``units``;
    every pixel projection stays the same. Returns the true world-to-piano pose."""
    shutil.copytree(session, out)
    shutil.rmtree(out / "results", ignore_errors=True)
    calibration = load_calibration(out / "calibration.toml")
    board = calibration.in_frame(piano_to_board).in_frame(np.eye(4), 1 / METRES_PER_UNIT[units])
    save_calibration(out / "calibration.toml", board)
    truth = invert_rigid(piano_to_board)
    (out / "ground_truth" / "registration.json").write_text(
        json.dumps({"world_to_piano": truth.tolist(), "units": units})
    )
    return truth


def pose_errors(found, truth):
    error = found @ invert_rigid(truth)
    moved = apply_rigid(error, KEYBOARD_CENTRE) - KEYBOARD_CENTRE
    return 1000 * np.linalg.norm(moved), rotation_angle_deg(error)


@pytest.fixture(scope="module")
def piano_session(tmp_path_factory):
    """A 20 s keypoints-only session, calibrated in the piano frame, processed."""
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    out = tmp_path_factory.mktemp("registration") / "piano"
    write_demo_session(out, DemoOptions(seconds=20.0, video=False, seed=5))
    process_session(out)
    return out


# ---- rigid transforms and frames ------------------------------------------------------------


def test_kabsch_recovers_a_transform_and_refuses_what_is_not_rigid():
    pose = random_rigid(1)
    points = np.random.default_rng(2).normal(size=(20, 3))
    assert np.allclose(fit_rigid(points, apply_rigid(pose, points)), pose, atol=1e-9)
    assert rigid_problem(pose) is None
    assert "mirror" in rigid_problem(np.diag([1.0, 1.0, -1.0, 1.0]))
    assert "orthonormal" in rigid_problem(np.diag([2.0, 2.0, 2.0, 1.0]))
    assert "4x4" in rigid_problem(np.eye(3))


def test_a_calibration_in_another_frame_and_unit_projects_every_point_alike(piano_session):
    calibration = load_calibration(piano_session / "calibration.toml")
    piano_to_board = random_rigid(3)
    board_mm = calibration.in_frame(piano_to_board).in_frame(np.eye(4), 1000.0)
    points = np.random.default_rng(4).uniform([-0.5, 0, 0], [0.5, 0.15, 0.1], (50, 3))
    in_board_mm = 1000 * apply_rigid(piano_to_board, points)
    assert np.allclose(calibration.project(points), board_mm.project(in_board_mm), atol=1e-6)
    back = board_mm.in_frame(invert_rigid(piano_to_board), METRES_PER_UNIT["mm"])
    assert np.allclose(back.project(points), calibration.project(points), atol=1e-6)


def test_session_json_keeps_units_and_pose_and_refuses_a_bad_pose(tmp_path, piano_session):
    copy = tmp_path / "copy"
    shutil.copytree(piano_session, copy)
    data = json.loads((copy / "session.json").read_text())
    data["units"], data["piano_pose"] = "mm", random_rigid(5).tolist()
    (copy / "session.json").write_text(json.dumps(data))
    session = load_session(copy)
    assert session.units == "mm" and np.allclose(session.world_to_piano, random_rigid(5))
    data["piano_pose"] = np.diag([1.0, 1.0, 2.0, 1.0]).tolist()
    (copy / "session.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="'piano_pose' must have an orthonormal rotation"):
        load_session(copy)
    data["piano_pose"], data["units"] = np.eye(4).tolist(), "inches"
    (copy / "session.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="'units' must be one of m, cm, mm"):
        load_session(copy)


# ---- the register stage ---------------------------------------------------------------------


def test_a_piano_frame_calibration_is_kept_as_it_is(piano_session):
    session = load_session(piano_session)
    assert session.piano_pose is None and session.units is None
    found = read_registration(piano_session)
    assert found["kept_identity"] and found["units"] == "m"
    assert found["inlier_share"] >= 0.95


@pytest.mark.parametrize(("seed", "units"), [(21, "mm"), (22, "cm"), (23, "m")])
def test_the_keyboard_is_found_in_a_random_frame_in_any_unit(piano_session, tmp_path, seed, units):
    truth = reexpress(piano_session, tmp_path / "board", random_rigid(seed), units)
    process_session(tmp_path / "board", ["register"])
    session = load_session(tmp_path / "board")
    assert (session.units or "m") == units and session.piano_registration == "auto"
    translation_mm, rotation_deg = pose_errors(session.world_to_piano, truth)
    # The keyboard's tilt about its own axis is seen only through the black keys' strike
    # points, 46 mm behind the white keys' (docs/calibration.md): it is the loosest figure.
    assert translation_mm <= 3.0
    assert rotation_deg <= 1.5


def test_a_board_session_reconstructs_like_the_piano_frame_session(piano_session, tmp_path):
    reexpress(piano_session, tmp_path / "board", random_rigid(31), "mm")
    process_session(tmp_path / "board")
    board, piano = evaluate_session(tmp_path / "board"), evaluate_session(piano_session)
    assert board["f1_after_ik"] >= piano["f1_after_ik"] - 0.01
    assert board["mpjpe_mm"]["ik"] <= piano["mpjpe_mm"]["ik"] + 1.0
    assert registration_report(tmp_path / "board")["units"] == "mm"


def test_a_calibration_in_the_piano_frame_but_moved_is_registered_again(piano_session, tmp_path):
    moved = rigid_from(np.eye(3), [0.004, -0.003, 0.002])  # the piano 5 mm from where it was
    truth = reexpress(piano_session, tmp_path / "moved", moved, "m")
    process_session(tmp_path / "moved", ["register"])
    session = load_session(tmp_path / "moved")
    assert session.piano_pose is not None
    assert pose_errors(session.world_to_piano, truth)[0] <= 3.0


def test_a_wrong_unit_is_one_line(piano_session, tmp_path):
    reexpress(piano_session, tmp_path / "board", random_rigid(41), "mm")
    result = run_main("process", str(tmp_path / "board"), "--units", "m")
    assert result.returncode == 2 and "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert "calibration.toml" in last and "human size only in mm" in last


def test_notes_the_hands_do_not_play_leave_no_keyboard_found(piano_session, tmp_path):
    reexpress(piano_session, tmp_path / "board", random_rigid(51), "mm")
    notes = read_midi(tmp_path / "board" / "performance.mid").notes
    shuffled = np.random.default_rng(0).integers(30, 100, len(notes))
    write_midi(
        tmp_path / "board" / "performance.mid",
        Notes(notes.onset_s, notes.offset_s, shuffled, notes.velocity),
    )
    result = run_main("process", str(tmp_path / "board"), "--stages", "register")
    # Reported, not used: the session keeps its frame and the stage says why in one line.
    assert result.returncode == 0 and "Traceback" not in result.stderr
    found = [line for line in result.stderr.splitlines() if "no keyboard found" in line]
    assert len(found) == 1 and "kept the session's piano frame" in found[0]
    assert load_session(tmp_path / "board").piano_pose is None
    assert read_registration(tmp_path / "board") is None


def test_a_pose_set_by_hand_is_kept(piano_session, tmp_path):
    truth = reexpress(piano_session, tmp_path / "board", random_rigid(61), "mm")
    data = json.loads((tmp_path / "board" / "session.json").read_text())
    data.update(units="mm", piano_pose=truth.tolist(), piano_registration="manual")
    (tmp_path / "board" / "session.json").write_text(json.dumps(data))
    outcomes = process_session(tmp_path / "board", ["register", "triangulate"])
    assert [o.status for o in outcomes] == ["kept", "ran"]
    assert np.allclose(load_session(tmp_path / "board").world_to_piano, truth)
    report = registration_report(tmp_path / "board")
    assert report["translation_error_mm"] == pytest.approx(0.0, abs=1e-6)


def test_demo_writes_a_board_session_with_its_true_pose(tmp_path):
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    out = tmp_path / "board"
    write_demo_session(out, DemoOptions(seconds=1.0, video=False, seed=2, world="board"))
    truth = json.loads((out / "ground_truth" / "registration.json").read_text())
    pose = np.asarray(truth["world_to_piano"])
    assert truth["units"] == "mm" and rigid_problem(pose) is None
    calibration = load_calibration(out / "calibration.toml")
    in_piano = calibration.in_frame(pose, METRES_PER_UNIT["mm"])
    joints = np.load(out / "ground_truth" / "joints3d.npz")["xyz"][0, 1]
    seen = in_piano.project(joints)
    assert np.isfinite(seen).all() and rotation_angle_deg(pose) > 1.0
    assert "units" not in json.loads((out / "session.json").read_text())


def test_clicked_corners_give_the_pose_and_bad_clicks_are_refused(piano_session):
    from pipeline.reconstruction.registration import LANDMARKS, landmark_point, pose_from_clicks

    calibration = load_calibration(piano_session / "calibration.toml")
    rng = np.random.default_rng(0)

    def clicks(landmarks, views=("cam0", "cam2", "cam4")):
        return {
            mark: {
                c: tuple(calibration[c].project(landmark_point(mark)) + rng.normal(0, 0.3, 2))
                for c in views
            }
            for mark in landmarks
        }

    pose, residuals = pose_from_clicks(calibration, clicks(LANDMARKS[:5]))
    assert pose_errors(pose, np.eye(4))[0] <= 2.0 and max(residuals.values()) < 0.003
    with pytest.raises(InputError, match="on one line"):
        pose_from_clicks(calibration, clicks(LANDMARKS[:3]))  # three front corners
    with pytest.raises(InputError, match="three corners"):
        pose_from_clicks(calibration, clicks(LANDMARKS[:4], views=("cam1",)))
    in_mm = calibration.in_frame(np.eye(4), 1000.0)
    with pytest.raises(InputError, match="looks like mm"):
        pose_from_clicks(in_mm, clicks(LANDMARKS[:5]))


def test_sync_corrects_no_travel_time_for_a_calibration_not_in_metres(piano_session):
    from pipeline.data.capture import load_capture
    from pipeline.reconstruction.sync import SyncInputs, SyncOptions, _acoustic_delays
    from pipeline.stages import load_keypoints

    capture = load_capture(piano_session)
    inputs = SyncInputs.of(capture, load_keypoints(capture))
    delays = _acoustic_delays(inputs, SyncOptions())
    assert all(0.5e-3 < d < 10e-3 for d in delays.values())  # cameras a few metres away
    in_mm = capture.calibration.in_frame(np.eye(4), 1000.0)
    far = _acoustic_delays(
        SyncInputs.of(
            type(capture)(capture.session, in_mm, capture.performance), load_keypoints(capture)
        ),
        SyncOptions(),
    )
    assert set(far.values()) == {0.0}


def test_notes_on_white_keys_alone_leave_the_tilt_unknown_and_are_not_used(tmp_path):
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    white = [0, 2, 4, 5, 7, 9, 11]
    pitches = [48 + 12 * (i // 7) + white[i % 7] for i in range(15)]  # C3 to C5, white keys
    onsets = np.arange(len(pitches) * 2) * 0.25
    scale = pitches + pitches[::-1]
    midi = tmp_path / "white.mid"
    write_midi(midi, Notes(onsets, onsets + 0.22, scale, 80))
    piano = tmp_path / "piano"
    write_demo_session(piano, DemoOptions(piece=str(midi), seconds=8.0, video=False, seed=9))
    reexpress(piano, tmp_path / "board", random_rigid(71), "mm")
    outcomes = process_session(tmp_path / "board", ["register"])
    assert outcomes[0].status == "kept"
    assert "units inferred as mm" in outcomes[0].lines[0]  # the unit holds without the pose
    assert "on black keys, too few to tell the keyboard's tilt" in outcomes[0].lines[1]
    session = load_session(tmp_path / "board")
    assert session.piano_pose is None and session.units == "mm"
