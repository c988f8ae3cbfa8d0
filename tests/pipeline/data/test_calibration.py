"""Tests for pipeline.data.calibration: geometry against OpenCV, TOML against aniposelib,
refusals."""

from __future__ import annotations

import math
import os
import warnings
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import tomli_w
from aniposelib.cameras import Camera as AniposeCamera
from aniposelib.cameras import CameraGroup, FisheyeCamera
from hypothesis import given, settings
from hypothesis import strategies as st

from pipeline.core.errors import InputError
from pipeline.data.calibration import (
    UNDISTORT_TOLERANCE_PX,
    Calibration,
    Camera,
    check_image_size,
    intrinsic_matrix,
    load_calibration,
    look_at,
    save_calibration,
)

SIZES = ((1920, 1080), (640, 360))
PIANO_TARGET = np.array([0.0, 0.3, 0.0])


# --------------------------------------------------------------------------------------------
# Realistic cameras
# --------------------------------------------------------------------------------------------


def realistic_camera(rng: np.random.Generator, name: str = "cam0") -> Camera:
    """A camera 1-2.5 m from the keyboard, above it, looking at it, with mild distortion."""
    width, height = SIZES[rng.integers(len(SIZES))]
    focal = rng.uniform(0.8, 1.2) * width
    cx = width / 2 + rng.uniform(-0.02, 0.02) * width
    cy = height / 2 + rng.uniform(-0.02, 0.02) * height
    matrix = intrinsic_matrix(focal * rng.uniform(0.99, 1.01), focal, cx, cy)
    distortions = [
        rng.uniform(-0.05, 0.05),
        rng.uniform(-0.02, 0.02),
        rng.uniform(-0.002, 0.002),
        rng.uniform(-0.002, 0.002),
        rng.uniform(-0.005, 0.005),
    ]
    azimuth = rng.uniform(0, 2 * np.pi)
    elevation = rng.uniform(0.3, 1.3)
    distance = rng.uniform(1.0, 2.5)
    center = PIANO_TARGET + distance * np.array(
        [
            np.cos(elevation) * np.cos(azimuth),
            np.cos(elevation) * np.sin(azimuth),
            np.sin(elevation),
        ]
    )
    target = PIANO_TARGET + rng.uniform(-0.2, 0.2, 3)
    rvec, tvec = look_at(center, target)
    return Camera(name, (int(width), int(height)), matrix, distortions, rvec, tvec)


def realistic_calibration(rng: np.random.Generator, count: int = 5) -> Calibration:
    return Calibration(tuple(realistic_camera(rng, f"cam{i}") for i in range(count)))


def piano_points(rng: np.random.Generator, count: int) -> np.ndarray:
    """``(count, 3)`` points around the keyboard, where the hands are, metres."""
    return PIANO_TARGET + rng.uniform([-0.7, -0.3, -0.05], [0.7, 0.3, 0.4], (count, 3))


def pixels_inside(camera: Camera, rng: np.random.Generator, count: int) -> np.ndarray:
    width, height = camera.size
    return rng.uniform([0, 0], [width - 1, height - 1], (count, 2))


seeds = st.integers(0, 2**32 - 1)
examples = settings(max_examples=40, deadline=None)


# --------------------------------------------------------------------------------------------
# Projection
# --------------------------------------------------------------------------------------------


@examples
@given(seeds)
def test_project_equals_cv2_project_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    camera = realistic_camera(rng)
    points = piano_points(rng, 200)
    expected, _ = cv2.projectPoints(
        points, camera.rvec, camera.tvec, camera.matrix, camera.distortions
    )
    np.testing.assert_allclose(camera.project(points), expected.reshape(-1, 2), rtol=0, atol=1e-9)


def test_project_batches_over_leading_dimensions() -> None:
    rng = np.random.default_rng(1)
    camera = realistic_camera(rng)
    points = piano_points(rng, 60).reshape(3, 4, 5, 3)
    projected = camera.project(points)
    assert projected.shape == (3, 4, 5, 2)
    np.testing.assert_array_equal(projected.reshape(-1, 2), camera.project(points.reshape(-1, 3)))
    np.testing.assert_array_equal(camera.project(points[1, 2, 3]), projected[1, 2, 3])


