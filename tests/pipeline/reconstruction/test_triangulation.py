"""Triangulation: DLT, RANSAC over views, overrides, the written file, a synthetic session."""

from __future__ import annotations

import itertools
import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from pipeline.core.errors import InputError
from pipeline.core.progress import Cancelled, Progress
from pipeline.data.capture import load_capture
from pipeline.data.keypoints2d import load_keypoints2d
from pipeline.data.session import load_session
from pipeline.reconstruction.triangulation import (
    _CLEAR_AGREEMENT,
    DEFAULT_SCORE_WIDENING,
    DetectionOverrides,
    _Rig,
    auto_threshold_px,
    overrides_from_entries,
    overrides_from_session,
    run_triangulation,
    triangulate,
    write_keypoints3d,
)
from pipeline.synthetic.cameras import synthetic_calibration
from pipeline.synthetic.demo import DemoOptions, write_demo_session

CAMERAS = 5


@pytest.fixture(scope="module")
def calibration():
    return synthetic_calibration(CAMERAS, (640, 360), seed=2)


def random_joints(frames: int, seed: int = 0) -> np.ndarray:
    """(F, 2, 21, 3) hand-sized clouds of joints (metres) scattered over the playing area, the
    right hand 12-30 cm right of the left as at a piano."""
    rng = np.random.default_rng(seed)
    centres = rng.normal([0.0, 0.05, 0.06], [0.15, 0.04, 0.02], (frames, 2, 1, 3))
    centres[:, 1, :, 0] = centres[:, 0, :, 0] + rng.uniform(0.12, 0.3, (frames, 1))
    return centres + np.clip(rng.normal(0.0, 0.03, (frames, 2, 21, 3)), -0.07, 0.07)


def detections(calibration, joints, noise_px=0.0, seed=0):
    """(C, F, 2, 21, 2) projections with Gaussian noise, and scores of 0.9."""
    rng = np.random.default_rng(seed)
    xy = calibration.project(joints) + rng.normal(0.0, noise_px, (CAMERAS, *joints.shape[:-1], 2))
    return xy, np.full(xy.shape[:-1], 0.9)


# ---- geometry --------------------------------------------------------------------------------


def test_dlt_is_exact_on_noiseless_projections(calibration):
    joints = random_joints(40)
    xy, score = detections(calibration, joints)
    result = triangulate(xy, score, calibration)
    np.testing.assert_allclose(result.xyz, joints, atol=2e-6)  # float32 rounding
    assert result.inliers.all()
    assert np.nanmax(result.reproj_error) < 2e-3
    assert result.xyz.shape == (40, 2, 21, 3)
    assert result.inliers.shape == result.reproj_error.shape == (CAMERAS, 40, 2, 21)


def test_newton_undistortion_matches_opencv_across_the_image(calibration):
    columns, rows = np.meshgrid(np.linspace(0, 639, 40), np.linspace(0, 359, 30))
    pixels = np.stack([columns.ravel(), rows.ravel()], axis=-1)
    x, y, _ = _Rig(calibration).undistort(
        np.broadcast_to(pixels[:, 0], (CAMERAS, len(pixels))),
        np.broadcast_to(pixels[:, 1], (CAMERAS, len(pixels))),
    )
    for c, camera in enumerate(calibration):
        expected = camera.undistort_points(pixels)
        focal = camera.matrix[0, 0]
        np.testing.assert_allclose(x[c] * focal, expected[:, 0] * focal, atol=2e-3)
        np.testing.assert_allclose(y[c] * focal, expected[:, 1] * focal, atol=2e-3)


def test_noise_is_averaged_over_the_views(calibration):
    joints = random_joints(200)
    xy, score = detections(calibration, joints, noise_px=1.0)
    result = triangulate(xy, score, calibration, threshold_px=6.0)
    error = np.linalg.norm(result.xyz - joints, axis=-1)
    assert result.inliers.mean() > 0.999
    # 1 px at about 1 m with a 550 px focal length is 1.7 mm per view.
    assert 0.3e-3 < np.median(error) < 1.7e-3


