"""The fit stage: shape from segment lengths, poses by Levenberg-Marquardt in the 27-DoF space,
missing data, confidence, the stage's reading and writing."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from scipy.interpolate import CubicSpline

from pipeline.core.errors import InputError
from pipeline.core.hand_dofs import clamp_to_limits, dof_limits, within_limits
from pipeline.core.hand_model import HandModel
from pipeline.core.metrics import mpjpe_mm
from pipeline.core.progress import Cancelled, Progress
from pipeline.reconstruction.fitting import (
    FIT_ARRAYS,
    SEGMENTS,
    FitOptions,
    FitResult,
    confident_frames,
    dof_jacobian,
    fit_shape,
    initial_dofs,
    measured_segment_lengths,
    model_segment_lengths,
    run_fit,
    write_fit,
)
from pipeline.stages import STAGES

DOUBLE = torch.float64
SIDES = ("left", "right")
#: Shape coefficients that move a joint enough to be measured from segment lengths (5, girth,
#: and 8, palm thickness, move none; 4, knuckle arch, barely changes a length).
MEASURABLE = [0, 1, 2, 3, 6, 7, 9]


@pytest.fixture(scope="module")
def models() -> tuple[HandModel, HandModel]:
    return HandModel("left", dtype=DOUBLE), HandModel("right", dtype=DOUBLE)


def _random_betas(rng: np.random.Generator) -> np.ndarray:
    return np.clip(rng.normal(0.0, 0.8, 10), -2.0, 2.0)


def _random_motion(rng: np.random.Generator, frames: int, keys: int = 5) -> np.ndarray:
    """``(frames, 2, 27)`` smooth random in-limit DoFs: a spline through random key poses."""
    lower, upper = (t.numpy()[6:] for t in dof_limits(DOUBLE))
    middle, half = (lower + upper) / 2, (upper - lower) / 2
    poses = np.zeros((keys, 2, 27))
    poses[..., 6:] = middle + 0.7 * half * rng.uniform(-1, 1, (keys, 2, 21))
    poses[..., 3:6] = rng.uniform(-0.5, 0.5, (keys, 2, 3))
    poses[..., :3] = rng.uniform(-0.2, 0.2, (keys, 2, 3)) + [0.0, 0.15, 0.08]
    poses[:, 0, 0] -= 0.25  # the left hand to the left
    poses[:, 1, 0] += 0.25
    spline = CubicSpline(np.linspace(0, frames - 1, keys), poses, axis=0)
    dofs = spline(np.arange(frames))
    return clamp_to_limits(torch.as_tensor(dofs)).numpy()


def _joints(models, dofs: np.ndarray, betas: np.ndarray) -> np.ndarray:
    """``(F, 2, 21, 3)`` joints of ``dofs`` ``(F, 2, 27)`` and ``betas`` ``(2, 10)``."""
    with torch.no_grad():
        return np.stack(
            [
                models[h]
                .forward_dofs(torch.as_tensor(dofs[:, h]), torch.as_tensor(betas[h]))
                .joints21.numpy()
                for h in range(2)
            ],
            axis=1,
        )


@pytest.fixture(scope="module")
def motion(models):
    """A known two-hand motion: ``(dofs, betas, joints)``."""
    rng = np.random.default_rng(11)
    betas = np.stack([_random_betas(rng)] * 2)
    dofs = _random_motion(rng, 60)
    return dofs, betas, _joints(models, dofs, betas)


@pytest.fixture(scope="module")
def clean_fit(motion) -> FitResult:
    return run_fit(motion[2])


# ------------------------------------------------------------------------------ pieces


@pytest.mark.parametrize("side", SIDES)
def test_analytic_jacobian_matches_autograd(side):
    model = HandModel(side, dtype=DOUBLE)
    generator = torch.Generator().manual_seed(3)
    dofs = clamp_to_limits(torch.randn(5, 27, generator=generator, dtype=DOUBLE) * 0.6)
    betas = torch.randn(10, generator=generator, dtype=DOUBLE)
    out = model.forward_dofs(dofs, betas)
    fast = dof_jacobian(model, dofs, out.joints21, out.rotations16)

    def joints(d: torch.Tensor) -> torch.Tensor:
        return model.forward_dofs(d[None], betas).joints21[0]

    naive = torch.stack([torch.autograd.functional.jacobian(joints, d) for d in dofs])
    assert fast.shape == (5, 21, 3, 27)
    assert torch.allclose(fast, naive, atol=1e-10)


def test_segments_are_rigid_in_every_pose(models, motion):
    _, betas, joints = motion
    lengths = measured_segment_lengths(joints, np.ones((len(joints), 2), dtype=bool))
    for hand in range(2):
        rest = model_segment_lengths(models[hand], torch.as_tensor(betas[hand])).numpy()
        assert np.allclose(lengths[hand], rest, atol=1e-9)
        pairs = np.array(SEGMENTS)
        per_frame = np.linalg.norm(
            joints[:, hand, pairs[:, 1]] - joints[:, hand, pairs[:, 0]], axis=-1
        )
        assert np.ptp(per_frame, axis=0).max() < 1e-9


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shape_is_recovered_from_segment_lengths(models, seed):
    rng = np.random.default_rng(seed)
    betas = _random_betas(rng)
    rest = model_segment_lengths(models[1], torch.as_tensor(betas)).numpy()
    estimate = fit_shape(np.stack([rest, rest]), models)
    assert estimate.shape == (2, 10) and np.array_equal(estimate[0], estimate[1])
    assert np.abs(estimate[0, MEASURABLE] - betas[MEASURABLE]).max() < 0.1
    fitted = model_segment_lengths(models[1], torch.as_tensor(estimate[1])).numpy()
    assert np.abs(fitted - rest).max() < 5e-5  # the prior's pull: under 0.05 mm


def test_shape_per_hand(models):
    rng = np.random.default_rng(5)
    betas = np.stack([_random_betas(rng), _random_betas(rng)])
    lengths = np.stack(
        [model_segment_lengths(models[h], torch.as_tensor(betas[h])).numpy() for h in range(2)]
    )
    estimate = fit_shape(lengths, models, shared=False)
    assert np.abs(estimate[:, MEASURABLE] - betas[:, MEASURABLE]).max() < 0.1
    # A hand never seen whole gets the mean shape.
    lengths[0] = np.nan
    alone = fit_shape(lengths, models, shared=False)
    assert np.array_equal(alone[0], np.zeros(10))
    assert np.allclose(fit_shape(lengths, models)[0], alone[1], atol=1e-6)


def test_run_fit_recovers_the_shape_from_joints(motion, clean_fit):
    _, betas, _ = motion
    assert np.abs(clean_fit.betas[:, MEASURABLE] - betas[:, MEASURABLE]).max() < 0.1
    assert clean_fit.shape_frames == (60, 60)


def test_confident_frames():
    xyz = np.zeros((4, 2, 21, 3))
    xyz[1, 0, 5] = np.nan
    confidence = np.ones((4, 2, 21))
    confidence[2, 1, 3] = 0.2
    assert confident_frames(xyz).tolist() == [[1, 1], [0, 1], [1, 1], [1, 1]]
    assert confident_frames(xyz, confidence).tolist() == [[1, 1], [0, 1], [1, 0], [1, 1]]


def test_warm_start_is_close(models, motion):
    dofs, betas, joints = motion
    for hand in range(2):
        start, palm_seen = initial_dofs(joints[:, hand], models[hand], betas[hand])
        assert palm_seen.all()
        assert np.allclose(start[:, :6], dofs[:, hand, :6], atol=1e-6)  # Kabsch is exact
        guess = _joints(models, np.stack([start, start], axis=1), betas)[:, hand]
        assert mpjpe_mm(guess, joints[:, hand]) < 10.0


# ------------------------------------------------------------------------------ the pose fit


def test_noiseless_joints_are_reproduced(motion, clean_fit):
    joints = motion[2]
    result = clean_fit
    assert result.fitted.all()
    assert mpjpe_mm(result.joints, joints) < 1.0
    assert np.nanmax(result.residual_mm) < 2.0
    assert bool(within_limits(torch.as_tensor(result.dofs, dtype=DOUBLE)).all())


def test_outputs_are_consistent_mano_parameters(models, clean_fit):
    result = clean_fit
    assert result.joints.shape == (60, 2, 21, 3) and result.joints.dtype == np.float32
    assert result.global_orient.shape == (60, 2, 3)
    assert result.pose.shape == (60, 2, 45)
    assert result.transl.shape == (60, 2, 3)
    assert result.betas.shape == (2, 10) and result.dofs.shape == (60, 2, 27)
    for hand in range(2):
        with torch.no_grad():
            again = models[hand](
                result.global_orient[:, hand],
                result.pose[:, hand],
                result.betas[hand],
                result.transl[:, hand],
            ).joints21.numpy()
        assert np.abs(again - result.joints[:, hand]).max() < 1e-5


def test_noise_is_reduced_by_the_model(motion):
    _, _, joints = motion
    rng = np.random.default_rng(6)
    noisy = joints + rng.normal(0.0, 0.0015, joints.shape)
    result = run_fit(noisy)
    assert mpjpe_mm(result.joints, joints) < 0.8 * mpjpe_mm(noisy, joints)


def test_missing_joints_and_frames(motion):
    _, _, joints = motion
    rng = np.random.default_rng(7)
    xyz = joints.copy()
    xyz[rng.random(xyz.shape[:3]) < 0.15] = np.nan
    xyz[20:26, 0] = np.nan  # 6 frames without the left hand: interpolated
    xyz[30:50, 1] = np.nan  # 20 frames without the right hand: too long, left empty
    xyz[55:, 1, :, :] = np.nan  # the last frames: never extrapolated
    result = run_fit(xyz, options=FitOptions(max_gap_frames=12))
    assert not result.fitted[20:26, 0].any() and result.fitted[:20, 0].all()
    assert np.isfinite(result.joints[20:26, 0]).all()
    assert np.isnan(result.joints[30:50, 1]).all() and np.isnan(result.pose[30:50, 1]).all()
    assert np.isnan(result.joints[55:, 1]).all() and np.isnan(result.transl[55:, 1]).all()
    assert np.isfinite(result.joints[:30, 1]).all()
    # Every joint the fit shows, missing from its input or not, is close to the truth.
    assert mpjpe_mm(result.joints[result.fitted], joints[result.fitted]) < 1.5
    assert mpjpe_mm(result.joints[20:26, 0], joints[20:26, 0]) < 10.0


def test_a_hand_never_seen_is_all_nan(motion):
    xyz = motion[2].copy()
    xyz[:, 0] = np.nan
    result = run_fit(xyz)
    assert np.isnan(result.joints[:, 0]).all() and not result.fitted[:, 0].any()
    assert result.fitted[:, 1].all()
    assert np.isfinite(result.betas).all()


def test_confidence_zero_ignores_a_corrupted_joint(motion):
    _, _, joints = motion
    xyz = joints.copy()
    corrupted = np.arange(2, 60, 6)
    xyz[corrupted, 1, 8] += 0.03  # the right index tip, 3 cm off in every sixth frame
    confidence = np.ones(xyz.shape[:3])
    confidence[corrupted, 1, 8] = 0.0
    plain = run_fit(xyz)
    weighted = run_fit(xyz, confidence=confidence)

    def tip_error_mm(result):
        return mpjpe_mm(result.joints[corrupted, 1, 8], joints[corrupted, 1, 8])

    assert tip_error_mm(weighted) < 2.0
    assert tip_error_mm(plain) > 5.0


def test_bridged_joints_count_little(tmp_path, motion):
    _, _, joints = motion
    xyz = joints.copy()
    xyz[10:16, 0, 10] += 0.02  # a poor bridge of the left middle PIP
    bridged = np.zeros(xyz.shape[:3], dtype=bool)
    bridged[10:16, 0, 10] = True
    plain = run_fit(xyz)
    trusting_less = run_fit(xyz, bridged=bridged)
    pip = (slice(10, 16), 0, 10)
    assert mpjpe_mm(trusting_less.joints[pip], joints[pip]) < 3.0
    assert mpjpe_mm(plain.joints[pip], joints[pip]) > 8.0
    # From a session, the mask comes with filtered.npz.
    root = _session(tmp_path)
    path = STAGES["filter"].result_path(root)
    path.parent.mkdir()
    np.savez(path, xyz=xyz.astype(np.float32), bridged=bridged)
    from_session = run_fit(root)
    assert mpjpe_mm(from_session.joints[pip], joints[pip]) < 3.0
    np.savez(path, xyz=xyz.astype(np.float32), bridged=bridged[:5])
    with pytest.raises(InputError, match="'bridged' must have shape"):
        run_fit(root)


def test_temporal_term_smooths(motion):
    _, _, joints = motion
    rng = np.random.default_rng(8)
    noisy = joints + rng.normal(0.0, 0.002, joints.shape)
    loose = run_fit(noisy, options=FitOptions(temporal_weight=0.0))
    smooth = run_fit(noisy, options=FitOptions(temporal_weight=30.0))

    def jerk(result):
        return np.abs(np.diff(result.dofs[:, :, 6:], n=2, axis=0)).mean()

    assert jerk(smooth) < 0.7 * jerk(loose)


def test_bad_input_is_refused(motion):
    with pytest.raises(ValueError, match=r"\(F, 2, 21, 3\)"):
        run_fit(np.zeros((5, 21, 3)))
    with pytest.raises(ValueError, match="confidence"):
        run_fit(motion[2], confidence=np.ones((3, 2, 21)))
    bad = motion[2].copy()
    bad[0, 0, 0, 0] = np.inf
    with pytest.raises(ValueError, match="infinite"):
        run_fit(bad)


def test_progress_and_cancellation(motion):
    reports = []
    run_fit(motion[2][:10], progress=Progress(lambda f, m: reports.append((f, m))))
    fractions = [f for f, _ in reports]
    assert fractions[-1] == 1.0 and fractions == sorted(fractions) and len(reports) > 3

    seen = []

    def cancel_later(fraction, message):
        seen.append(fraction)
        if len(seen) == 3:
            progress.cancel()

    progress = Progress(cancel_later)
    with pytest.raises(Cancelled):
        run_fit(motion[2][:10], progress=progress)


# ------------------------------------------------------------------------------ the stage


def _session(tmp_path):
    root = tmp_path / "session"
    root.mkdir()
    data = {
        "format": "furelise-session",
        "version": 1,
        "fps": 59.94,
        "cameras": ["cam0"],
        "videos": {},
        "midi": "performance.mid",
        "calibration": "calibration.toml",
        "sync": {"camera_offsets": {"cam0": 0.0}, "midi_offset_s": 0.0},
    }
    (root / "session.json").write_text(json.dumps(data), encoding="utf-8")
    return root


def test_stage_reads_filtered_and_writes_fit(tmp_path, motion, clean_fit):
    root = _session(tmp_path)
    with pytest.raises(InputError, match=r"filtered\.npz: does not exist"):
        run_fit(root)
    filtered = STAGES["filter"].result_path(root)
    filtered.parent.mkdir()
    np.savez(filtered, xyz=motion[2][:20].astype(np.float32))
    result = run_fit(root)
    assert result.joints.shape == (20, 2, 21, 3)
    assert result.parameters == FitOptions().as_dict()
    assert result.summary_lines()
    assert not STAGES["fit"].result_path(root).exists()  # computing writes nothing
    written = write_fit(root, result)
    assert written == STAGES["fit"].result_path(root)
    with np.load(written) as data:
        assert set(data.files) == {*FIT_ARRAYS, "fitted"}
        for key in FIT_ARRAYS:
            assert data[key].dtype == np.float32
            assert np.array_equal(data[key], getattr(result, key), equal_nan=True)
        assert data["fitted"].dtype == bool and data["fitted"].shape == (20, 2)
        assert data["betas"].shape == (2, 10)
