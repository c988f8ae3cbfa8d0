"""MIDI-based IK (appendix A.2): key errors, targets, the optimisation, and the result files."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.ndimage import gaussian_filter1d

from pipeline.core.errors import InputError
from pipeline.core.hand_dofs import DOF_NAMES
from pipeline.core.hand_model import HandModel
from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys, mpjpe_mm
from pipeline.core.midi import Notes, piano_roll, read_midi
from pipeline.core.piano import (
    GRAND,
    KEY_COUNT,
    key_under_point,
    pressed_keys,
    project_to_key_top,
)
from pipeline.core.progress import Cancelled, Progress
from pipeline.data import fit_results
from pipeline.data.session import load_session
from pipeline.reconstruction import midi_ik

FPS = 59.94
THRESHOLD = GRAND.press_threshold
DOF = {name: index for index, name in enumerate(DOF_NAMES)}
FINGERS = ("index", "middle", "ring", "pinky")


def held_roll(frames: int, keys_per_frame: list[set[int]]) -> np.ndarray:
    roll = np.zeros((frames, KEY_COUNT), dtype=bool)
    for frame, keys in enumerate(keys_per_frame):
        roll[frame, list(keys)] = True
    return roll


def notes_for(roll: np.ndarray) -> Notes:
    """Notes whose piano roll at FPS is ``roll`` (one note per held frame and key)."""
    frame, key = np.nonzero(roll)
    onset = frame / FPS - 0.2 / FPS
    return Notes(onset, onset + 0.9 / FPS, key + 21)


# ------------------------------------------------------------------------------ key errors


def test_key_errors_match_pressed_keys_and_the_roll():
    tips = np.full((2, 10, 3), np.nan)
    tips[0, 0] = [0.0, 0.03, -0.007]  # presses C4 (39)
    tips[0, 1] = [GRAND.key_center_x[41], 0.03, -0.002]  # over D4, not deep enough
    tips[1, 0] = [0.0, 0.03, -0.007]
    held = held_roll(2, [{41}, {39}])
    errors = midi_ik.key_errors(tips, held)
    np.testing.assert_array_equal(errors.pressed, pressed_keys(tips))
    assert set(np.flatnonzero(errors.wrong[0])) == {39}
    assert set(np.flatnonzero(errors.omitted[0])) == {41}
    assert not errors.wrong[1].any() and not errors.omitted[1].any()
    assert errors.tip_key[0, 0] == 39 and errors.tip_key[0, 1] == -1
    np.testing.assert_array_equal(errors.inaccurate, [True, False])


# ------------------------------------------------------------------------------ wrong presses


def test_wrong_press_exit_goes_up_just_past_the_threshold():
    tip = np.array([[0.0, 0.03, -0.007]])  # C4's centre, 7 mm down
    exit_ = midi_ik.wrong_press_exits(tip, [39], np.zeros((1, KEY_COUNT), bool), margin_m=0.001)
    np.testing.assert_allclose(exit_[0], [0.0, 0.03, -(THRESHOLD - 0.001)], atol=1e-12)
    assert not pressed_keys(exit_[None]).any()


def test_wrong_press_exit_goes_sideways_onto_a_held_neighbour_when_nearer():
    edge = GRAND.key_center_x[39] + GRAND.white_key_pitch / 2
    tip = np.array([[edge - 0.0005, 0.03, -0.009]])  # C4, 0.5 mm from D4, 9 mm down
    held = np.zeros((1, KEY_COUNT), bool)
    held[0, 41] = True  # D4 is held: sliding onto it is fine
    exit_ = midi_ik.wrong_press_exits(tip, [39], held, margin_m=0.001)
    np.testing.assert_allclose(exit_[0], [edge + 0.001, 0.03, -0.009], atol=1e-12)
    assert key_under_point(exit_[0]) == 41
    # The same move onto a D4 that is not held would press it wrongly: the tip goes up instead.
    exit_ = midi_ik.wrong_press_exits(tip, [39], np.zeros((1, KEY_COUNT), bool), margin_m=0.001)
    np.testing.assert_allclose(exit_[0, 2], -(THRESHOLD - 0.001), atol=1e-12)


def test_wrong_press_exit_leaves_a_black_key_sideways_above_the_white_keys():
    c_sharp = 40
    right_edge = GRAND.key_center_x[c_sharp] + GRAND.black_key_width / 2
    top = GRAND.black_key_rise
    tip = np.array([[right_edge - 0.0005, 0.1, top - 0.008]])  # 8 mm into C#4, 4 mm above D4
    exit_ = midi_ik.wrong_press_exits(tip, [c_sharp], np.zeros((1, KEY_COUNT), bool))
    assert key_under_point(exit_[0]) == 41
    assert np.linalg.norm(exit_[0] - tip[0]) == pytest.approx(0.0015)
    assert not pressed_keys(exit_[None]).any()


def test_lowest_tip_on_a_wrong_key_is_the_subject():
    tips = np.full((1, 10, 3), np.nan)
    tips[0, 3] = [0.0, 0.03, -0.006]
    tips[0, 7] = [0.004, 0.03, -0.008]  # deeper on the same key
    errors = midi_ik.key_errors(tips, np.zeros((1, KEY_COUNT), bool))
    targets = midi_ik.wrong_press_targets(tips, errors, np.zeros((1, KEY_COUNT), bool))
    has = np.isfinite(targets).all(axis=-1)[0]
    assert np.flatnonzero(has).tolist() == [7]


# ------------------------------------------------------------------------------ omitted keys


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-0.6, 0.7),
    y=st.floats(-0.05, 0.2),
    key=st.integers(0, KEY_COUNT - 1),
)
def test_projection_inside_a_key_stays_on_it_and_near_the_plain_projection(x, y, key):
    point = np.array([[x, y, 0.01]])
    inside = midi_ik.project_inside_key(point, [key], inset_m=0.001)
    plain = project_to_key_top(point, np.array([key]))[0]
    assert key_under_point(inside[0]) == key
    # Moving 1 mm in from the edge in x and y costs at most sqrt(2) mm over the plain projection.
    assert np.linalg.norm(inside[0] - point[0]) <= np.linalg.norm(plain - point[0]) + 0.0015
    for dx, dy in ((0.0009, 0), (-0.0009, 0), (0, 0.0009), (0, -0.0009)):
        assert key_under_point(inside[0] + [dx, dy, 0]) == key


def test_omitted_key_goes_to_the_closest_free_tip_and_its_target_presses():
    d4 = GRAND.key_center_x[41]
    tips = np.full((1, 10, 3), np.nan)
    tips[0, 6] = [0.0, 0.03, -0.007]  # presses C4, which is held: it alone presses it
    tips[0, 7] = [d4 - 0.006, 0.03, -0.001]  # over D4, 1 mm down: the closest free tip
    tips[0, 8] = [d4 + 0.02, 0.03, 0.0]
    held = held_roll(1, [{39, 41}])
    errors = midi_ik.key_errors(tips, held)
    targets = midi_ik.omitted_key_targets(tips, errors, held)
    has = np.isfinite(targets).all(axis=-1)[0]
    assert np.flatnonzero(has).tolist() == [7]
    assert pressed_keys(targets[0, 7][None, None])[0, 41]
    assert targets[0, 7, 2] == pytest.approx(-(THRESHOLD + 0.001))


def test_a_tip_needed_on_a_held_key_is_not_taken_for_an_omitted_one():
    tips = np.full((1, 10, 3), np.nan)
    tips[0, 6] = [GRAND.key_center_x[39] + 0.011, 0.03, -0.007]  # on C4's edge, C4 held
    tips[0, 9] = [GRAND.key_center_x[41] + 0.009, 0.03, 0.0]
    held = held_roll(1, [{39, 41}])
    errors = midi_ik.key_errors(tips, held)
    targets = midi_ik.omitted_key_targets(tips, errors, held)
    assert np.isfinite(targets[0, 9]).all() and not np.isfinite(targets[0, 6]).any()


def test_a_tip_on_a_wrong_key_next_to_an_omitted_one_gets_one_target_onto_it():
    tips = np.full((1, 10, 3), np.nan)
    tips[0, 2] = [GRAND.key_center_x[39] + 0.010, 0.03, -0.006]  # C4 (not held), by D4 (held)
    held = held_roll(1, [{41}])
    found = midi_ik.ik_targets(tips, held)
    assert found.omitted_set == 1 and found.wrong_set == 0
    assert pressed_keys(found.targets[0, 2][None, None])[0].nonzero()[0].tolist() == [41]


def test_targets_beyond_the_limit_are_dropped():
    tips = np.full((2, 10, 3), np.nan)
    tips[0, 0] = [0.0, 0.03, 0.004]  # 4 mm above C4: target 10 mm away, kept
    tips[1, 0] = [0.0, 0.03, 0.008]  # 8 mm above: target 14 mm away, dropped
    tips[1, 1] = [GRAND.key_center_x[44], 0.03, -0.022]  # 22 mm into F4: exit 18 mm, dropped
    held = held_roll(2, [{39}, {39}])
    found = midi_ik.ik_targets(tips, held, max_move_m=0.0105)
    assert np.isfinite(found.targets[0, 0]).all()
    assert not np.isfinite(found.targets[1]).any()
    assert found.dropped == 1 and found.omitted_dropped == 1


# ------------------------------------------------------------------------------ the optimisation


def _hand_dofs(flex: dict[str, float], transl) -> np.ndarray:
    dofs = np.zeros(27)
    dofs[:3] = transl
    for finger in FINGERS:
        dofs[DOF[f"{finger}_mcp_flex"]] = flex.get(finger, 0.4)
        dofs[DOF[f"{finger}_pip_flex"]] = 0.6
        dofs[DOF[f"{finger}_dip_flex"]] = 0.3
    return dofs


def _right_hand_with_tip_depths(depths: dict[str, float]) -> np.ndarray:
    """Right-hand DoFs, palm down over C4, each finger's MCP flexed to put its tip at a depth."""
    model = HandModel("right")
    grid = np.linspace(0.0, 1.2, 601)
    flex_all = {finger: grid for finger in FINGERS}
    batch = np.stack([_hand_dofs({f: g[i] for f, g in flex_all.items()}, 0) for i in range(601)])
    tips = model.forward_dofs(batch).joints21.detach().numpy()[:, [8, 12, 16, 20]]
    # Put the middle fingertip at C4's centre, 30 mm from the front, at the wanted depth.
    middle = np.argmin(np.abs(tips[:, 1, 2] + 0.065))
    transl = np.array([0.0, 0.03, 0.0]) - tips[middle, 1] * [1, 1, 0]
    transl[2] = -depths["middle"] - tips[middle, 1, 2]
    flex = {"middle": grid[middle]}
    for i, finger in enumerate(FINGERS):
        if finger != "middle":
            flex[finger] = grid[np.argmin(np.abs(tips[:, i, 2] + transl[2] + depths[finger]))]
    return _hand_dofs(flex, transl)