def test_ransac_rejects_a_planted_gross_outlier(calibration):
    joints = random_joints(30)
    xy, score = detections(calibration, joints, noise_px=0.3)
    rng = np.random.default_rng(1)
    planted = np.zeros(score.shape, dtype=bool)
    for f, h, j in itertools.product(range(30), range(2), range(21)):
        camera = rng.integers(CAMERAS)
        planted[camera, f, h, j] = True
        angle = rng.uniform(0, 2 * np.pi)
        xy[camera, f, h, j] += 25.0 * np.array([np.cos(angle), np.sin(angle)])
    score[planted] = 0.95  # confident outliers
    result = triangulate(xy, score, calibration, threshold_px=4.0)
    assert not result.inliers[planted].any()
    assert result.inliers[~planted].all()
    assert np.linalg.norm(result.xyz - joints, axis=-1).max() < 3e-3
    assert result.reproj_error[planted].min() > 15.0


def test_a_joint_given_to_the_other_hand_in_two_of_four_views_is_untangled(calibration):
    joints = random_joints(1, seed=1)
    joints[0, 1] = joints[0, 0] + [0.12, 0.0, 0.0]  # hands side by side: within reach
    xy, score = detections(calibration, joints, noise_px=0.2, seed=1)
    xy[4] = np.nan  # four views
    xy[[0, 1], 0, 0, 6] = xy[[0, 1], 0, 1, 6]  # cameras 0 and 1 give joint 6 of hand 1 to hand 0
    xy[2, 0, 0, 6] += [1.5, -1.0]  # the right views agree a little less than the swapped ones
    xy[3, 0, 0, 6] += [-1.0, 1.5]
    result = triangulate(xy, score, calibration, threshold_px=4.0)
    np.testing.assert_array_equal(result.inliers[:4, 0, 0, 6], [False, False, True, True])
    assert np.linalg.norm(result.xyz[0, 0, 6] - joints[0, 0, 6]) < 8e-3
    assert result.inliers[:4, 0, 1, 6].all()
    np.testing.assert_allclose(result.xyz[0, 1, 6], joints[0, 1, 6], atol=1e-3)


def test_two_agreeing_wrong_views_out_of_the_hands_reach_lose(calibration):
    joints = random_joints(1, seed=3)
    xy, score = detections(calibration, joints, noise_px=0.2)
    xy[4] = np.nan
    elsewhere = joints[0, 0, 6] + [0.3, 0.1, 0.0]  # 30 cm off: consistent in cameras 0 and 1
    xy[[0, 1], 0, 0, 6] = calibration.project(elsewhere)[[0, 1]]
    result = triangulate(xy, score, calibration, threshold_px=4.0)
    np.testing.assert_allclose(result.xyz[0, 0, 6], joints[0, 0, 6], atol=2e-3)
    assert not result.inliers[[0, 1], 0, 0, 6].any()


def swapped_hands(xy, score, views_frames):
    """``xy``, ``score`` with the two hands' detections exchanged at ``(camera, frame)`` pairs."""
    xy, score = xy.copy(), score.copy()
    for camera, frame in views_frames:
        xy[camera, frame] = xy[camera, frame, ::-1].copy()
        score[camera, frame] = score[camera, frame, ::-1].copy()
    return xy, score


def playing_hands(frames: int, seed: int = 0) -> np.ndarray:
    """(F, 2, 21, 3) two hand-sized clouds of joints side by side over the keys, moving along
    the keyboard by up to 2 cm a frame (a fast leap)."""
    rng = np.random.default_rng(seed)
    shape = np.clip(rng.normal(0.0, 0.03, (1, 2, 21, 3)), -0.07, 0.07)
    track = np.cumsum(rng.uniform(-0.02, 0.02, (frames, 1, 1, 1)), axis=0)
    place = np.array([[-0.12, 0.05, 0.06], [0.12, 0.05, 0.06]])[None, :, None]
    return shape + place + track * [1.0, 0.0, 0.0] + rng.normal(0, 0.002, (frames, 2, 21, 3))