def test_points_behind_or_on_the_focal_plane_project_to_nan() -> None:
    # Identity extrinsics, so that Z = 0 is exact (OpenCV would divide by 1 there instead).
    camera = Camera(
        "c",
        (640, 360),
        intrinsic_matrix(600, 600, 320, 180),
        [0.05, 0, 0, 0, 0],
        np.zeros(3),
        np.zeros(3),
    )
    points = np.array([[0.1, 0.0, -1.0], [0.5, 0.2, 0.0], [0.0, 0.0, 1.0]])
    projected = camera.project(points)
    assert np.isnan(projected[:2]).all()
    np.testing.assert_allclose(projected[2], [320, 180], atol=1e-9)


def test_nan_propagates_without_warnings() -> None:
    camera = realistic_camera(np.random.default_rng(3))
    points = np.array([[np.nan, 0.0, 1.0], camera.center + camera.rotation_matrix[2]])
    pixels = np.array([[np.nan, 10.0], [100.0, np.nan], [200.0, 100.0]])
    with warnings.catch_warnings(), np.errstate(all="raise"):
        warnings.simplefilter("error")
        projected = camera.project(points)
        normalized = camera.undistort_points(pixels)
        undistorted = camera.undistort_pixels(pixels)
        origins, directions = camera.rays(pixels)
        all_projected = Calibration((camera,)).project(points)
    assert np.isnan(projected[0]).all() and np.isfinite(projected[1]).all()
    for result in (normalized, undistorted, origins, directions):
        assert np.isnan(result[:2]).all() and np.isfinite(result[2]).all()
    np.testing.assert_array_equal(all_projected[0], projected)


def test_derived_geometry_is_consistent() -> None:
    camera = realistic_camera(np.random.default_rng(4))
    rotation = camera.rotation_matrix
    np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(rotation) == pytest.approx(1.0)
    np.testing.assert_allclose(camera.world_to_camera(camera.center), 0.0, atol=1e-12)
    np.testing.assert_allclose(
        camera.projection_matrix, camera.matrix @ np.hstack([rotation, camera.tvec[:, None]])
    )
    with pytest.raises(ValueError):
        camera.matrix[0, 0] = 1.0  # arrays are read-only: a Camera is a value


def test_projection_matrix_maps_points_to_undistorted_pixels() -> None:
    rng = np.random.default_rng(5)
    camera = realistic_camera(rng)
    points = piano_points(rng, 100)
    homogeneous = np.hstack([points, np.ones((100, 1))]) @ camera.projection_matrix.T
    via_matrix = homogeneous[:, :2] / homogeneous[:, 2:]
    via_undistortion = camera.undistort_pixels(camera.project(points))
    np.testing.assert_allclose(via_undistortion, via_matrix, rtol=0, atol=1e-6)


# --------------------------------------------------------------------------------------------
# Undistortion and rays
# --------------------------------------------------------------------------------------------


@examples
@given(seeds)
def test_undistort_then_distort_returns_the_pixels(seed: int) -> None:
    rng = np.random.default_rng(seed)
    camera = realistic_camera(rng)
    pixels = pixels_inside(camera, rng, 200)
    normalized = camera.undistort_points(pixels)
    assert np.isfinite(normalized).all()
    np.testing.assert_allclose(camera.normalized_to_pixels(normalized), pixels, rtol=0, atol=1e-6)


@examples
@given(seeds, st.floats(0.1, 5.0))
def test_a_point_on_a_pixels_ray_projects_to_that_pixel(seed: int, distance: float) -> None:
    rng = np.random.default_rng(seed)
    camera = realistic_camera(rng)
    pixels = pixels_inside(camera, rng, 100)
    origins, directions = camera.rays(pixels)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=-1), 1.0, atol=1e-12)
    np.testing.assert_allclose(origins, np.broadcast_to(camera.center, origins.shape))
    np.testing.assert_allclose(
        camera.project(origins + distance * directions), pixels, rtol=0, atol=1e-6
    )


