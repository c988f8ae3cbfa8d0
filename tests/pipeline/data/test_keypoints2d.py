"""Keypoints onto the common timeline: reading keypoints2d.npz, interpolation, frame counts."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.core.errors import InputError
from pipeline.data.keypoints2d import (
    AGREE_PX,
    SPIKE_PX,
    Keypoints2D,
    common_frame_count,
    keypoints_on_common_timeline,
    load_keypoints2d,
    timing_uncertainty_px,
)
from pipeline.data.session import load_session
from pipeline.data.video import VideoWriter
from tests.sessions import write_minimal_session


def moving_track(frames: int, speed=(3.0, -1.0), start=(100.0, 50.0)):
    """(F, 2, 21, 2) every joint moving at ``speed`` px/frame, joint j offset by j px; scores."""
    t = np.arange(frames, dtype=np.float64)[:, None, None, None]
    joints = np.arange(21, dtype=np.float64)[None, None, :, None]
    hands = np.array([0.0, 200.0])[None, :, None, None]
    xy = np.asarray(start) + t * np.asarray(speed) + joints + hands
    score = np.full((frames, 2, 21), 0.9)
    return xy, score


def on_timeline(xy, score, offset, frames, **options):
    out_xy, out_score, source = keypoints_on_common_timeline(
        {"cam0": (xy, score)}, ["cam0"], {"cam0": offset}, frames, **options
    )
    return out_xy[0], out_score[0], source[0]


# ---- resampling ------------------------------------------------------------------------------


def test_whole_offsets_shift_frames():
    xy, score = moving_track(20)
    out_xy, out_score, source = on_timeline(xy, score, 3.0, 10)
    np.testing.assert_array_equal(out_xy, xy[3:13])
    np.testing.assert_array_equal(source[:, 0, 0], np.arange(3, 13))
    np.testing.assert_array_equal(out_score, score[3:13])


def test_fractional_offsets_interpolate_linear_motion_exactly():
    xy, score = moving_track(30)
    score[:, 0, 0] = np.linspace(0.5, 0.8, 30)
    out_xy, out_score, source = on_timeline(xy, score, 2.25, 20)
    expected = moving_track(30)[0][0, 0, 0] + (np.arange(20) + 2.25)[:, None] * [3.0, -1.0]
    np.testing.assert_allclose(out_xy[:, 0, 0], expected, atol=1e-9)
    np.testing.assert_allclose(source[:, 0, 0], np.arange(20) + 2.25)
    np.testing.assert_allclose(
        out_score[:, 0, 0], np.interp(np.arange(20) + 2.25, np.arange(30), score[:, 0, 0])
    )


def test_negative_offsets_leave_the_start_empty():
    xy, score = moving_track(20)
    out_xy, out_score, source = on_timeline(xy, score, -2.5, 10)
    assert np.isnan(out_xy[:2]).all() and (out_score[:2] == 0).all() and np.isnan(source[:2]).all()
    # Common frame 2 shows video frame -0.5: only frame 0 exists, so it is taken alone.
    np.testing.assert_array_equal(out_xy[2], xy[0])
    assert source[2, 0, 0] == 0.0
    np.testing.assert_allclose(out_xy[3, 0, 0], xy[0, 0, 0] + 0.5 * (xy[1, 0, 0] - xy[0, 0, 0]))


def test_frames_past_the_end_are_missing():
    xy, score = moving_track(10)
    out_xy, out_score, _ = on_timeline(xy, score, 0.5, 12)
    assert np.isfinite(out_xy[8]).all()
    # Frame 9.5 lacks frame 10 (nearest: 9); frames 10.5 and 11.5 lie past the video.
    np.testing.assert_array_equal(out_xy[9], xy[9])
    assert np.isnan(out_xy[10:]).all() and (out_score[10:] == 0).all()


def test_a_missing_neighbour_gives_the_other_frame():
    xy, score = moving_track(20)
    xy[6, 1, 4] = np.nan
    score[6, 1, 4] = 0.0
    score[9, 0, 2] = 0.0  # score 0 means not detected even with coordinates
    out_xy, _, source = on_timeline(xy, score, 0.75, 15)
    # Common 5 shows video 5.75: frame 6 is missing, so frame 5 although it is farther.
    np.testing.assert_array_equal(out_xy[5, 1, 4], xy[5, 1, 4])
    assert source[5, 1, 4] == 5.0
    # Common 8 shows 8.75: frame 9 of joint (0, 2) is not detected, frame 8 is taken.
    np.testing.assert_array_equal(out_xy[8, 0, 2], xy[8, 0, 2])
    assert source[5, 0, 0] == 5.75


def test_an_outlier_next_door_is_not_smeared():
    xy, score = moving_track(20)
    xy[7, 0, 3] += [60.0, 0.0]  # far from both neighbours
    out_xy, _, source = on_timeline(xy, score, 0.3, 15)
    # Common 6 shows 6.3: nearer is 6 (clean), taken alone instead of blending with the outlier.
    np.testing.assert_array_equal(out_xy[6, 0, 3], xy[6, 0, 3])
    # Common 7 shows 7.3: nearer is the outlier itself, taken alone (triangulation rejects it).
    np.testing.assert_array_equal(out_xy[7, 0, 3], xy[7, 0, 3])
    assert source[6, 0, 3] == 6.0 and source[7, 0, 3] == 7.0
    # Other joints are interpolated as usual.
    assert source[6, 0, 4] == pytest.approx(6.3)


def test_a_small_spike_blocks_blending_but_agreement_is_kept():
    xy, score = moving_track(20, speed=(1.0, 0.0))
    spike = 1.5 * SPIKE_PX  # below the gap limit, above the spike limit
    assert spike < AGREE_PX
    xy[10, 0, 0] += [0.0, spike]
    _, _, source = on_timeline(xy, score, 0.4, 15)
    assert source[9, 0, 0] == 9.0  # 9.4: frame 10 is a spike, nearer frame 9 alone
    assert source[10, 0, 0] == 10.0  # 10.4: frame 10 is the nearer one
    assert source[12, 0, 0] == pytest.approx(12.4)


def test_fast_motion_is_still_interpolated():
    # 18 px per frame at 1920 px width is a fingertip at 1 m/s about a metre away.
    xy, score = moving_track(20, speed=(18.0, 0.0))
    out_xy, _, source = on_timeline(xy, score, 0.5, 15, image_widths={"cam0": 1920})
    assert source[5, 0, 0] == pytest.approx(5.5)
    np.testing.assert_allclose(out_xy[5, 0, 0], xy[5, 0, 0] + [9.0, 0.0])


def test_thresholds_scale_with_the_image_width():
    xy, score = moving_track(20, speed=(10.0, 0.0))
    # 10 px per frame is within the gap limit at 1920 px but not at 640 px (limit / 3).
    _, _, wide = on_timeline(xy, score, 0.5, 10, image_widths={"cam0": 1920})
    _, _, narrow = on_timeline(xy, score, 0.5, 10, image_widths={"cam0": 640})
    assert wide[3, 0, 0] == pytest.approx(3.5)
    assert narrow[3, 0, 0] in (3.0, 4.0)


def test_timing_uncertainty_is_speed_times_delay():
    xy, score = moving_track(30, speed=(4.0, 3.0))  # 5 px per frame
    xy[12, 0, 0] = np.nan  # common 11 (video 11.6) must use frame 11 alone: 0.6 frame early
    score[12, 0, 0] = 0.0
    keypoints = {"cam0": (xy, score)}
    _, _, source = keypoints_on_common_timeline(keypoints, ["cam0"], {"cam0": 0.6}, 20)
    uncertainty = timing_uncertainty_px(keypoints, ["cam0"], {"cam0": 0.6}, source)[0]
    assert uncertainty[11, 0, 0] == pytest.approx(0.6 * 5.0)
    assert uncertainty[5, 0, 0] == pytest.approx(0.0)  # interpolated: on time
    assert uncertainty[11, 0, 1] == pytest.approx(0.0)


def test_timing_uncertainty_ignores_one_outlier_beside():
    xy, score = moving_track(30, speed=(5.0, 0.0))
    xy[12, 0, 0] += [80.0, 0.0]  # outlier; common 11 (11.6) cannot blend with it
    keypoints = {"cam0": (xy, score)}
    _, _, source = keypoints_on_common_timeline(keypoints, ["cam0"], {"cam0": 0.6}, 20)
    assert source[0, 11, 0, 0] == 12.0  # the nearer frame, the outlier itself
    uncertainty = timing_uncertainty_px(keypoints, ["cam0"], {"cam0": 0.6}, source)[0]
    # Taken 0.4 frame late; the speed around frame 12 is still 5 px per frame.
    assert uncertainty[11, 0, 0] == pytest.approx(0.4 * 5.0)


def test_several_cameras_keep_the_session_order():
    a, score = moving_track(10)
    b = a + 1000.0
    xy, _, _ = keypoints_on_common_timeline(
        {"b": (b, score), "a": (a, score)}, ["a", "b"], {"a": 0.0, "b": 1.0}, 5
    )
    assert xy.shape == (2, 5, 2, 21, 2)
    np.testing.assert_array_equal(xy[0], a[:5])
    np.testing.assert_array_equal(xy[1], b[1:6])


# ---- reading keypoints2d.npz -----------------------------------------------------------------


def save(path, **arrays):
    np.savez(path, **arrays)
    return path


def good_arrays(frames=5, cameras=("cam0", "cam1")):
    arrays = {}
    for camera in cameras:
        xy, score = moving_track(frames)
        arrays[f"{camera}/xy"] = xy.astype(np.float32)
        arrays[f"{camera}/score"] = score.astype(np.float32)
    return arrays


def test_reads_the_contract_layout(tmp_path):
    arrays = good_arrays()
    arrays["cam1/xy"] = arrays["cam1/xy"][:3]
    arrays["cam1/score"] = arrays["cam1/score"][:3]
    arrays["extra/xy"] = np.zeros(3)  # other arrays are ignored
    keypoints = load_keypoints2d(save(tmp_path / "k.npz", **arrays), ["cam1", "cam0"])
    assert isinstance(keypoints, Keypoints2D)
    assert list(keypoints) == ["cam1", "cam0"]
    assert keypoints["cam1"].frame_count == 3
    xy, score = keypoints["cam0"]
    assert xy.dtype == np.float32 and score.dtype == np.float32
    np.testing.assert_array_equal(xy, arrays["cam0/xy"])
    assert keypoints.warnings == ()


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a.pop("cam1/score"), "has no 'cam1/score' array"),
        (lambda a: a.update({"cam0/xy": a["cam0/xy"][..., :1]}), "'cam0/xy' must have shape"),
        (
            lambda a: a.update({"cam0/score": a["cam0/score"][:, :, :20]}),
            "'cam0/score' must have shape",
        ),
        (
            lambda a: a.update({"cam1/score": a["cam1/score"][:4]}),
            "'cam1/xy' has 5 frames but 'cam1/score' has 4",
        ),
        (lambda a: a["cam0/score"].__setitem__((0, 0, 0), 1.5), "'cam0/score' must lie in [0, 1]"),
        (lambda a: a["cam0/score"].__setitem__((0, 0, 0), np.nan), "'cam0/score' must lie in"),
        (lambda a: a["cam1/xy"].__setitem__((1, 0, 0, 0), np.inf), "'cam1/xy' holds infinite"),
        (
            lambda a: a.update({"cam0/xy": np.full((5, 2, 21, 2), "x")}),
            "'cam0/xy' must hold numbers",
        ),
    ],
)
def test_bad_arrays_are_refused_naming_file_and_key(tmp_path, change, message):
    arrays = good_arrays()
    change(arrays)
    path = save(tmp_path / "k.npz", **arrays)
    with pytest.raises(InputError) as error:
        load_keypoints2d(path, ["cam0", "cam1"])
    assert str(error.value).startswith(f"{path}: ")
    assert message in str(error.value)


def test_missing_and_unreadable_files_are_refused(tmp_path):
    with pytest.raises(InputError, match="keypoints file not found"):
        load_keypoints2d(tmp_path / "none.npz", ["cam0"])
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"bad\.npz: is not an \.npz file"):
        load_keypoints2d(tmp_path / "bad.npz", ["cam0"])
    np.savez(tmp_path / "pickled.npz", **{"cam0/xy": np.array([object()]), "cam0/score": [1.0]})
    with pytest.raises(InputError, match=r"pickled\.npz: 'cam0/xy' holds Python objects"):
        load_keypoints2d(tmp_path / "pickled.npz", ["cam0"])


def test_a_camera_without_detections_is_reported_not_refused(tmp_path):
    arrays = good_arrays()
    arrays["cam1/xy"][:] = np.nan
    arrays["cam1/score"][:] = 0.0
    keypoints = load_keypoints2d(save(tmp_path / "k.npz", **arrays), ["cam0", "cam1"])
    assert len(keypoints.warnings) == 1
    assert "camera 'cam1' has no detections" in keypoints.warnings[0]
    assert "k.npz" in keypoints.warnings[0]


# ---- the common timeline's length ------------------------------------------------------------


def test_frame_count_comes_from_the_reference_camera(tmp_path):
    session = load_session(write_minimal_session(tmp_path / "s", cameras=("cam0", "cam1")))
    arrays = good_arrays(frames=7)
    arrays["cam1/xy"] = np.concatenate([arrays["cam1/xy"]] * 2)
    arrays["cam1/score"] = np.concatenate([arrays["cam1/score"]] * 2)
    keypoints = load_keypoints2d(save(tmp_path / "k.npz", **arrays), ["cam0", "cam1"])
    assert common_frame_count(session, keypoints) == 7


def test_frame_count_comes_from_the_reference_video_when_there_is_one(tmp_path):
    folder = write_minimal_session(
        tmp_path / "s", cameras=("cam0", "cam1"), videos={"cam0": "cam0.mp4"}
    )
    with VideoWriter(folder / "cam0.mp4", 59.94, (64, 64), audio_rate=None) as writer:
        for _ in range(4):
            writer.write_frame(np.zeros((64, 64, 3), dtype=np.uint8))
    keypoints = load_keypoints2d(
        save(tmp_path / "k.npz", **good_arrays(frames=7)), ["cam0", "cam1"]
    )
    assert common_frame_count(load_session(folder), keypoints) == 4
