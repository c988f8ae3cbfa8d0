"""The fitted hands' meshes, posed a chunk of frames at a time for the 3D view."""

from __future__ import annotations

import numpy as np
import pytest

from app import hand_meshes
from app.hand_meshes import FittedHandMeshes
from pipeline.core.hand_model import HandModel
from pipeline.stages import STAGES

TIPS = [4, 8, 12, 16, 20]


@pytest.fixture(scope="module")
def fit_path(processed_synthetic_session):
    return STAGES["ik"].result_path(processed_synthetic_session)


def test_the_meshes_wear_the_fitted_joints(fit_path):
    meshes = FittedHandMeshes.from_result(fit_path)
    with np.load(fit_path) as fit:
        joints, fitted = fit["joints"], fit["fitted"]
    tip_ids = HandModel("right").params.tip_vertex_ids
    assert meshes.shape == (len(joints), 2, HandModel("right").num_verts, 3)
    for frame in (0, 40, len(joints) - 1):
        verts = meshes[frame]
        for hand in range(2):
            if fitted[frame, hand]:
                # The model's fingertips are mesh vertices: the mesh ends where the fit's tips are.
                tips = joints[frame, hand, TIPS]
                np.testing.assert_allclose(verts[hand, tip_ids], tips, atol=1e-5)


def test_a_hand_not_fitted_has_no_mesh(fit_path, tmp_path):
    path = tmp_path / "fit.npz"
    with np.load(fit_path) as fit:
        arrays = {key: fit[key] for key in fit.files}
    arrays["fitted"] = arrays["fitted"].copy()
    arrays["fitted"][5, 1] = False
    arrays["pose"] = arrays["pose"].copy()
    arrays["pose"][6, 0] = np.nan  # a NaN parameter counts as not fitted
    np.savez(path, **arrays)
    meshes = FittedHandMeshes.from_result(path)
    assert np.isnan(meshes[5][1]).all() and np.isfinite(meshes[5][0]).all()
    assert np.isnan(meshes[6][0]).all() and np.isfinite(meshes[6][1]).all()


def test_only_a_few_chunks_are_kept(fit_path, monkeypatch):
    monkeypatch.setattr(hand_meshes, "CACHED_CHUNKS", 2)
    meshes = FittedHandMeshes.from_result(fit_path)
    for frame in range(0, len(meshes), hand_meshes.CHUNK_FRAMES):
        meshes[frame]
    assert len(meshes._chunks) == 2
    with pytest.raises(IndexError):
        meshes[len(meshes)]


def test_a_fit_without_its_parameters_is_refused(fit_path, tmp_path):
    path = tmp_path / "fit.npz"
    with np.load(fit_path) as fit:
        np.savez(path, joints=fit["joints"], pose=fit["pose"][:, :, :40])
    with pytest.raises(KeyError):
        FittedHandMeshes.from_result(path)
    with np.load(fit_path) as fit:
        arrays = {key: fit[key] for key in fit.files}
    arrays["betas"] = arrays["betas"][:1]
    np.savez(path, **arrays)
    with pytest.raises(ValueError, match="betas"):
        FittedHandMeshes.from_result(path)


def test_joints_fitted_with_another_model_are_told_apart(fit_path):
    meshes = FittedHandMeshes.from_result(fit_path)
    with np.load(fit_path) as fit:
        joints = fit["joints"]
    assert meshes.tip_error_m(joints) < 1e-4
    assert meshes.tip_error_m(joints + [0.0, 0.0, 0.01]) == pytest.approx(0.01, abs=1e-4)