@examples
@given(seeds)
def test_a_projected_points_ray_passes_through_it(seed: int) -> None:
    rng = np.random.default_rng(seed)
    camera = realistic_camera(rng)
    points = piano_points(rng, 100)
    origins, directions = camera.rays(camera.project(points))
    offsets = points - origins
    along = (offsets * directions).sum(axis=-1)
    assert (along > 0).all()  # in front of the camera, not behind it
    off_ray = np.linalg.norm(offsets - along[:, None] * directions, axis=-1)
    assert off_ray.max() < 1e-9  # metres


def test_undistortion_beyond_the_invertible_region_is_nan() -> None:
    # k1 = -0.3 bends the distorted radius back after r_d = 0.70: a pixel at distorted radius 1.0
    # has no undistorted preimage, and OpenCV's last iterate would be a wrong answer.
    camera = Camera(
        "wide",
        (1920, 1080),
        intrinsic_matrix(1000, 1000, 960, 540),
        [-0.3, 0, 0, 0, 0],
        np.zeros(3),
        np.zeros(3),
    )
    normalized = camera.undistort_points(np.array([[1960.0, 540.0], [1560.0, 540.0]]))
    assert np.isnan(normalized[0]).all()
    round_trip = camera.normalized_to_pixels(normalized[1])
    assert np.abs(round_trip - [1560.0, 540.0]).max() < UNDISTORT_TOLERANCE_PX


# --------------------------------------------------------------------------------------------
# look_at, Camera validation
# --------------------------------------------------------------------------------------------


def test_look_at_puts_the_target_on_the_principal_point_upright() -> None:
    center, target = np.array([0.2, -1.5, 1.0]), np.array([0.0, 0.3, 0.0])
    rvec, tvec = look_at(center, target)
    camera = Camera(
        "c", (640, 360), intrinsic_matrix(600, 600, 320, 180), [0.05, 0, 0, 0, 0], rvec, tvec
    )
    np.testing.assert_allclose(camera.center, center, atol=1e-12)
    np.testing.assert_allclose(camera.project(target), [320, 180], atol=1e-9)
    above = camera.project(target + np.array([0, 0, 0.1]))
    right = camera.project(target + np.array([0.1, 0, 0]))
    assert above[1] < 180  # world up is image up (smaller row)
    assert right[0] > 320  # looking along +y, world +x is image right


def test_look_at_refuses_degenerate_views() -> None:
    with pytest.raises(ValueError, match="coincide"):
        look_at([0, 0, 1], [0, 0, 1])
    with pytest.raises(ValueError, match="parallel"):
        look_at([0, 0, 2], [0, 0, 0])


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"matrix": [[1000, 5, 960], [0, 1000, 540], [0, 0, 1]]}, "pinhole"),
        ({"matrix": np.eye(2)}, "shape"),
        ({"distortions": [0, 0, 0, 0]}, "shape"),
        ({"rvec": [np.nan, 0, 0]}, "finite"),
        ({"size": (1920, 0)}, "size"),
        ({"name": ""}, "name"),
        ({"extra": {"matrix": 1}}, "clash"),
    ],
)
def test_camera_refuses_invalid_values(change: dict[str, Any], message: str) -> None:
    fields = {
        "name": "c",
        "size": (1920, 1080),
        "matrix": intrinsic_matrix(1000, 1000, 960, 540),
        "distortions": np.zeros(5),
        "rvec": np.zeros(3),
        "tvec": np.zeros(3),
    }
    with pytest.raises(ValueError, match=message):
        Camera(**(fields | change))


# --------------------------------------------------------------------------------------------
# Calibration container
# --------------------------------------------------------------------------------------------