def test_whole_hand_swaps_are_swapped_back_and_counted(calibration):
    frames = 60
    joints = playing_hands(frames, seed=4)
    xy, score = detections(calibration, joints, noise_px=0.5, seed=4)
    rng = np.random.default_rng(4)
    # Every frame one or two cameras swap their labels; in some frames the other hand is
    # missing in that camera, so the swapped hand is alone.
    swaps = {(int(c), f) for f in range(frames) for c in rng.choice(CAMERAS, 1 + f % 2, False)}
    xy, score = swapped_hands(xy, score, swaps)
    alone = [(c, f) for c, f in sorted(swaps) if f % 5 == 0]
    for camera, frame in alone:
        xy[camera, frame, 1] = np.nan
        score[camera, frame, 1] = 0.0
    result = triangulate(xy, score, calibration, threshold_px=4.0)

    assert np.linalg.norm(result.xyz - joints, axis=-1).max() < 3e-3
    assert result.detection_hands is not None
    for camera, frame in swaps:
        expected = [1, 0] if (camera, frame) not in alone else [1, 1]  # the absent one its own
        assert result.detection_hands[camera, frame].tolist() == expected, (camera, frame)
        present = np.isfinite(xy[camera, frame, :, :, 0])
        assert result.inliers[camera, frame][present].all()  # used, not thrown away
    unswapped = np.ones((CAMERAS, frames), dtype=bool)
    unswapped[tuple(np.array(sorted(swaps)).T)] = False
    assert (result.detection_hands[unswapped] == [0, 1]).all()
    assert sum(result.summary["hand_swaps"].values()) == len(swaps)


def test_one_hand_found_twice_is_set_aside(calibration):
    joints = playing_hands(10, seed=5)
    xy, score = detections(calibration, joints, noise_px=0.5, seed=5)
    xy[2, 3, 1] = xy[2, 3, 0] + 0.7  # camera 2 labels a second copy of the left hand "right"
    result = triangulate(xy, score, calibration, threshold_px=4.0)
    assert result.detection_hands[2, 3].tolist() == [0, -1]
    assert result.summary["hands_found_twice"][calibration.names[2]] == 1
    assert np.linalg.norm(result.xyz - joints, axis=-1).max() < 3e-3
    assert result.inliers[2, 3, 0].all() and not result.inliers[2, 3, 1].any()


def test_overrides_keep_a_camera_frames_labels(calibration):
    joints = playing_hands(4, seed=6)
    xy, score = detections(calibration, joints, noise_px=0.5, seed=6)
    xy, score = swapped_hands(xy, score, [(1, 2)])
    overrides = DetectionOverrides.none(CAMERAS, 4)
    overrides.force_out[1, 2, 0, 0] = True  # a person judged one of its detections
    result = triangulate(xy, score, calibration, threshold_px=4.0, overrides=overrides)
    assert result.detection_hands is None
    assert not result.inliers[1, 2].any()


def test_unswapped_detections_keep_no_detection_hands(calibration, tmp_path):
    joints = random_joints(20, seed=7)
    result = triangulate(*detections(calibration, joints, noise_px=0.5), calibration)
    assert result.detection_hands is None
    assert set(result.summary["hand_swaps"].values()) == {0}


def test_thresholds_widen_for_unsure_detections(calibration):
    joints = random_joints(1)
    xy, score = detections(calibration, joints)
    xy[0, 0, 0, 0] += [6.0, 0.0]  # 6 px off in camera 0, over a 4 px threshold
    score[0, 0, 0, 0] = 0.2  # 4 * (1 + 0.8) = 7.2 px for this one
    widened = triangulate(xy, score, calibration, threshold_px=4.0)
    plain = triangulate(xy, score, calibration, threshold_px=4.0, score_widening=0.0)
    assert widened.inliers[0, 0, 0, 0] and not plain.inliers[0, 0, 0, 0]
    assert widened.inliers.sum() == plain.inliers.sum() + 1
    # Its weight (0.2^2 against 0.9^2) keeps the point close to the other views' answer.
    assert np.linalg.norm(widened.xyz[0, 0, 0] - joints[0, 0, 0]) < 1e-3


