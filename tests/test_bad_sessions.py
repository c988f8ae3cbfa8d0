"""Sessions whose parts disagree, through ``main.py process``: one line and exit 2, or a stage that
completes and says what is wrong. Nothing is written half."""

from __future__ import annotations

import shutil

import numpy as np

from pipeline.data.calibration import load_calibration, save_calibration
from pipeline.data.video import VideoReader, VideoWriter
from pipeline.stages import STAGES
from tests.test_cli import assert_one_line_error, run_main


def _copy(session, tmp_path):
    folder = tmp_path / "session"
    shutil.copytree(session, folder, ignore=shutil.ignore_patterns("results"))
    return folder


def _rewrite_keypoints(folder, change) -> None:
    path = folder / "keypoints2d.npz"
    with np.load(path) as saved:
        arrays = {key: saved[key].copy() for key in saved.files}
    change(arrays)
    np.savez(path, **arrays)


def test_keypoints_without_a_camera_of_the_session(small_synthetic_session, tmp_path):
    folder = _copy(small_synthetic_session, tmp_path)
    _rewrite_keypoints(folder, lambda a: [a.pop(k) for k in ("cam3/xy", "cam3/score")])
    result = run_main("process", str(folder), "--stages", "triangulate")
    assert_one_line_error(result, "keypoints2d.npz", "cam3")
    assert not STAGES["triangulate"].result_path(folder).exists()


def test_keypoints_of_another_shape(small_synthetic_session, tmp_path):
    folder = _copy(small_synthetic_session, tmp_path)
    _rewrite_keypoints(folder, lambda a: a.update({"cam1/xy": a["cam1/xy"][..., :20, :]}))
    result = run_main("process", str(folder))
    assert_one_line_error(result, "keypoints2d.npz", "cam1")
    # Refused before any stage: not even sync, which does not read the keypoints, wrote a file.
    assert not (folder / "results").exists()


def test_a_calibration_without_the_sessions_cameras(small_synthetic_session, tmp_path):
    folder = _copy(small_synthetic_session, tmp_path)
    calibration = load_calibration(folder / "calibration.toml")
    save_calibration(folder / "calibration.toml", calibration.subset(calibration.names[:3]))
    result = run_main("process", str(folder))
    assert_one_line_error(result, "calibration.toml", "cam3")
    assert not (folder / "results").exists()


def test_a_camera_with_no_detection_at_all_is_reported(small_synthetic_session, tmp_path):
    folder = _copy(small_synthetic_session, tmp_path)

    def blank(arrays):
        arrays["cam2/xy"][:] = np.nan
        arrays["cam2/score"][:] = 0.0

    _rewrite_keypoints(folder, blank)
    result = run_main("process", str(folder), "--stages", "triangulate")
    assert result.returncode == 0, result.stderr
    assert "camera 'cam2' has no detections at all" in result.stderr
    assert STAGES["triangulate"].result_path(folder).is_file()


def _cut_video(path, frames: int) -> None:
    with VideoReader(path) as reader:
        info = reader.info
        cut = path.with_name("cut.mp4")
        with VideoWriter(cut, info.frame_rate, info.size, audio_rate=None) as writer:
            for i in range(frames):
                writer.write_frame(reader.frame(i))
    cut.replace(path)


def test_a_video_shorter_than_its_keypoints_is_reported(small_video_session, tmp_path):
    folder = _copy(small_video_session, tmp_path)
    _cut_video(folder / "videos" / "cam1.mp4", 30)
    # Never synced: triangulating its zero offsets is refused unless they are kept on purpose.
    refused = run_main("process", str(folder), "--stages", "triangulate")
    assert refused.returncode == 2 and "was never synced" in refused.stderr
    result = run_main("process", str(folder), "--stages", "triangulate", "--keep-sync")
    assert result.returncode == 0, result.stderr
    assert "cam1.mp4: 30 frames, but keypoints2d.npz has" in result.stderr
    assert "detections after that are not used" in result.stderr
    with np.load(STAGES["triangulate"].result_path(folder)) as saved:
        assert np.isfinite(saved["xyz"]).any()


def test_a_video_of_another_size_than_its_calibration(small_video_session, tmp_path):
    folder = _copy(small_video_session, tmp_path)
    calibration = load_calibration(folder / "calibration.toml")
    cameras = [
        camera if camera.name != "cam2" else _resized(camera) for camera in calibration.cameras
    ]
    save_calibration(folder / "calibration.toml", type(calibration)(tuple(cameras)))
    result = run_main("process", str(folder), "--stages", "triangulate")
    assert_one_line_error(result, "cam2.mp4", "does not belong to this video")
    assert not STAGES["triangulate"].result_path(folder).exists()


def _resized(camera):
    import dataclasses

    width, height = camera.size
    return dataclasses.replace(camera, size=(width * 2, height * 2))