@pytest.fixture(scope="module")
def one_wrong_one_omitted():
    """Frames 0-1 correct (middle presses C4, held); frames 2-5: C4 not held, B3 held.

    The middle fingertip is 7 mm into C4; the index fingertip 3 mm into B3 (38), too shallow.
    The left hand hangs in the air over the bass.
    """
    right = _right_hand_with_tip_depths(
        {"index": 0.003, "middle": 0.007, "ring": 0.002, "pinky": 0.0}
    )
    left = _hand_dofs({}, [-0.4, -0.1, 0.2])
    frames = 6
    dofs = np.broadcast_to(np.stack([left, right]), (frames, 2, 27))
    fit = midi_ik.fit_from_dofs(dofs, np.zeros((2, 10)), device="cpu")
    held = held_roll(frames, [{39}, {39}, {38}, {38}, {38}, {38}])
    errors = midi_ik.key_errors(fit["joints"][:, :, [4, 8, 12, 16, 20]], held)
    assert not errors.inaccurate[:2].any()
    assert all(set(np.flatnonzero(errors.wrong[f])) == {39} for f in range(2, frames))
    assert all(set(np.flatnonzero(errors.omitted[f])) == {38} for f in range(2, frames))
    return fit, held


@pytest.mark.parametrize("space", ["dofs", "axis-angle"])
def test_ik_fixes_a_wrong_press_and_an_omission(one_wrong_one_omitted, space):
    fit, held = one_wrong_one_omitted
    if space == "axis-angle":
        fit = {key: value for key, value in fit.items() if key != "dofs"}
    result = midi_ik.run_ik(fit, notes_for(held), FPS, device="cpu")
    scores = key_press_scores_during_notes(motion_pressed_keys(result.joints), held)
    np.testing.assert_array_equal(scores.frame_f1, np.ones(len(held)))
    np.testing.assert_array_equal(result.corrected, [False, False, True, True, True, True])
    moved = np.linalg.norm(result.joints - fit["joints"], axis=-1)
    assert moved.max() <= 0.01
    # Frames already right are not touched at all.
    np.testing.assert_array_equal(result.joints[:2], fit["joints"][:2])
    np.testing.assert_array_equal(result.pose[:2], fit["pose"][:2])
    assert result.wrong_presses_fixed == result.wrong_presses == 4
    assert result.omissions_fixed == result.omissions == 4
    assert result.new_errors == 0
    # Only the subjects have targets: the middle (out of C4) and the index (into B3).
    has = np.isfinite(result.targets).all(axis=-1)
    np.testing.assert_array_equal(has[2:, 1, 1:3], np.ones((4, 2), bool))
    assert np.count_nonzero(has) == 8
    # The left hand and the translation stay as fitted.
    np.testing.assert_array_equal(result.joints[:, 0], fit["joints"][:, 0])
    np.testing.assert_array_equal(result.transl, fit["transl"])
    if space == "dofs":
        model = HandModel("right")
        again = model.forward_dofs(result.dofs[:, 1], result.betas[1]).joints21
        np.testing.assert_allclose(again.detach().numpy(), result.joints[:, 1], atol=1e-5)


