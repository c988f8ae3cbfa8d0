"""The inspector's list of rejected and overridden detections, and the counts made from it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.reconstruction.inspection import (
    DetectionRows,
    Override,
    list_detections,
    rejections_per_bin,
    rejections_per_frame,
)


def arrays(seed: int, cameras: int = 3, frames: int = 40) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    shape = (cameras, frames, 2, 21)
    detected = rng.random(shape) < 0.9
    return {
        "detected": detected,
        "inliers": detected & (rng.random(shape) < 0.8),
        "reproj_error": np.where(detected, rng.gamma(1.5, 6.0, shape), np.nan),
        "score": np.where(detected, rng.random(shape), 0.0),
        "forced_in": rng.random(shape) < 0.02,
        "forced_out": rng.random(shape) < 0.02,
    }


def test_lists_rejected_and_overridden_detections_in_canonical_order():
    data = arrays(0)
    rows = list_detections(**data)
    detected, inliers = data["detected"], data["inliers"]
    forced_in, forced_out = detected & data["forced_in"], detected & data["forced_out"]
    listed = detected & (~inliers | forced_in | forced_out)
    assert len(rows) == np.count_nonzero(listed)
    keys = np.stack([rows.frame, rows.camera, rows.hand, rows.joint], axis=1)
    assert [tuple(k) for k in keys] == sorted(tuple(k) for k in keys)
    where = (rows.camera, rows.frame, rows.hand, rows.joint)
    assert listed[where].all()
    np.testing.assert_array_equal(rows.rejected, (~inliers & ~forced_out)[where])
    expected_override = np.where(forced_out[where], 2, np.where(forced_in[where], 1, 0))
    np.testing.assert_array_equal(rows.override, expected_override)
    assert rows.count(Override.FORCED_OUT) == np.count_nonzero(forced_out)
    rejected = detected & ~inliers & ~forced_out
    np.testing.assert_array_equal(rows.rejected_per_camera(), rejected.sum(axis=(1, 2, 3)))
    np.testing.assert_allclose(
        rows.shares(), rejected.sum(axis=(1, 2, 3)) / detected.sum(axis=(1, 2, 3))
    )


def test_replacing_frames_equals_listing_everything_again():
    before = arrays(1)
    after = {name: value.copy() for name, value in before.items()}
    frames = [0, 7, 8, 39]
    fresh = arrays(2)
    for name in ("inliers", "reproj_error", "forced_in", "forced_out"):  # verdicts, not detections
        after[name][:, frames] = fresh[name][:, frames]
    cut = {name: value[:, frames] for name, value in after.items()}
    patched = list_detections(**before).replace_frames(frames, list_detections(**cut))
    whole = list_detections(**after)
    for field in dataclasses.fields(DetectionRows):
        np.testing.assert_array_equal(getattr(patched, field.name), getattr(whole, field.name))


@pytest.mark.parametrize("by_joint", [False, True])
def test_rejections_per_bin_and_per_frame_count_the_rejected_ones(by_joint):
    data = arrays(3)
    rows = list_detections(**data)
    rejected = data["detected"] & ~data["inliers"] & ~(data["detected"] & data["forced_out"])
    starts = np.array([0, 10, 25])
    counts = rejections_per_bin(rows, starts, by_joint)
    groups = 21 if by_joint else 6
    assert counts.shape == (3, 2, groups, 3)
    assert counts.sum() == np.count_nonzero(rejected)
    joint = 8 if by_joint else 2  # the index finger's tip, or the index finger's four joints
    naive = rejected[1, 10:25, 0, 8] if by_joint else rejected[1, 10:25, 0, 5:9].sum(axis=-1)
    assert counts[1, 0, joint, 1] == naive.sum()
    per_frame = rejections_per_frame(rows, 1, 0, joint, by_joint, range(10, 25))
    np.testing.assert_array_equal(per_frame, naive)


def test_an_empty_list_has_the_cameras_and_no_rows():
    rows = DetectionRows.empty(cameras=4, frame_count=0)
    assert len(rows) == 0 and rows.camera_count == 4
    assert np.isnan(rows.shares()).all()
    assert rejections_per_bin(rows, np.array([0]), by_joint=False).shape == (4, 2, 6, 1)


def test_rows_by_error_put_the_worst_first_and_the_missing_last():
    data = arrays(4)
    data["reproj_error"][:, :5] = 7.0  # ties
    data["reproj_error"][:, 30:] = np.nan  # detections never triangulated
    rows = list_detections(**data)
    order = rows.by_error(descending=True)
    error = rows.error[order]
    finite = np.isfinite(error)
    count = int(finite.sum())
    assert 0 < count < len(rows) and finite[:count].all()  # those without an error last
    assert (np.diff(error[finite]) <= 0).all()
    tied = order[error == 7.0]
    assert (np.diff(tied) > 0).all()  # ties in canonical order
    np.testing.assert_array_equal(rows.with_worst_first().worst_first, order)
    assert (np.diff(rows.error[rows.by_error(descending=False)][: finite.sum()]) >= 0).all()
