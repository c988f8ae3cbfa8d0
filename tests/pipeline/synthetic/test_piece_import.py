"""A FürElise dataset piece made into a session: its motion as the fit, refined by IK."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pipeline.core.errors import InputError
from pipeline.core.rotations import axis_angle_to_matrix
from pipeline.data.capture import load_capture
from pipeline.data.dataset import ManoParams, write_piece
from pipeline.data.fit_results import read_fit
from pipeline.process import process_session, stage_status
from pipeline.stages import STAGES
from pipeline.synthetic.piece_import import session_from_piece


@pytest.fixture(scope="module")
def piece(processed_synthetic_session, tmp_path_factory):
    """The synthetic session's fitted motion written as a dataset piece."""
    fit = read_fit(STAGES["fit"].result_path(processed_synthetic_session))
    capture = load_capture(processed_synthetic_session)
    notes = capture.performance.notes.shifted(capture.session.sync.midi_offset_s)
    rotation = axis_angle_to_matrix(torch.from_numpy(fit["global_orient"].astype(np.float64)))
    hands = tuple(
        ManoParams(
            global_translation=fit["transl"][:, h],
            global_rotation=rotation[:, h].numpy().astype(np.float32),
            pose=fit["pose"][:, h],
            shape=fit["betas"][h],
        )
        for h in range(2)
    )
    root = tmp_path_factory.mktemp("dataset")
    return write_piece(root, 3, fit["joints"], hands, notes), fit


def test_a_piece_becomes_a_session_whose_fit_is_up_to_date(piece, tmp_path):
    folder, fit = piece
    session = session_from_piece(folder, tmp_path / "imported")
    capture = load_capture(session)
    assert capture.session.cameras == ["cam0", "cam1", "cam2", "cam3", "cam4"]
    assert capture.session.sync.midi_offset_s == 0.0
    assert (session / "performance.mid").read_bytes() == (folder / "midi.mid").read_bytes()
    imported = read_fit(STAGES["fit"].result_path(session))
    np.testing.assert_allclose(imported["joints"], fit["joints"], atol=1e-6, equal_nan=True)
    np.testing.assert_allclose(imported["global_orient"], fit["global_orient"], atol=1e-4)
    assert stage_status(capture, "fit") == "fresh"
    assert stage_status(capture, "ik") == "missing"


def test_ik_refines_an_imported_piece(piece, tmp_path):
    folder, _ = piece
    session = session_from_piece(folder, tmp_path / "imported")
    outcomes = process_session(session, ["ik"])
    assert [o.status for o in outcomes] == ["ran"]
    assert STAGES["ik"].result_path(session).is_file()
    # It has no keypoints: evaluate counts its frames from its results.
    from pipeline.reconstruction.evaluation import evaluate_session

    report = evaluate_session(session)
    assert report["frames"] == len(piece[1]["joints"])
    assert report["f1_after_ik"] is not None and report["f1_before_ik"] is not None


def test_a_bad_piece_or_a_used_folder_is_one_line(piece, tmp_path):
    folder, _ = piece
    used = tmp_path / "used"
    used.mkdir()
    (used / "x.txt").write_text("mine")
    with pytest.raises(InputError, match="not an empty folder"):
        session_from_piece(folder, used)
    assert (used / "x.txt").read_text() == "mine"
    empty = tmp_path / "not_a_piece"
    empty.mkdir()
    with pytest.raises(InputError, match=r"motion\.pkl"):
        session_from_piece(empty, tmp_path / "out")
    assert not (tmp_path / "out").exists()