def test_targets_out_of_reach_leave_the_motion_alone(one_wrong_one_omitted):
    fit, held = one_wrong_one_omitted
    far = held_roll(len(held), [{39, 50}] * len(held))  # D5 (50) is a hand's width away
    result = midi_ik.run_ik(fit, notes_for(far), FPS, device="cpu")
    assert not result.corrected.any()
    np.testing.assert_array_equal(result.joints, fit["joints"])
    assert result.targets_dropped == len(held)
    assert not np.isfinite(result.targets).any()


def test_unfitted_hands_are_left_alone(one_wrong_one_omitted):
    fit, held = one_wrong_one_omitted
    fit = {key: value.copy() for key, value in fit.items()}
    for key in ("joints", "global_orient", "pose", "transl", "dofs"):
        fit[key][3, 1] = np.nan
    result = midi_ik.run_ik(fit, notes_for(held), FPS, device="cpu")
    assert np.isnan(result.joints[3, 1]).all() and np.isnan(result.pose[3, 1]).all()
    assert result.corrected[[2, 4, 5]].all()


def test_cancelling_stops_ik(one_wrong_one_omitted):
    fit, held = one_wrong_one_omitted
    progress = Progress(lambda fraction, message: None)
    progress.cancel()
    with pytest.raises(Cancelled):
        midi_ik.run_ik(fit, notes_for(held), FPS, progress=progress, device="cpu")