def test_calibration_lookup_projection_and_selection() -> None:
    rng = np.random.default_rng(6)
    calibration = realistic_calibration(rng, 4)
    assert calibration.names == ("cam0", "cam1", "cam2", "cam3") and len(calibration) == 4
    assert calibration["cam2"] is calibration.cameras[2] and calibration.index("cam2") == 2
    assert "cam3" in calibration and "cam9" not in calibration
    with pytest.raises(KeyError, match="cam9"):
        calibration["cam9"]
    assert calibration.projection_matrices().shape == (4, 3, 4)
    assert calibration.extrinsic_matrices().shape == (4, 3, 4)
    np.testing.assert_allclose(calibration.centers()[1], calibration["cam1"].center)

    points = piano_points(rng, 12).reshape(3, 4, 3)
    projected = calibration.project(points)
    assert projected.shape == (4, 3, 4, 2)
    np.testing.assert_array_equal(projected[3], calibration["cam3"].project(points))

    subset = calibration.subset(["cam3", "cam1"])
    assert subset.names == ("cam3", "cam1") and subset.ignored_cameras == ("cam0", "cam2")
    reordered = calibration.ordered(["cam1", "cam0", "cam3", "cam2"])
    assert reordered.names == ("cam1", "cam0", "cam3", "cam2")
    with pytest.raises(InputError, match="does not list: cam2"):
        calibration.ordered(["cam1", "cam0", "cam3"])
    with pytest.raises(InputError, match="no camera named 'cam7'"):
        calibration.subset(["cam0", "cam7"])
    with pytest.raises(ValueError, match="unique"):
        Calibration((calibration["cam0"], calibration["cam0"]))


# --------------------------------------------------------------------------------------------
# TOML: our own round trip
# --------------------------------------------------------------------------------------------


def test_save_then_load_gives_identical_cameras(tmp_path: Path) -> None:
    rng = np.random.default_rng(7)
    cameras = list(realistic_calibration(rng, 3))
    cameras[1] = Camera(
        cameras[1].name,
        cameras[1].size,
        cameras[1].matrix,
        cameras[1].distortions,
        cameras[1].rvec,
        cameras[1].tvec,
        extra={"fisheye": False, "notes": {"lens": "35mm"}},
    )
    original = Calibration(tuple(cameras), metadata={"adjusted": True, "error": 0.31})
    path = tmp_path / "calibration.toml"
    save_calibration(path, original)
    loaded = load_calibration(path)
    assert loaded.names == original.names and loaded.path == os.fspath(path)
    assert loaded.metadata == {"adjusted": True, "error": 0.31}
    for ours, theirs in zip(original, loaded, strict=True):
        assert ours.size == theirs.size and ours.extra == theirs.extra
        for key in ("matrix", "distortions", "rvec", "tvec"):
            np.testing.assert_array_equal(getattr(ours, key), getattr(theirs, key))  # bit-exact


