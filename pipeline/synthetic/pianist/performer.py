"""Notes in, two-hand motion out: the virtual pianist's stages in order."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.hand_model import HandModel
from pipeline.core.midi import Notes
from pipeline.core.piano import GRAND, PianoGeometry
from pipeline.core.progress import Progress, no_progress
from pipeline.core.skeleton import SIDES
from pipeline.synthetic.pianist.articulation import (
    Articulation,
    as_played,
    clear_of_frames,
    hold_a_frame,
    leap_ahead,
    release_held,
    roll_chords,
)
from pipeline.synthetic.pianist.fingering_plan import plan_fingering
from pipeline.synthetic.pianist.hands import split_hands
from pipeline.synthetic.pianist.pose_solver import HandPoses, SolverWeights, solve_poses
from pipeline.synthetic.pianist.trajectory import TouchParams, hand_targets


@dataclass(frozen=True)
class Performance3D:
    """The virtual pianist's motion and its choices.

    Attributes
    ----------
    times_s
        (F,) frame times on the performance's clock (the notes' clock), seconds.
    poses
        Degrees of freedom, joints and fingertip errors of both hands.
    hands
        (n,) 0 left / 1 right for each note.
    fingers
        (n,) 1..5 for each note (0 for a note no hand can play).
    betas
        (2, 10) hand shapes.
    articulation
        The notes as performed (rolled chords, early releases) and the notes no hand can play.
    """

    times_s: NDArray[np.float64]
    poses: HandPoses
    hands: NDArray[np.int8]
    fingers: NDArray[np.int8]
    betas: NDArray[np.float64]
    articulation: Articulation

    @property
    def notes(self) -> Notes:
        """The performed notes, in the order of the score's: the performance's MIDI."""
        return self.articulation.notes


def perform(
    notes: Notes,
    times_s: NDArray[np.float64],
    *,
    hands: NDArray[np.int8] | None = None,
    betas: NDArray[np.float64] | None = None,
    hand_scale: float = 1.0,
    geometry: PianoGeometry = GRAND,
    touch: TouchParams | None = None,
    solver: SolverWeights | None = None,
    progress: Progress | None = None,
) -> Performance3D:
    """Play ``notes`` (on the keyboard) and return the motion sampled at ``times_s``."""
    progress = progress or no_progress()
    on_keys = notes.on_keyboard
    if not np.all(on_keys):
        raise ValueError("perform() needs notes on the 88 keys only")
    betas = np.zeros((2, 10)) if betas is None else np.asarray(betas, dtype=np.float64)
    plan = plan_performance(
        notes, times_s, hands=hands, hand_scale=hand_scale, geometry=geometry, touch=touch
    )
    progress(0.1, "planned fingering and targets")
    models = tuple(HandModel(side, dtype=torch.float64) for side in SIDES)
    poses = solve_poses(
        plan.tips,
        plan.weights,
        plan.pressing,
        plan.centre,
        models,
        betas,
        press_z=plan.press_z,
        down=plan.down,
        solver=solver,
        progress=_scaled(progress, 0.1, 1.0),
    )
    return Performance3D(
        times_s=times_s,
        poses=poses,
        hands=plan.hands,
        fingers=plan.fingers,
        betas=betas,
        articulation=plan.articulation,
    )


@dataclass(frozen=True)
class Plan:
    """Both hands' fingertip targets for
    :func:`~pipeline.synthetic.pianist.pose_solver.solve_poses`, and
    the choices behind them.

    Attributes
    ----------
    tips, weights, pressing, centre
        (F, 2, 5, 3) targets (m), (F, 2, 5) weights, (F, 2, 5) bool pressing, (F, 2, 3) hand
        centres (m).
    hands, fingers
        (n,) int8: 0 left / 1 right, and 1..5 (0 for a note no hand can play), for each note.
    articulation
        The notes as performed (chords rolled, held notes released where a hand cannot keep
        them; :mod:`pipeline.synthetic.pianist.articulation`), in the order of the score's notes:
        the performance's MIDI.
    press_z, down
        (F, 2, 5) the press depth's height (m) of the key each pressing fingertip plays (NaN
        where none) and whether that key must be down
        (:attr:`~pipeline.synthetic.pianist.trajectory.HandTargets.press_z`).
    """

    tips: NDArray[np.float64]
    weights: NDArray[np.float64]
    pressing: NDArray[np.bool_]
    centre: NDArray[np.float64]
    hands: NDArray[np.int8]
    fingers: NDArray[np.int8]
    articulation: Articulation
    press_z: NDArray[np.float64]
    down: NDArray[np.bool_]

    @property
    def notes(self) -> Notes:
        """The performed notes (:attr:`Articulation.notes`)."""
        return self.articulation.notes


def plan_performance(
    notes: Notes,
    times_s: NDArray[np.float64],
    *,
    hands: NDArray[np.int8] | None = None,
    hand_scale: float = 1.0,
    geometry: PianoGeometry = GRAND,
    touch: TouchParams | None = None,
) -> Plan:
    """Hands (split by the pianist unless given), fingering, articulation and fingertip targets
    at ``times_s``."""
    key = notes.key.astype(np.int64)
    if hands is None:
        hands = split_hands(
            notes.onset_s,
            key,
            geometry.key_center_x,
            offset_s=notes.offset_s,
            hand_scale=hand_scale,
        )
    hands = np.asarray(hands, dtype=np.int8)
    articulation = _articulate(notes, hands, hand_scale, geometry)
    if len(times_s) > 1:
        fps = 1.0 / float(np.median(np.diff(times_s)))
        articulation = hold_a_frame(clear_of_frames(articulation, notes, fps), fps)
    performed = articulation.notes
    fingers = _fingering(performed, hands, articulation.played, hand_scale, geometry)
    frames = len(times_s)
    tips = np.zeros((frames, 2, 5, 3))
    weights = np.zeros((frames, 2, 5))
    pressing = np.zeros((frames, 2, 5), dtype=bool)
    centre = np.zeros((frames, 2, 3))
    press_z = np.full((frames, 2, 5), np.nan)
    down = np.zeros((frames, 2, 5), dtype=bool)
    for hand in (0, 1):
        mine = np.flatnonzero((hands == hand) & articulation.played)
        targets = hand_targets(
            times_s,
            performed.onset_s[mine],
            performed.offset_s[mine],
            key[mine],
            performed.velocity[mine].astype(np.float64),
            fingers[mine].astype(np.int64),
            hand=hand,
            hand_scale=hand_scale,
            touch=touch,
            geometry=geometry,
        )
        tips[:, hand], weights[:, hand] = targets.tips, targets.active
        pressing[:, hand], centre[:, hand] = targets.pressing, targets.centre
        press_z[:, hand], down[:, hand] = targets.press_z, targets.down
    return Plan(tips, weights, pressing, centre, hands, fingers, articulation, press_z, down)


def _articulate(notes: Notes, hands, hand_scale: float, geometry: PianoGeometry) -> Articulation:
    """Roll the chords a hand cannot span and release the held notes it cannot keep, each judged
    on the fingering of the notes as they are by then, until nothing changes (three rounds at
    most: a change of timing can change the fingering); then leave time for the leaps."""
    articulation = as_played(notes)
    key_x = geometry.key_center_x
    for _ in range(3):
        before = articulation
        fingers = _fingering(articulation.notes, hands, articulation.played, hand_scale, geometry)
        articulation = roll_chords(articulation, hands, fingers, key_x, hand_scale=hand_scale)
        if articulation.notes is not before.notes:
            fingers = _fingering(
                articulation.notes, hands, articulation.played, hand_scale, geometry
            )
        articulation = release_held(articulation, hands, fingers, key_x, hand_scale=hand_scale)
        if _same_timing(articulation, before):
            break
    # Once, on the final lengths: it shortens notes by half at most.
    return leap_ahead(articulation, hands, key_x, hand_scale=hand_scale)


def _same_timing(a: Articulation, b: Articulation) -> bool:
    return bool(
        np.array_equal(a.notes.onset_s, b.notes.onset_s)
        and np.array_equal(a.notes.offset_s, b.notes.offset_s)
        and np.array_equal(a.played, b.played)
    )


def _fingering(notes: Notes, hands, played, hand_scale: float, geometry: PianoGeometry):
    """(n,) int8 fingers of the played notes of both hands (0 for the others)."""
    fingers = np.zeros(len(notes), dtype=np.int8)
    key = notes.key.astype(np.int64)
    for hand in (0, 1):
        mine = np.flatnonzero((hands == hand) & played)
        fingers[mine] = plan_fingering(
            notes.onset_s[mine],
            notes.offset_s[mine],
            key[mine],
            geometry.key_center_x,
            geometry.is_black,
            right_hand=hand == 1,
            hand_scale=hand_scale,
        )
    return fingers


def _scaled(progress: Progress, start: float, end: float) -> Progress:
    """A progress sink reporting into ``[start, end]`` of ``progress`` (and its cancellation)."""
    return Progress(lambda fraction, message: progress(start + (end - start) * fraction, message))