def test_timing_uncertainty_widens_the_threshold_and_lowers_the_weight(calibration):
    joints = random_joints(1)
    xy, score = detections(calibration, joints)
    xy[0, 0, 0, 0] += [8.0, 0.0]
    uncertainty = np.zeros(score.shape)
    uncertainty[0, 0, 0, 0] = 8.0  # sqrt((4 * 1.1)^2 + 8^2) = 9.1 px; weight times 16 / 80
    plain = triangulate(xy, score, calibration, threshold_px=4.0)
    late = triangulate(xy, score, calibration, threshold_px=4.0, uncertainty_px=uncertainty)
    assert not plain.inliers[0, 0, 0, 0]
    assert late.inliers[0, 0, 0, 0]
    # Used, but with a small weight: the point stays close to the other views' answer.
    assert np.linalg.norm(late.xyz[0, 0, 0] - joints[0, 0, 0]) < 1.5e-3


def test_min_views(calibration):
    joints = random_joints(3)
    xy, score = detections(calibration, joints)
    xy[2:, 0] = np.nan  # frame 0: only cameras 0 and 1
    xy[1:, 1] = np.nan  # frame 1: only camera 0
    two = triangulate(xy, score, calibration)
    three = triangulate(xy, score, calibration, min_views=3)
    assert np.isfinite(two.xyz[0]).all() and np.isnan(two.xyz[1]).all()
    assert np.isnan(three.xyz[:2]).all() and np.isfinite(three.xyz[2]).all()
    assert not three.inliers[:, :2].any()
    # Errors are measured wherever there is a detection and a point, NaN elsewhere.
    assert np.isfinite(two.reproj_error[:2, 0]).all() and np.isnan(two.reproj_error[2:, 0]).all()
    assert np.isnan(two.reproj_error[:, 1]).all()
    with pytest.raises(ValueError, match="min_views"):
        triangulate(xy, score, calibration, min_views=1)


def test_zero_scores_are_no_detections(calibration):
    joints = random_joints(2)
    xy, score = detections(calibration, joints)
    score[:, 0] = 0.0
    result = triangulate(xy, score, calibration)
    assert np.isnan(result.xyz[0]).all() and np.isnan(result.reproj_error[:, 0]).all()
    assert result.summary["detections"] == CAMERAS * 42
    assert result.summary["joints_triangulated"] == 0.5


def test_overrides_out_and_in(calibration):
    joints = random_joints(2)
    xy, score = detections(calibration, joints, noise_px=0.2)
    xy[3, 1, 0, 5] += [30.0, 0.0]  # a gross error RANSAC rejects
    overrides = DetectionOverrides.none(CAMERAS, 2)
    overrides.force_out[1, 0, 1, 7] = True  # a good detection the user distrusts
    overrides.force_in[3, 1, 0, 5] = True  # the outlier, forced in
    plain = triangulate(xy, score, calibration, threshold_px=4.0)
    result = triangulate(xy, score, calibration, threshold_px=4.0, overrides=overrides)
    assert plain.inliers[1, 0, 1, 7] and not plain.inliers[3, 1, 0, 5]
    assert not result.inliers[1, 0, 1, 7]
    assert np.isfinite(result.reproj_error[1, 0, 1, 7])  # still measured
    assert result.inliers[:, 1, 0, 5].all()
    moved = np.linalg.norm(result.xyz[1, 0, 5] - plain.xyz[1, 0, 5])
    assert moved > 1e-3  # the forced-in outlier pulls the point
    unchanged = np.ones((2, 2, 21), dtype=bool)
    unchanged[0, 1, 7] = unchanged[1, 0, 5] = False
    np.testing.assert_array_equal(result.xyz[unchanged], plain.xyz[unchanged])


def test_override_entries_and_their_errors(tmp_path):
    cameras = ["cam0", "cam1"]
    overrides, warnings = overrides_from_entries(
        [
            ("cam1", 3, 0, 4, "in"),
            ("cam0", 1, 1, 20, "out"),
            ("cam1", 3, 0, 4, "out"),
            ("cam0", 99, 0, 0, "in"),
        ],
        cameras,
        10,
    )
    assert overrides.force_out[1, 3, 0, 4] and not overrides.force_in[1, 3, 0, 4]  # later wins
    assert overrides.force_out[0, 1, 1, 20]
    assert overrides.force_in.sum() == 0 and overrides.force_out.sum() == 2
    assert len(warnings) == 1 and "frame 99" in warnings[0]
    for entry, message in [
        (("cam9", 1, 0, 0, "in"), "names a camera that is not in the session"),
        (("cam0", 1.5, 0, 0, "in"), "frame must be a whole number"),
        (("cam0", 1, 2, 0, "in"), "hand must lie in 0..1"),
        (("cam0", 1, 0, 21, "in"), "joint must lie in 0..20"),
        (("cam0", 1, 0, 0, "maybe"), 'the verdict must be "in" or "out"'),
        (("cam0", 1, 0), "must be [camera, frame, hand, joint"),
    ]:
        with pytest.raises(InputError) as error:
            overrides_from_entries([entry], cameras, 10, source=tmp_path / "session.json")
        assert str(error.value).startswith(f"{tmp_path / 'session.json'}: override 0")
        assert message in str(error.value)