def test_save_is_atomic_and_replaces(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    path.write_text("old")
    save_calibration(path, realistic_calibration(np.random.default_rng(8), 2))
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.toml"]
    assert load_calibration(path).names == ("cam0", "cam1")


def test_cameras_are_matched_by_name_not_table_order(tmp_path: Path) -> None:
    calibration = realistic_calibration(np.random.default_rng(9), 4)
    path = tmp_path / "calibration.toml"
    save_calibration(path, calibration.ordered(["cam2", "cam0", "cam3", "cam1"]))
    session = ["cam0", "cam1", "cam2", "cam3"]
    loaded = load_calibration(path, session)
    assert loaded.names == tuple(session)
    for name in session:
        np.testing.assert_array_equal(loaded[name].tvec, calibration[name].tvec)


def test_extra_cameras_are_ignored_and_reported_or_refused(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    save_calibration(path, realistic_calibration(np.random.default_rng(10), 4))
    loaded = load_calibration(path, ["cam1", "cam3"])
    assert loaded.names == ("cam1", "cam3") and loaded.ignored_cameras == ("cam0", "cam2")
    with pytest.raises(InputError, match="does not list: cam0, cam2"):
        load_calibration(path, ["cam1", "cam3"], allow_extra=False)


def test_a_session_camera_missing_from_the_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    save_calibration(path, realistic_calibration(np.random.default_rng(11), 4))
    with pytest.raises(InputError) as caught:
        load_calibration(path, ["cam0", "cam1", "cam2", "cam3", "cam4"])
    assert str(caught.value) == (
        f"{path}: calibration has no camera named 'cam4' (it has cam0, cam1, cam2, cam3)"
    )


def test_check_image_size_names_the_video_and_the_calibration() -> None:
    camera = realistic_camera(np.random.default_rng(12), "cam1")
    width, height = camera.size
    check_image_size(camera, width, height, "videos/cam1.mp4")
    with pytest.raises(InputError) as caught:
        check_image_size(camera, width // 2, height // 2, "videos/cam1.mp4", "calibration.toml")
    assert str(caught.value) == (
        f"videos/cam1.mp4: frames are {width // 2}x{height // 2} but camera 'cam1' in "
        f"calibration.toml was calibrated for {width}x{height}"
    )


# --------------------------------------------------------------------------------------------
# TOML: aniposelib both ways
# --------------------------------------------------------------------------------------------


def anipose_group(rng: np.random.Generator, count: int) -> CameraGroup:
    cameras = []
    for index in range(count):
        ours = realistic_camera(rng, f"cam{index}")
        cameras.append(
            AniposeCamera(
                matrix=ours.matrix.copy(),
                dist=ours.distortions.copy(),
                size=list(ours.size),
                rvec=ours.rvec.copy(),
                tvec=ours.tvec.copy(),
                name=ours.name,
            )
        )
    return CameraGroup(cameras, metadata={"adjusted": True, "error": 0.42})


def test_aniposelib_loads_ours_and_projects_identically(tmp_path: Path) -> None:
    rng = np.random.default_rng(13)
    calibration = realistic_calibration(rng, 5)
    path = tmp_path / "calibration.toml"
    save_calibration(path, calibration)
    group = CameraGroup.load(os.fspath(path))
    assert group.get_names() == list(calibration.names)
    points = piano_points(rng, 1000)
    difference = np.abs(group.project(points) - calibration.project(points))
    assert difference.max() < 1e-6


def test_we_load_aniposelib_files_and_project_identically(tmp_path: Path) -> None:
    rng = np.random.default_rng(14)
    # Twelve cameras: aniposelib sorts its tables as text (cam_10 before cam_2); names still match.
    group = anipose_group(rng, 12)
    path = tmp_path / "calibration.toml"
    group.dump(os.fspath(path))
    session = [f"cam{index}" for index in (11, 3, 0, 7, 1, 2, 4, 5, 6, 8, 9, 10)]
    calibration = load_calibration(path, session)
    assert calibration.names == tuple(session)
    assert calibration.metadata == {"adjusted": True, "error": 0.42}
    points = piano_points(rng, 1000)
    theirs = group.project(points)
    for index, name in enumerate(session):
        theirs_index = group.get_names().index(name)
        difference = np.abs(theirs[theirs_index] - calibration.project(points)[index])
        assert difference.max() < 1e-6


def test_aniposelib_resized_cameras_load_with_integer_sizes(tmp_path: Path) -> None:
    group = anipose_group(np.random.default_rng(15), 2)
    group.resize_cameras(0.5)  # writes sizes as floats such as 960.0
    path = tmp_path / "calibration.toml"
    group.dump(os.fspath(path))
    sizes = [camera.size for camera in load_calibration(path)]
    assert sizes == [(int(w), int(h)) for w, h in (cam.get_size() for cam in group.cameras)]


def test_aniposelib_fisheye_cameras_are_refused(tmp_path: Path) -> None:
    group = CameraGroup(
        [
            FisheyeCamera(
                matrix=intrinsic_matrix(800, 800, 320, 180),
                dist=np.zeros(4),
                size=[640, 360],
                name="fish",
            )
        ]
    )
    path = tmp_path / "calibration.toml"
    group.dump(os.fspath(path))
    with pytest.raises(InputError, match=r"cam_0 \(name 'fish'\): fisheye cameras are not"):
        load_calibration(path)


# --------------------------------------------------------------------------------------------
# Refusals of bad files
# --------------------------------------------------------------------------------------------


def good_table(name: str = "cam2") -> dict[str, Any]:
    return {
        "name": name,
        "size": [1920, 1080],
        "matrix": [[1800.0, 0.0, 960.0], [0.0, 1800.0, 540.0], [0.0, 0.0, 1.0]],
        "distortions": [-0.03, 0.01, 0.0, 0.0, 0.0],
        "rotation": [0.1, 0.2, 0.3],
        "translation": [0.0, 0.2, 1.5],
    }


def with_value(key: str, value: Any) -> dict[str, Any]:
    table = good_table()
    table[key] = value
    return table


def without(key: str) -> dict[str, Any]:
    table = good_table()
    del table[key]
    return table


def write_tables(path: Path, tables: dict[str, Any]) -> Path:
    path.write_text(tomli_w.dumps(tables))
    return path


BAD_TABLES = [
    (without("matrix"), "cam_2 (name 'cam2'): missing key 'matrix'"),
    (without("name"), "cam_2: missing key 'name'"),
    (with_value("name", 3), "cam_2: name must be a non-empty string"),
    (with_value("matrix", [[1.0, 0.0], [0.0, 1.0]]), "cam_2 (name 'cam2'): matrix must be 3x3"),
    (with_value("matrix", [[1800, 0, 960], [0, 1800, 540], [0, 0, "1"]]), "matrix must be 3x3"),
    (with_value("matrix", [[0.0, 0, 960], [0, 1800, 540], [0, 0, 1]]), "matrix is singular"),
    (with_value("matrix", [[1800.0, 0, 960], [0, -1800, 540], [0, 0, 1]]), "positive focal"),
    (with_value("matrix", [[1800.0, 3, 960], [0, 1800, 540], [0, 0, 1]]), "pinhole model"),
    (with_value("matrix", [[1800.0, 0, 960], [0, 1800, 540], [0, 0, 2]]), "pinhole model"),
    (
        with_value("matrix", [[1800.0, 0, 960], [0, 1800, 540], [0, 0, math.nan]]),
        "matrix must be finite",
    ),
    (with_value("distortions", [0.0, 0.0, 0.0, 0.0]), "distortions must be 5 numbers"),
    (with_value("rotation", [0.0, math.inf, 0.0]), "cam_2 (name 'cam2'): rotation must be finite"),
    (with_value("translation", [0.0, 0.0]), "translation must be 3 numbers"),
    (with_value("translation", [0.0, math.nan, 1.0]), "translation must be finite"),
    (with_value("size", [1920, 1080, 3]), "size must be [width, height]"),
    (with_value("size", [1920, -1080]), "size must be [width, height]"),
    (with_value("size", [1920.5, 1080]), "size must be [width, height]"),
    (with_value("size", [True, 1080]), "size must be [width, height]"),
    (with_value("fisheye", True), "fisheye cameras are not supported"),
]


@pytest.mark.parametrize(("table", "message"), BAD_TABLES)
def test_bad_camera_tables_are_refused_naming_table_and_key(
    tmp_path: Path, table: dict[str, Any], message: str
) -> None:
    path = write_tables(
        tmp_path / "calibration.toml",
        {"cam_0": good_table("cam0"), "cam_1": good_table("cam1"), "cam_2": table},
    )
    with pytest.raises(InputError) as caught:
        load_calibration(path)
    assert str(caught.value).startswith(f"{path}: ")
    assert message in str(caught.value)
    assert "\n" not in str(caught.value)


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "calibration file not found"),
        (b'[cam_0]\nname = "cam0"\nsize = [1920,\n', "not valid TOML: "),
        (b"\xff\xfe[cam_0]", "not UTF-8"),
        (b"", "no camera tables"),
        (b"[metadata]\nadjusted = true\n", "no camera tables"),
        (b"version = 2\n", "'version' is not a table"),
        (b"metadata = 3\n", "'metadata' must be a table"),
    ],
)
def test_bad_files_are_refused_in_one_line(
    tmp_path: Path, content: bytes | None, message: str
) -> None:
    path = tmp_path / "calibration.toml"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError) as caught:
        load_calibration(path)
    assert str(caught.value).startswith(f"{path}: ") and message in str(caught.value)
    assert "\n" not in str(caught.value)


def test_invalid_toml_reports_where(tmp_path: Path) -> None:
    path = tmp_path / "calibration.toml"
    path.write_text("[cam_0]\nname = cam0\n")
    with pytest.raises(InputError, match=r"not valid TOML: .*\(at line 2, column 8\)$"):
        load_calibration(path)


def test_a_folder_is_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="is a folder"):
        load_calibration(tmp_path)


def test_duplicate_names_are_refused(tmp_path: Path) -> None:
    path = write_tables(
        tmp_path / "calibration.toml", {"cam_0": good_table("cam0"), "cam_1": good_table("cam0")}
    )
    with pytest.raises(InputError, match="several cameras named cam0"):
        load_calibration(path)