# ------------------------------------------------------------------------------ demo-derived


def _perturbed(dofs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """DoFs with slow noise, as a triangulated and filtered fit errs: a few mm at the tips."""
    noise = gaussian_filter1d(rng.normal(size=dofs.shape), 3.0, axis=0) * np.sqrt(
        6 * np.sqrt(np.pi)
    )
    scale = np.array([0.002] * 3 + [0.01] * 3 + [0.05] * 21)
    return (dofs + noise * scale).astype(np.float32)


def test_ik_raises_f1_on_a_perturbed_demo_motion(small_synthetic_session):
    demo_session = small_synthetic_session
    session = load_session(demo_session)
    with np.load(demo_session / "ground_truth" / "motion.npz") as motion:
        dofs, betas = motion["dofs"], motion["betas"]
    with np.load(demo_session / "ground_truth" / "joints3d.npz") as truth:
        truth = truth["xyz"]
    fit = midi_ik.fit_from_dofs(_perturbed(dofs, np.random.default_rng(3)), betas, device="cpu")
    notes = read_midi(session.midi_path).notes.shifted(session.sync.midi_offset_s)
    held = piano_roll(notes, session.fps, len(truth))
    before = key_press_scores_during_notes(motion_pressed_keys(fit["joints"]), held)
    result = midi_ik.run_ik(fit, notes, session.fps, device="cpu")
    after = key_press_scores_during_notes(motion_pressed_keys(result.joints), held)
    assert before.f1 < 0.95
    assert after.f1 > before.f1 + 0.5 * (1 - before.f1)
    assert result.new_errors == 0
    assert mpjpe_mm(result.joints, truth) < mpjpe_mm(fit["joints"], truth) + 0.1
    assert result.max_tip_move_m <= 0.01
    unchanged = ~result.corrected
    np.testing.assert_array_equal(result.joints[unchanged], fit["joints"][unchanged])


# ------------------------------------------------------------------------------ files


def test_write_and_read_ik_round_trip(tmp_path, one_wrong_one_omitted):
    fit, held = one_wrong_one_omitted
    fit = {**fit, "fitted": np.ones((len(held), 2), bool)}
    result = midi_ik.run_ik(fit, notes_for(held), FPS, device="cpu", passes=1, iterations=5)
    path = midi_ik.write_ik(tmp_path, result)
    assert path == tmp_path / "results" / "ik.npz"
    assert [p.name for p in path.parent.iterdir()] == ["ik.npz"]
    back = fit_results.read_ik(path)
    assert set(back) == {*fit, "corrected", "targets"}
    for key in ("joints", "pose", "dofs", "targets"):
        np.testing.assert_array_equal(back[key], result.arrays()[key])
        assert back[key].dtype == np.float32
    np.testing.assert_array_equal(back["corrected"], result.corrected)
    np.testing.assert_array_equal(back["fitted"], fit["fitted"])


def test_read_fit_names_the_file_and_the_problem(tmp_path, one_wrong_one_omitted):
    fit, _ = one_wrong_one_omitted
    missing = tmp_path / "fit.npz"
    with pytest.raises(InputError, match=r"fit\.npz: no such file"):
        fit_results.read_fit(missing)
    np.savez(missing, **{k: v for k, v in fit.items() if k != "pose"})
    with pytest.raises(InputError, match=r"fit\.npz: fit result lacks pose"):
        fit_results.read_fit(missing)
    np.savez(missing, **{**fit, "transl": fit["transl"][:, :1]})
    with pytest.raises(InputError, match=r"'transl' must have shape \(6, 2, 3\)"):
        fit_results.read_fit(missing)
    missing.write_bytes(b"not a zip")
    with pytest.raises(InputError, match=r"is not an \.npz file"):
        fit_results.read_fit(missing)
    np.savez(missing, **fit)
    assert set(fit_results.read_fit(missing)) == set(fit)