def test_overrides_are_read_from_the_session(tmp_path):
    from tests.sessions import write_minimal_session

    folder = write_minimal_session(
        tmp_path / "s",
        cameras=("cam0", "cam1"),
        overrides={"cam1": [[10, 1, 8, "in"], [11, 0, 0, "out"]]},
    )
    overrides, warnings = overrides_from_session(load_session(folder), 20)
    assert overrides.force_in[1, 10, 1, 8] and overrides.force_out[1, 11, 0, 0]
    assert overrides.force_in.sum() + overrides.force_out.sum() == 2 and warnings == []
    data = json.loads((folder / "session.json").read_text())
    data["overrides"] = {"cam1": [[10, 1, 8, "perhaps"]]}
    (folder / "session.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"session\.json: override 0"):
        overrides_from_session(load_session(folder), 20)
    data["overrides"] = [1, 2]
    (folder / "session.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match="'overrides' must map camera names"):
        overrides_from_session(load_session(folder), 20)


def test_threshold_defaults_scale_with_the_image():
    np.testing.assert_allclose(auto_threshold_px([1920, 640, 3840]), [10.5, 3.5, 21.0])


def test_cancelling_stops_the_work(calibration):
    joints = random_joints(400)
    xy, score = detections(calibration, joints)
    progress = Progress()
    progress.cancel()
    with pytest.raises(Cancelled):
        triangulate(xy, score, calibration, progress=progress)


# ---- the vectorized solver against a plain one ------------------------------------------------


def naive_triangulation(
    xy,
    score,
    calibration,
    threshold_px,
    min_views=2,
    score_power=2.0,
    widening=DEFAULT_SCORE_WIDENING,
):
    """One point at a time, the module docstring's algorithm with plain float64 tools: OpenCV's
    undistortion, finite-difference lens Jacobians, ``numpy.linalg.lstsq`` and loops."""
    cameras, frames = xy.shape[:2]
    out_xyz = np.full((frames, 2, 21, 3), np.nan)
    out_inliers = np.zeros((cameras, frames, 2, 21), dtype=bool)
    for f, h, j in itertools.product(range(frames), range(2), range(21)):
        views = []
        for c, camera in enumerate(calibration):
            pixel, s = xy[c, f, h, j], score[c, f, h, j]
            if np.isfinite(pixel).all() and s > 0:
                normalized = camera.undistort_points(pixel)
                views.append((c, camera, normalized, lens_scale(camera, normalized), s))
        point, inliers = naive_point(views, threshold_px, widening, score_power)
        if point is None or len(inliers) < min_views:
            continue
        out_xyz[f, h, j] = point
        out_inliers[list(inliers), f, h, j] = True
    return out_xyz, out_inliers


def lens_scale(camera, normalized, step=1e-6):
    """sqrt(det) of d(pixels)/d(normalized) over sqrt(fx fy), by central differences."""
    columns = [
        (camera.normalized_to_pixels(normalized + d) - camera.normalized_to_pixels(normalized - d))
        / (2 * step)
        for d in (np.array([step, 0.0]), np.array([0.0, step]))
    ]
    jacobian = np.stack(columns, axis=-1)
    return np.sqrt(abs(np.linalg.det(jacobian)) / (camera.matrix[0, 0] * camera.matrix[1, 1]))


def naive_point(views, threshold_px, widening, score_power):
    if len(views) < 2:
        return None, []
    limit = {c: threshold_px * (1 + widening * (1 - s)) for c, _, _, _, s in views}
    weight = {c: s**score_power for c, _, _, _, s in views}
    point = naive_fit(views, weight, None)
    point = naive_fit(views, weight, point)
    errors = naive_errors(views, point)
    if all(errors[c] < _CLEAR_AGREEMENT * limit[c] for c in errors):
        return point, set(errors)
    best, best_key = None, -np.inf
    for first, second in itertools.combinations(views, 2):
        hypothesis = naive_fit([first, second], {first[0]: 1.0, second[0]: 1.0}, None)
        errors = naive_errors(views, hypothesis)
        inliers = [c for c in errors if errors[c] < limit[c]]
        key = len(inliers) * (CAMERAS + 1) - sum((errors[c] / limit[c]) ** 2 for c in inliers)
        if key > best_key:
            best, best_key = hypothesis, key
    if best is None:
        return None, []
    point = best
    inliers = {c for c, e in naive_errors(views, point).items() if e < limit[c]}
    for _ in range(2):
        point = naive_fit([v for v in views if v[0] in inliers], weight, point)
        if point is None:
            return None, []
        inliers = {c for c, e in naive_errors(views, point).items() if e < limit[c]}
    return point, inliers


def naive_fit(views, weight, previous):
    """Weighted DLT in pixel units: rows s f (u r3 - r1) X = -s f (u t3 - t1), per view."""
    rows, rhs = [], []
    for c, camera, (u, v), scale, _ in views:
        r, t = camera.rotation_matrix, camera.tvec
        factor = np.sqrt(weight[c]) * scale
        if previous is not None:
            factor /= (r @ previous + t)[2]
        for coordinate, axis, focal in ((u, 0, camera.matrix[0, 0]), (v, 1, camera.matrix[1, 1])):
            rows.append(factor * focal * (coordinate * r[2] - r[axis]))
            rhs.append(-factor * focal * (coordinate * t[2] - t[axis]))
    if len(rows) < 4:
        return None
    solution, _, rank, _ = np.linalg.lstsq(np.array(rows), np.array(rhs), rcond=None)
    return solution if rank == 3 else None


def naive_errors(views, point):
    """Pixel error of each view's detection against ``point``, by the lens' local scale."""
    errors = {}
    for c, camera, normalized, scale, _ in views:
        in_camera = camera.rotation_matrix @ point + camera.tvec
        offset = (normalized - in_camera[:2] / in_camera[2]) * scale * camera.matrix[[0, 1], [0, 1]]
        errors[c] = np.hypot(*offset) if in_camera[2] > 0 else np.inf
    return errors


def test_vectorized_solver_matches_the_naive_twin(calibration):
    joints = random_joints(8, seed=4)
    xy, score = detections(calibration, joints, noise_px=0.8, seed=4)
    rng = np.random.default_rng(5)
    score[:] = rng.uniform(0.2, 1.0, score.shape)
    outliers = rng.random(score.shape) < 0.12
    xy[outliers] += rng.uniform(-30, 30, (outliers.sum(), 2))
    xy[rng.random(score.shape) < 0.15] = np.nan
    xyz, inliers = naive_triangulation(xy, score, calibration, threshold_px=4.0)
    result = triangulate(xy, score, calibration, threshold_px=4.0)
    assert np.isnan(xyz).any() and (~inliers[outliers]).mean() > 0.8  # the data is not trivial
    np.testing.assert_array_equal(result.inliers, inliers)
    np.testing.assert_array_equal(np.isnan(result.xyz), np.isnan(xyz))
    np.testing.assert_allclose(result.xyz, xyz, atol=2e-5, equal_nan=True)
    detected = np.isfinite(xy).all(axis=-1) & np.isfinite(xyz).all(axis=-1)[None]
    projected = calibration.project(xyz)
    expected = np.linalg.norm(projected - xy, axis=-1)
    np.testing.assert_allclose(result.reproj_error[detected], expected[detected], atol=2e-3)


# ---- the stage on a synthetic session --------------------------------------------------------


def write_small_demo(folder, **options):
    # One torch thread: on a busy machine the pose solver's threads otherwise spin against each
    # other and the generator takes ten times longer.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        write_demo_session(folder, DemoOptions(seconds=3.0, video=False, seed=0, **options))
    finally:
        torch.set_num_threads(threads)
    return folder


@pytest.fixture(scope="module")
def demo_session(tmp_path_factory):
    return write_small_demo(tmp_path_factory.mktemp("triangulation") / "demo")


@pytest.fixture(scope="module")
def noisy_demo_session(tmp_path_factory):
    """Twice the detector noise and 8% outliers (the issue's noisy setting)."""
    folder = tmp_path_factory.mktemp("triangulation") / "noisy"
    return write_small_demo(folder, noise_px=4.0, outlier_rate=0.08)


def planted_on_timeline(folder, session, frames):
    """(C, F, 2, 21) planted outliers at the common frames: video frame round(f + offset)."""
    outliers = np.load(folder / "ground_truth" / "outliers.npz")
    planted = np.zeros((len(session.cameras), frames, 2, 21), dtype=bool)
    for c, camera in enumerate(session.cameras):
        video = np.floor(np.arange(frames) + session.sync.camera_offsets[camera] + 0.5).astype(int)
        inside = (video >= 0) & (video < len(outliers[camera]))
        planted[c, inside] = outliers[camera][video[inside]]
    return planted


@pytest.mark.parametrize(
    ("session_fixture", "max_mpjpe_mm"), [("demo_session", 5.0), ("noisy_demo_session", 8.0)]
)
def test_synthetic_session_meets_the_targets(request, session_fixture, max_mpjpe_mm):
    folder = request.getfixturevalue(session_fixture)
    capture = load_capture(folder)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    result = run_triangulation(capture, keypoints)
    truth = np.load(folder / "ground_truth" / "joints3d.npz")["xyz"]
    assert result.xyz.shape == truth.shape
    frames = truth.shape[0]
    planted = planted_on_timeline(folder, capture.session, frames)
    detected = _detected_on_timeline(capture, keypoints, frames)
    recall = (~result.inliers[planted & detected]).mean()
    kept = result.inliers[~planted & detected].mean()
    mpjpe_mm = np.nanmean(np.linalg.norm(result.xyz - truth, axis=-1)) * 1000
    assert (planted & detected).sum() > 300
    assert recall >= 0.95
    assert kept >= 0.98
    assert mpjpe_mm <= max_mpjpe_mm
    assert result.summary["joints_triangulated"] > 0.99


def _detected_on_timeline(capture, keypoints, frames):
    from pipeline.data.keypoints2d import keypoints_on_common_timeline

    xy, score, _ = keypoints_on_common_timeline(
        keypoints, capture.session.cameras, capture.session.sync.camera_offsets, frames
    )
    return np.isfinite(xy).all(axis=-1) & (score > 0)


def test_the_session_overrides_are_respected(demo_session, tmp_path):
    capture = load_capture(demo_session)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    plain = run_triangulation(capture, keypoints)
    rejected = np.argwhere(~plain.inliers & np.isfinite(plain.reproj_error))[0]
    accepted = np.argwhere(plain.inliers)[0]
    overrides: dict[str, list] = {}
    for (camera, *where), verdict in ((rejected, "in"), (accepted, "out")):
        overrides.setdefault(capture.session.cameras[camera], []).append(
            [int(v) for v in where] + [verdict]
        )
    capture.session.extra["overrides"] = overrides
    result = run_triangulation(capture, keypoints)
    assert result.inliers[tuple(rejected)] and not result.inliers[tuple(accepted)]


def test_writes_the_contract_file(demo_session, tmp_path):
    capture = load_capture(demo_session)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    result = run_triangulation(capture, keypoints)
    path = write_keypoints3d(tmp_path, result)
    assert path == tmp_path / "results" / "keypoints3d.npz"
    with np.load(path) as saved:
        assert {"inliers", "reproj_error", "xyz"} <= set(saved.files)  # the contract's keys
        frames = result.xyz.shape[0]
        assert saved["xyz"].dtype == np.float32 and saved["xyz"].shape == (frames, 2, 21, 3)
        assert saved["inliers"].dtype == bool
        assert saved["inliers"].shape == (CAMERAS, frames, 2, 21)
        assert saved["reproj_error"].dtype == np.float32
        assert saved["reproj_error"].shape == (CAMERAS, frames, 2, 21)
        np.testing.assert_array_equal(saved["inliers"], result.inliers)
        np.testing.assert_array_equal(saved["xyz"], result.xyz)
    assert [p.name for p in (tmp_path / "results").iterdir()] == ["keypoints3d.npz"]


def test_keypoints3d_reads_back_with_its_thresholds(small_synthetic_session, tmp_path):
    import shutil

    from pipeline.data.capture import load_capture
    from pipeline.data.keypoints2d import load_keypoints2d
    from pipeline.reconstruction.triangulation import (
        read_keypoints3d,
        run_triangulation,
        write_keypoints3d,
    )

    folder = tmp_path / "s"
    shutil.copytree(small_synthetic_session, folder)
    capture = load_capture(folder)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    result = run_triangulation(capture, keypoints)
    write_keypoints3d(folder, result)
    back = read_keypoints3d(folder, capture.calibration)
    np.testing.assert_array_equal(back.inliers, result.inliers)
    np.testing.assert_allclose(back.xyz, result.xyz, equal_nan=True)
    np.testing.assert_allclose(back.threshold_px, result.threshold_px)
    if result.detection_hands is None:
        assert back.detection_hands is None
    else:
        np.testing.assert_array_equal(back.detection_hands, result.detection_hands)

    source = np.tile(np.array([0, 1], np.int8), (*result.inliers.shape[:2], 1))
    source[0, 3] = (1, 0)
    write_keypoints3d(folder, replace(result, detection_hands=source))
    back = read_keypoints3d(folder, capture.calibration)
    np.testing.assert_array_equal(back.detection_hands, source)


def test_retriangulating_a_frame_follows_a_new_override(small_synthetic_session):
    from pipeline.data.capture import load_capture
    from pipeline.data.keypoints2d import load_keypoints2d
    from pipeline.reconstruction.triangulation import (
        DetectionOverrides,
        common_timeline_detections,
        retriangulate_frames,
        run_triangulation,
    )

    capture = load_capture(small_synthetic_session)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    result = run_triangulation(capture, keypoints)
    detections = common_timeline_detections(capture, keypoints)
    c, f, h, j = np.argwhere(result.inliers)[len(np.argwhere(result.inliers)) // 2]
    overrides = DetectionOverrides.none(*result.inliers.shape[:2])
    overrides.force_out[c, f, h, j] = True
    again = retriangulate_frames(result, detections, capture.calibration, [f], overrides)
    assert not again.inliers[c, f, h, j]
    moved = np.linalg.norm(again.xyz[f, h, j] - result.xyz[f, h, j])
    assert 0 < moved < 0.01  # one view fewer: the point moves, a little
    others = np.ones(result.inliers.shape[1], bool)
    others[f] = False
    np.testing.assert_array_equal(again.inliers[:, others], result.inliers[:, others])
    # forcing it back in restores the original inlier set of that joint
    overrides.force_out[c, f, h, j] = False
    overrides.force_in[c, f, h, j] = True
    back = retriangulate_frames(again, detections, capture.calibration, [f], overrides)
    assert back.inliers[c, f, h, j]


def test_moving_one_offset_samples_that_camera_again_as_a_whole_sampling_would(
    small_synthetic_session,
):
    from pipeline.data.capture import load_capture
    from pipeline.data.keypoints2d import load_keypoints2d
    from pipeline.reconstruction.triangulation import common_timeline_detections

    capture = load_capture(small_synthetic_session)
    keypoints = load_keypoints2d(capture.session.keypoints2d_path, capture.session.cameras)
    before = common_timeline_detections(capture, keypoints)
    assert common_timeline_detections(capture, keypoints, before) is before  # nothing moved
    kept_xy = before.xy.copy()
    moved = capture.session.cameras[1]
    capture.session.sync.camera_offsets[moved] += 0.4
    patched = common_timeline_detections(capture, keypoints, before)
    whole = common_timeline_detections(capture, keypoints)
    for name in ("xy", "score", "uncertainty_px"):
        np.testing.assert_array_equal(getattr(patched, name), getattr(whole, name))
    assert (
        patched.offsets == whole.offsets and patched.offsets[moved] == before.offsets[moved] + 0.4
    )
    np.testing.assert_array_equal(before.xy, kept_xy)  # the earlier sampling is left as it was
    assert not np.array_equal(patched.xy[1], before.xy[1], equal_nan=True)
