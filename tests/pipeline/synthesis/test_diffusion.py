"""The diffusion prior: representation, sampling (seeded, long-form overlaps), checkpoints, the
hand fit, training (seeded, resumable) and ``synthesize --method diffusion|both``, on a tiny model
and a tiny dataset."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

import main
from pipeline.core.errors import InputError
from pipeline.core.progress import Cancelled, Progress
from pipeline.synthesis.checkpoint import load_checkpoint, save_checkpoint
from pipeline.synthesis.diffusion import (
    FEATURES,
    HALF,
    WINDOW,
    Denoiser,
    PriorConfig,
    features_to_joints,
    joints_to_features,
    sample_features,
    window_count,
)
from pipeline.synthesis.handfit import bone_length_spread_mm, fit_hands
from pipeline.synthesis.result import read_result
from pipeline.synthesis.store import build_store, open_store
from pipeline.synthesis.training import CHECKPOINT_FILE, LOSSES_FILE, TrainOptions, train_prior
from pipeline.synthesis_eval import evaluate_synthesis
from tests.pipeline.synthesis.tiny import write_score, write_tiny_dataset

TINY = PriorConfig(width=16, layers=1, heads=2, feedforward=32, levels=50)
OPTIONS = TrainOptions(steps=4, batch=4, seed=3, log_every=2, save_every=2, val_windows=4)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("prior")
    dataset = write_tiny_dataset(root / "data", pieces=3, seconds=4.0)
    build_store(dataset, root / "store")
    return open_store(root / "store")


@pytest.fixture(scope="module")
def trained(store, tmp_path_factory):
    out = tmp_path_factory.mktemp("trained") / "run"
    train_prior([store], out, options=OPTIONS, config=TINY)
    return out / CHECKPOINT_FILE


def _state(path) -> dict[str, torch.Tensor]:
    return load_checkpoint(path).model.state_dict()


def test_features_round_trip_and_are_wrist_relative():
    joints = np.random.default_rng(0).normal(size=(5, 2, 21, 3)).astype(np.float32)
    features = joints_to_features(joints)
    assert features.shape == (5, FEATURES)
    np.testing.assert_allclose(features_to_joints(features).numpy(), joints, atol=1e-6)
    local = features.unflatten(-1, (2, 21, 3)).numpy()
    np.testing.assert_allclose(local[:, :, 1], joints[:, :, 1] - joints[:, :, 0], atol=1e-6)


def test_the_denoiser_predicts_windows_of_the_input_shape():
    torch.manual_seed(0)
    model = Denoiser(TINY).eval()
    out = model(
        torch.randn(3, WINDOW, FEATURES),
        torch.tensor([0, 10, 49]),
        torch.rand(3, WINDOW, 88),
        torch.tensor([True, False, True]),
    )
    assert out.shape == (3, WINDOW, FEATURES)


def test_sampling_is_seeded_and_long_form_windows_agree_where_they_overlap():
    torch.manual_seed(0)
    model = Denoiser(TINY).eval()
    frames = 5 * HALF + 17
    roll = np.random.default_rng(1).random((frames, 88)).astype(np.float32)
    windows: list[torch.Tensor] = []
    a = sample_features(model, roll, frames, steps=3, seed=7, windows_out=windows)
    b = sample_features(model, roll, frames, steps=3, seed=7)
    c = sample_features(model, roll, frames, steps=3, seed=8)
    assert a.shape == (frames, FEATURES)
    torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert not torch.equal(a, c)
    (w,) = windows
    assert len(w) == window_count(frames) == 5  # 5 windows cover 360 frames
    torch.testing.assert_close(w[1:, :HALF], w[:-1, HALF:], rtol=0, atol=0)
    # The motion is window 0 then every later window's second half.
    standard = model.standardise(a)
    torch.testing.assert_close(standard[HALF : 2 * HALF], w[1, :HALF])
    torch.testing.assert_close(standard[3 * HALF : 4 * HALF], w[2, HALF:])


def test_the_hand_fit_keeps_bone_lengths(store):
    joints = np.asarray(store.joints[:40]).copy()
    noisy = joints + np.random.default_rng(0).normal(0, 0.004, joints.shape).astype(np.float32)
    fit = fit_hands(noisy, store.shape[0], iterations=60)
    assert fit.joints.shape == joints.shape
    assert bone_length_spread_mm(fit.joints) < 0.01 < 1.0 < bone_length_spread_mm(noisy)
    assert fit.residual_mm < 8.0
    assert fit.mano[0].pose.shape == (40, 45) and fit.mano[1].global_rotation.shape == (40, 3, 3)


def test_training_logs_losses_and_a_checkpoint_that_round_trips(trained, tmp_path):
    saved = load_checkpoint(trained)
    assert saved.step == OPTIONS.steps and saved.model.config == TINY
    assert saved.training["val_pieces"] and not set(saved.training["val_pieces"]) & set(
        saved.training["train_pieces"]
    )
    with open(trained.parent / LOSSES_FILE, newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [int(r["step"]) for r in rows] == [2, 4]
    assert all(float(r["train_loss"]) > 0 and float(r["val_loss"]) > 0 for r in rows)
    copy = tmp_path / "copy.pt"
    save_checkpoint(copy, saved.model, step=saved.step, seed=saved.seed, training=saved.training)
    again = load_checkpoint(copy)
    for name, value in saved.model.state_dict().items():
        torch.testing.assert_close(again.model.state_dict()[name], value, rtol=0, atol=0)
    roll = np.zeros((150, 88), np.float32)
    torch.testing.assert_close(
        sample_features(saved.model, roll, 150, steps=2),
        sample_features(again.model, roll, 150, steps=2),
    )


def test_training_is_deterministic_with_a_seed(store, trained, tmp_path):
    train_prior([store], tmp_path / "again", options=OPTIONS, config=TINY)
    first, second = _state(trained), _state(tmp_path / "again" / CHECKPOINT_FILE)
    for name, value in first.items():
        torch.testing.assert_close(second[name], value, rtol=0, atol=0)


def test_an_interrupted_run_resumes_from_its_last_checkpoint(store, trained, tmp_path):
    out = tmp_path / "interrupted"

    def stop_at_three(fraction: float, message: str) -> None:
        if message.startswith("step 3/"):
            raise Cancelled(message)  # as a kill after step 3, whose state was never saved

    with pytest.raises(Cancelled):
        train_prior([store], out, options=OPTIONS, config=TINY, progress=Progress(stop_at_three))
    assert load_checkpoint(out / CHECKPOINT_FILE).step == 2
    lines: list[str] = []
    report = train_prior([store], out, options=OPTIONS, config=TINY, note=lines.append)
    assert report.resumed_from == 2 and report.step == 4
    assert any("from step 2" in line for line in lines)
    for name, value in _state(trained).items():
        torch.testing.assert_close(_state(out / CHECKPOINT_FILE)[name], value, rtol=0, atol=0)
    with open(out / LOSSES_FILE, newline="") as handle:
        assert [int(r["step"]) for r in csv.DictReader(handle)] == [2, 4]


def _one_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


def test_a_truncated_checkpoint_or_one_of_another_model_gives_one_line(trained, tmp_path, capsys):
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(trained.read_bytes()[:2000])
    other = tmp_path / "other.pt"
    torch.save({"state_dict": Denoiser(TINY).state_dict()}, other)
    misfit = tmp_path / "misfit.pt"
    document = torch.load(trained, weights_only=True)
    document["config"]["width"] = 24
    torch.save(document, misfit)
    score = write_score(tmp_path / "score.mid", seconds=2.0)
    for path, words in ((truncated, "truncated"), (other, "another model"), (misfit, "fit")):
        with pytest.raises(InputError, match=words):
            load_checkpoint(path)
        code = main.main(
            ["synthesize", str(score), str(tmp_path / "out"), "--method", "diffusion",
             "--checkpoint", str(path)]
        )  # fmt: skip
        assert code == 2
        line = _one_line(capsys)
        assert str(path) in line and words in line
        assert not (tmp_path / "out").exists()


def test_synthesize_both_writes_each_reference_and_evaluate_scores_them(
    store, trained, tmp_path, capsys
):
    score = write_score(tmp_path / "score.mid", seconds=2.5)
    out = tmp_path / "out"
    code = main.main(
        ["synthesize", str(score), str(out), "--method", "both", "--data", str(store.folder),
         "--checkpoint", str(trained), "--steps", "2", "--seed", "5"]
    )  # fmt: skip
    assert code == 0, capsys.readouterr().err
    manifest = json.loads((out / "synthesis.json").read_text())
    assert manifest["method"] == "retrieval" and manifest["methods"] == ["retrieval", "diffusion"]
    assert manifest["reference"] == ["retrieval", "diffusion"]
    assert manifest["diffusion"]["ddim_steps"] == 2
    names = [step["name"] for step in manifest["steps"]]
    assert names == ["read score", "retrieval", "diffusion", "hand fit"]
    result = read_result(out)
    diffusion = result.references["diffusion"]
    assert diffusion.joints.shape == result.motion.joints.shape
    assert diffusion.extra["furelise_studio"]["raw_joints"].shape == diffusion.joints.shape
    assert bone_length_spread_mm(diffusion.joints) < 0.05
    report = evaluate_synthesis(out, ik=False)
    assert set(report["references"]) == {"retrieval", "diffusion"}
    assert 0.0 <= report["references"]["diffusion"]["f1"] <= 1.0


def test_resuming_with_other_data_is_refused(store, trained):
    with pytest.raises(InputError, match="other data"):
        train_prior([store, store], trained.parent, options=OPTIONS, config=TINY)


def test_train_prior_from_the_command_line(store, trained, tmp_path, capsys):
    threads = torch.get_num_threads()
    out = tmp_path / "cli"
    try:
        code = main.main(
            ["train-prior", str(store.folder), str(out), "--steps", "1", "--batch", "2",
             "--threads", "1"]
        )  # fmt: skip
        assert code == 0, capsys.readouterr().err
        assert "step 1 (from 0)" in capsys.readouterr().err
        assert load_checkpoint(out / CHECKPOINT_FILE).model.config == PriorConfig()
        (out / CHECKPOINT_FILE).write_bytes(trained.read_bytes()[:1000])
        code = main.main(["train-prior", str(store.folder), str(out), "--steps", "2"])
        assert code == 2 and "truncated" in _one_line(capsys)
    finally:
        torch.set_num_threads(threads)
