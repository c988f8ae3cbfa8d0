"""Importing keypoints from other tools: small files written here in each tool's layout."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.data.capture import load_capture
from pipeline.reconstruction.keypoint_import import (
    handedness_agreement,
    import_capture_keypoints,
    import_keypoints,
)
from tests.sessions import make_calibration, write_minimal_session

SIZE = (640, 360)
FRAMES = 5


@pytest.fixture
def truth() -> tuple[np.ndarray, np.ndarray]:
    """(F, 2, 21, 2) pixels and (F, 2, 21) scores; frame 2 has no left hand, frame 3 nothing."""
    rng = np.random.default_rng(3)
    xy = rng.uniform([20, 20], [620, 340], (FRAMES, 2, 21, 2))
    score = rng.uniform(0.4, 1.0, (FRAMES, 2, 21))
    xy[2, 0] = np.nan
    score[2, 0] = 0.0
    xy[3] = np.nan
    score[3] = 0.0
    return xy, score


def assert_same(found, xy, score, atol=1e-3):
    found_xy, found_score = found
    assert found_xy.shape == xy.shape and found_xy.dtype == np.float32
    assert found_score.shape == score.shape and found_score.dtype == np.float32
    np.testing.assert_array_equal(np.isnan(found_xy), np.isnan(xy))
    np.testing.assert_allclose(found_xy, xy, atol=atol)
    np.testing.assert_allclose(found_score, score, atol=1e-6)


def write_json(path: Path, data) -> Path:
    path.write_text(json.dumps(data), encoding="utf-8")
    return path


# --------------------------------------------------------------------------------------------
# MediaPipe


def mediapipe_hand(xy, score, label, style="list"):
    normalized = (xy + 0.5) / np.array(SIZE)
    if style == "list":
        return {"handedness": label, "score": score, "landmarks": normalized.tolist()}
    points = [{"x": x, "y": y, "z": 0.0} for x, y in normalized]
    return {"handedness": [{"category_name": label, "score": score}], "landmarks": points}


def mediapipe_frames(xy, score):
    """MediaPipe's labels for a non-mirrored camera: the subject's left hand says 'Right'."""
    frames = []
    for f in range(FRAMES):
        hands = []
        for side, label in ((0, "Right"), (1, "Left")):
            if score[f, side, 0] > 0:
                hands.append(mediapipe_hand(xy[f, side], float(score[f, side, 0]), label))
        frames.append(hands)
    frames[3] = None
    labels = ("Right", "Left")
    hands = [mediapipe_hand(xy[4, h], float(score[4, h, 0]), labels[h], "dicts") for h in (1, 0)]
    frames[4] = {"hands": hands}
    return frames


def test_mediapipe_landmarks_become_pixels_with_the_labels_swapped(tmp_path, truth):
    xy, score = truth
    score = np.repeat(score[..., :1], 21, axis=-1)  # MediaPipe scores hands, not joints
    path = write_json(tmp_path / "mp.json", mediapipe_frames(xy, score))
    assert_same(import_keypoints(path, "mediapipe", SIZE), xy, score)
    as_labelled = import_keypoints(path, "MediaPipe", SIZE, swap_handedness=False)
    assert_same(as_labelled, xy[:, ::-1], score[:, ::-1])


def test_mediapipe_keeps_the_better_of_two_hands_with_one_label(tmp_path, truth):
    xy, _ = truth
    hands = [mediapipe_hand(xy[0, 0], 0.5, "Left"), mediapipe_hand(xy[0, 1], 0.9, "Left")]
    path = write_json(tmp_path / "twice.json", {"frames": [{"frame": 0, "hands": hands}]})
    found_xy, found_score = import_keypoints(path, "mediapipe", SIZE, swap_handedness=False)
    np.testing.assert_allclose(found_xy[0, 0], xy[0, 1], atol=1e-3)
    assert np.isnan(found_xy[0, 1]).all() and (found_score[0, 0] == np.float32(0.9)).all()


def test_mediapipe_needs_the_image_size_and_valid_hands(tmp_path, truth):
    xy, _ = truth
    path = write_json(tmp_path / "mp.json", [[mediapipe_hand(xy[0, 0], 0.9, "Left")]])
    with pytest.raises(InputError, match="image size is needed"):
        import_keypoints(path, "mediapipe", None)
    bad = write_json(tmp_path / "bad.json", [[], [mediapipe_hand(xy[0, 0], 0.9, "Middle")]])
    with pytest.raises(InputError, match=r"bad\.json: frame 1: handedness must be 'Left'"):
        import_keypoints(bad, "mediapipe", SIZE)
    short = write_json(tmp_path / "short.json", [[{"handedness": "Left", "landmarks": [[0, 0]]}]])
    with pytest.raises(InputError, match=r"frame 0: landmarks \(x, y\) must have shape \(21, 2\)"):
        import_keypoints(short, "mediapipe", SIZE)
    pixels = mediapipe_hand(xy[0, 0], 0.9, "Left")
    pixels["landmarks"] = xy[0, 0].tolist()  # pixels where normalized values belong
    path = write_json(tmp_path / "pixels.json", [[pixels]])
    with pytest.raises(InputError, match=r"frame 0: .*far outside the 640x360 image"):
        import_keypoints(path, "mediapipe", SIZE)


# --------------------------------------------------------------------------------------------
# OpenPose


def openpose_hand(xy, score):
    values = np.column_stack([np.nan_to_num(xy, nan=0.0), score])
    return values.ravel().tolist()


def openpose_frame(xy, score, f):
    """Two people: a bystander with a weak left hand (where the pianist's is seen), the pianist."""
    weak = openpose_hand(xy[f, 0] + 50, np.full(21, 0.1)) if score[f, 0, 0] > 0 else []
    return {
        "version": 1.3,
        "people": [
            {"pose_keypoints_2d": [], "hand_left_keypoints_2d": weak,
             "hand_right_keypoints_2d": []},
            {"hand_left_keypoints_2d": openpose_hand(xy[f, 0], score[f, 0]),
             "hand_right_keypoints_2d": openpose_hand(xy[f, 1], score[f, 1])},
        ],
    }  # fmt: skip


def test_openpose_folders_give_one_frame_per_numbered_file(tmp_path, truth):
    xy, score = truth
    xy[1, 1, 7] = np.nan  # OpenPose writes 0, 0, 0 for a joint it did not find
    score[1, 1, 7] = 0.0
    folder = tmp_path / "json"
    folder.mkdir()
    for f in range(FRAMES):
        if f != 3:  # a frame without a file is a frame without hands
            data = openpose_frame(xy, score, f)
            write_json(folder / f"take_{f:012d}_keypoints.json", data)
    assert_same(import_keypoints(folder, "openpose", SIZE), xy, score)
    (folder / "take_000000000004_keypoints.json").write_text("{")
    with pytest.raises(InputError, match=r"take_000000000004_keypoints\.json: not valid JSON"):
        import_keypoints(folder, "openpose", SIZE)


def test_openpose_in_one_file_and_its_mistakes(tmp_path, truth):
    xy, score = truth
    frames = [openpose_frame(xy, score, f) for f in range(FRAMES)]
    path = write_json(tmp_path / "all.json", frames)
    assert_same(import_keypoints(path, "openpose", SIZE), xy, score)
    frames[2]["people"][1]["hand_right_keypoints_2d"][5] = -0.5  # a negative confidence
    write_json(path, frames)
    with pytest.raises(InputError, match=r"all\.json: frame 2: right hand joint 1 has score -0\.5"):
        import_keypoints(path, "openpose", SIZE)
    frames[2]["people"][1]["hand_right_keypoints_2d"] = [1.0] * 60
    write_json(path, frames)
    with pytest.raises(InputError, match=r"frame 2: hand_right_keypoints_2d must have shape"):
        import_keypoints(path, "openpose", SIZE)


# --------------------------------------------------------------------------------------------
# COCO-WholeBody


def wholebody_person(xy, score, f, layout):
    keypoints = np.zeros((133, 3))
    keypoints[:91] = [100.0, 100.0, 0.9]  # body, feet and face
    for side, start in enumerate((91, 112)):
        keypoints[start : start + 21, :2] = np.nan_to_num(xy[f, side], nan=0.0)
        keypoints[start : start + 21, 2] = score[f, side]
    if layout == "flat":
        return {"keypoints": keypoints.ravel().tolist()}
    return {"keypoints": keypoints[:, :2].tolist(), "keypoint_scores": keypoints[:, 2].tolist()}


def test_mmpose_and_vitpose_wholebody_hands(tmp_path, truth):
    xy, score = truth
    mmpose = {
        "meta_info": {"dataset_name": "coco_wholebody"},
        "instance_info": [
            {"frame_id": f + 1, "instances": [wholebody_person(xy, score, f, "pairs")]}
            for f in range(FRAMES)
        ],
    }
    path = write_json(tmp_path / "mmpose.json", mmpose)
    assert_same(import_keypoints(path, "mmpose", SIZE), xy, score)
    vitpose = [[wholebody_person(xy, score, f, "flat")] for f in range(FRAMES)]
    path = write_json(tmp_path / "vitpose.json", {"cam1": vitpose})
    assert_same(import_keypoints(path, "vitpose", SIZE, camera="cam1"), xy, score)
    with pytest.raises(InputError, match=r"keys 'cam1', not frames \(and no entry for camera"):
        import_keypoints(path, "vitpose", SIZE, camera="cam0")


def test_wholebody_frames_must_follow_each_other(tmp_path):
    entries = [{"frame_id": f, "instances": []} for f in (0, 1, 3)]
    path = write_json(tmp_path / "gap.json", {"instance_info": entries})
    with pytest.raises(InputError, match=r"gap\.json: frame ids must count up by one.*3 after 1"):
        import_keypoints(path, "wholebody", SIZE)
    body_only = [[{"keypoints": [[1.0, 2.0, 0.5]] * 17}]]
    path = write_json(tmp_path / "body.json", body_only)
    with pytest.raises(InputError, match=r"frame 0: keypoints must be COCO-WholeBody's 133"):
        import_keypoints(path, "wholebody", SIZE)


# --------------------------------------------------------------------------------------------
# Arrays


def test_arrays_in_both_layouts(tmp_path, truth):
    xy, score = truth
    stacked = np.concatenate([xy, score[..., None]], axis=-1)
    np.save(tmp_path / "hamer.npy", stacked.reshape(FRAMES, 42, 3))
    assert_same(import_keypoints(tmp_path / "hamer.npy", "hamer", SIZE), xy, score)
    np.savez(tmp_path / "many.npz", cam0=stacked * 0, cam1=stacked)
    assert_same(import_keypoints(tmp_path / "many.npz", "array", SIZE, camera="cam1"), xy, score)
    with pytest.raises(InputError, match=r"many\.npz: holds 2 arrays"):
        import_keypoints(tmp_path / "many.npz", "array", SIZE)
    np.savez(tmp_path / "other_session.npz", **{"cam0/xy": xy, "cam0/score": score})
    assert_same(import_keypoints(tmp_path / "other_session.npz", "npz", None), xy, score)
    np.save(tmp_path / "flat.npy", stacked.reshape(FRAMES, -1))
    with pytest.raises(InputError, match=r"flat\.npy: keypoints must be \(F, 2, 21, 3\)"):
        import_keypoints(tmp_path / "flat.npy", "array", SIZE)


def test_array_values_are_checked_and_frames_fitted_to_the_video(tmp_path, truth):
    xy, score = truth
    stacked = np.concatenate([xy, score[..., None]], axis=-1)
    path = tmp_path / "k.npy"
    np.save(path, stacked)
    found_xy, found_score = import_keypoints(path, "array", SIZE, frame_count=8)
    assert found_xy.shape == (8, 2, 21, 2) and np.isnan(found_xy[5:]).all()
    assert (found_score[5:] == 0).all()
    with pytest.raises(InputError, match=r"k\.npy: holds 5 frames but the video has 4"):
        import_keypoints(path, "array", SIZE, frame_count=4)
    normalized = stacked.copy()
    normalized[..., :2] = xy / np.array(SIZE)
    np.save(path, normalized)
    small = import_keypoints(path, "array", SIZE)  # inside the image: nothing can tell
    assert np.nanmax(small[0]) <= 1.0
    bad = stacked.copy()
    bad[4, 1, 2, 0] = 5000.0
    np.save(path, bad)
    with pytest.raises(InputError, match=r"frame 4: right hand joint 2 at \(5000, "):
        import_keypoints(path, "array", SIZE)
    bad = stacked.copy()
    bad[1, 0, 0, :2] = np.nan  # a score without coordinates
    np.save(path, bad)
    with pytest.raises(InputError, match=r"frame 1: left hand joint 0 has a score but no finite"):
        import_keypoints(path, "array", SIZE)
    over = stacked.copy()
    over[0, 0, 0, 2] = 1.2
    np.save(path, over)
    assert import_keypoints(path, "array", SIZE)[1][0, 0, 0] == 1.0


def test_unknown_formats_and_missing_files(tmp_path):
    with pytest.raises(InputError, match="unknown keypoint format 'alphapose'; known: mediapipe"):
        import_keypoints(tmp_path / "x.json", "alphapose", SIZE)
    with pytest.raises(InputError, match=r"x\.json: no such file"):
        import_keypoints(tmp_path / "x.json", "openpose", SIZE)


# --------------------------------------------------------------------------------------------
# A session


def test_capture_import_uses_the_calibrated_image_sizes(tmp_path, truth):
    xy, score = truth
    session = write_minimal_session(tmp_path / "s", cameras=("cam0", "cam1"))
    capture = load_capture(session)
    stacked = np.concatenate([xy, score[..., None]], axis=-1)
    np.save(tmp_path / "cam1.npy", stacked)
    arrays = import_capture_keypoints(capture, {"cam1": tmp_path / "cam1.npy"}, "array")
    assert list(arrays) == ["cam1"]
    assert_same(arrays["cam1"], xy, score)
    stacked[0, 0, 0, 0] = 700.0 + 640.0  # inside 640x360 times 3, but not 640x360 plus its size
    np.save(tmp_path / "cam1.npy", stacked)
    with pytest.raises(InputError, match="far outside the 640x360 image"):
        import_capture_keypoints(capture, {"cam1": tmp_path / "cam1.npy"}, "array")
    with pytest.raises(InputError, match="has no camera 'cam9'"):
        import_capture_keypoints(capture, {"cam9": tmp_path / "cam1.npy"}, "array")


def test_handedness_agreement_tells_swapped_labels():
    camera = make_calibration(["cam0", "cam1"]).cameras[0]
    t = np.linspace(0, 1, 30)[:, None]
    left = np.column_stack([-0.3 + 0.1 * t[:, 0], np.full(30, 0.05), np.full(30, 0.05)])
    right = left + [0.45, 0.0, 0.0]
    joints = np.stack([left, right], axis=1)[:, :, None, :].repeat(21, axis=2)
    xy = camera.project(joints)
    score = np.ones(xy.shape[:3])
    assert handedness_agreement(xy, score, camera) == 1.0
    assert handedness_agreement(xy[:, ::-1], score, camera) == 0.0
    assert handedness_agreement(xy, score * 0, camera) is None
