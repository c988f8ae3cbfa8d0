"""``evaluate --json``: the contract's figures from whatever stages have run."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from pipeline.data.results import file_fingerprint, is_stale, value_fingerprint, write_record
from pipeline.reconstruction.evaluation import evaluate_session
from pipeline.stages import STAGES
from tests.test_cli import run_main

CONTRACT_KEYS = {
    "frames",
    "f1_ground_truth",
    "precision_before_ik",
    "recall_before_ik",
    "f1_before_ik",
    "precision_after_ik",
    "recall_after_ik",
    "f1_after_ik",
    "mpjpe_mm",
    "outliers",
    "sync_error",
}


@pytest.fixture
def session(small_synthetic_session, tmp_path):
    copy = tmp_path / "session"
    shutil.copytree(small_synthetic_session, copy)
    return copy


def test_a_fresh_synthetic_session_has_only_ground_truth_figures(session):
    report = evaluate_session(session)
    assert set(report) == CONTRACT_KEYS
    assert report["f1_ground_truth"] >= 0.97
    assert report["f1_before_ik"] is None and report["f1_after_ik"] is None
    assert report["mpjpe_mm"] == {
        "triangulated": None,
        "filtered": None,
        "fitted": None,
        "ik": None,
    }
    assert report["outliers"]["planted"] is None
    assert report["sync_error"] == {"camera_frames_max": 0.0, "midi_ms": 0.0}
    truth = np.load(session / "ground_truth" / "joints3d.npz")["xyz"]
    assert report["frames"] == len(truth)


def test_stage_results_are_scored_against_the_truth(session):
    truth = np.load(session / "ground_truth" / "joints3d.npz")["xyz"]
    (session / "results").mkdir()
    noisy = truth + np.random.default_rng(0).normal(0, 0.002, truth.shape).astype(np.float32)
    np.savez(STAGES["fit"].result_path(session), joints=noisy)
    np.savez(STAGES["ik"].result_path(session), joints=truth)
    report = evaluate_session(session)
    # The mean of |N(0, 2 mm)| in 3D is about 3.2 mm.
    assert report["mpjpe_mm"]["fitted"] == pytest.approx(3.19, abs=0.15)
    assert report["mpjpe_mm"]["ik"] == pytest.approx(0.0, abs=1e-6)
    assert report["f1_after_ik"] == pytest.approx(report["f1_ground_truth"])
    assert report["f1_before_ik"] < report["f1_after_ik"]


def test_outlier_figures_follow_the_inlier_masks(session):
    keypoints = np.load(session / "keypoints2d.npz")
    planted = np.load(session / "ground_truth" / "outliers.npz")
    frames = evaluate_session(session)["frames"]
    cameras = json.loads((session / "session.json").read_text())["cameras"]
    offsets = json.loads((session / "session.json").read_text())["sync"]["camera_offsets"]
    inliers = np.zeros((len(cameras), frames, 2, 21), dtype=bool)
    for c, name in enumerate(cameras):
        source = np.round(np.arange(frames) + offsets[name]).astype(int)
        source = np.clip(source, 0, len(planted[name]) - 1)
        # A perfect triangulation: every good detection kept, every planted one rejected.
        inliers[c] = (keypoints[f"{name}/score"][source] > 0) & ~planted[name][source]
    (session / "results").mkdir()
    np.savez(
        STAGES["triangulate"].result_path(session),
        xyz=np.zeros((frames, 2, 21, 3)),
        inliers=inliers,
        reproj_error=np.zeros(inliers.shape),
    )
    outliers = evaluate_session(session)["outliers"]
    assert outliers["planted"] > 0
    assert outliers["recall"] == 1.0 and outliers["inliers_kept"] == 1.0


def test_sync_errors_measure_the_session_offsets(session):
    data = json.loads((session / "session.json").read_text())
    truth = json.loads((session / "ground_truth" / "sync.json").read_text())
    data["sync"]["camera_offsets"]["cam2"] = truth["camera_offsets"]["cam2"] + 0.75
    data["sync"]["midi_offset_s"] = truth["midi_offset_s"] - 0.004
    (session / "session.json").write_text(json.dumps(data))
    errors = evaluate_session(session)["sync_error"]
    assert errors["camera_frames_max"] == pytest.approx(0.75)
    assert errors["midi_ms"] == pytest.approx(4.0)


def test_the_command_prints_json_alone_on_stdout(session):
    result = run_main("evaluate", str(session), "--json")
    assert result.returncode == 0, result.stderr
    assert set(json.loads(result.stdout)) == CONTRACT_KEYS


def test_without_json_the_command_prints_a_table(processed_synthetic_session):
    session = processed_synthetic_session
    result = run_main("evaluate", str(session))
    assert result.returncode == 0, result.stderr
    report = evaluate_session(session)
    lines = result.stdout.splitlines()
    assert lines[0] == f"{report['frames']} frames on the common timeline"
    assert lines[1].split() == ["key", "presses", "precision", "recall", "F1"]
    for name, key in (("before IK", "before_ik"), ("after IK", "after_ik")):
        row = next(line for line in lines if line.strip().startswith(name)).split()[2:]
        assert row == [f"{report[f'{k}_{key}']:.3f}" for k in ("precision", "recall", "f1")]
    outliers = report["outliers"]
    assert f"{outliers['recall']:.1%} of {outliers['planted']:,} rejected" in result.stdout
    assert f"after IK {report['mpjpe_mm']['ik']:.2f}" in result.stdout


def test_a_corrupt_result_is_one_line(session):
    (session / "results").mkdir()
    STAGES["fit"].result_path(session).write_bytes(b"not an npz")
    result = run_main("evaluate", str(session), "--json")
    assert result.returncode == 2 and "fit.npz" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_a_damaged_record_is_stale_not_a_crash(tmp_path):
    from pipeline.data.results import record_path

    (tmp_path / "results").mkdir()
    STAGES["filter"].result_path(tmp_path).write_bytes(b"x")
    for damage in (b"\xff\xfe not utf-8", b"[1, 2]", b"[" * 100_000, b"{"):
        record_path(tmp_path, "filter").write_bytes(damage)
        assert is_stale(tmp_path, "filter", STAGES["filter"].result_path(tmp_path), {}, {})


def test_records_tell_what_is_stale(tmp_path):
    (tmp_path / "results").mkdir()
    source = tmp_path / "keypoints2d.npz"
    source.write_bytes(b"a")
    inputs = {"keypoints2d": file_fingerprint(source), "offsets": value_fingerprint({"a": 1})}
    result = STAGES["triangulate"].result_path(tmp_path)

    def stale(inputs, parameters) -> bool:
        return is_stale(tmp_path, "triangulate", result, inputs, parameters)

    assert stale(inputs, {"threshold_px": 4})
    result.write_bytes(b"x" * 100)
    write_record(tmp_path, "triangulate", result, inputs, {"threshold_px": 4})
    assert not stale(inputs, {"threshold_px": 4})
    # A damaged result (here truncated) is not up to date, whatever its record says.
    result.write_bytes(b"x" * 50)
    assert stale(inputs, {"threshold_px": 4})
    result.write_bytes(b"x" * 100)
    write_record(tmp_path, "triangulate", result, inputs, {"threshold_px": 4})
    assert stale(inputs, {"threshold_px": 5})
    assert stale(dict(inputs, offsets=value_fingerprint({"a": 2})), {"threshold_px": 4})
    assert file_fingerprint(tmp_path / "nothing") == "missing"
