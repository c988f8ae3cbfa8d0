"""MIDI-based inverse kinematics: the paper's appendix A.2 (eq. 1-3).

The fitted hands press the keys their fingertips are over and below the press depth
(:func:`pipeline.core.piano.pressed_keys`); where those keys differ from the keys the MIDI holds,
the
frame is inaccurate and IK fixes it:

- a **wrongly pressed** key (pressed, not held): of the fingertips pressing it, the lowest is the
  subject; its target is the nearest point out of the key: raised to ``margin_m`` above the press
  depth, or moved sideways ``margin_m`` past the key's edge when that is nearer and lands on no key
  it would wrongly press (:func:`wrong_press_targets`);
- an **omitted** key (held, not pressed): every fingertip is projected onto the key's top
  surface (:func:`pipeline.core.piano.project_to_key_top`); the closest one is the subject and its
  target is that point, moved ``margin_m`` inside the key's outline and ``margin_m`` below the
  press depth, so that reaching it counts as pressing (:func:`omitted_key_targets`).

Targets more than ``max_move_m`` (1 cm) from the fitted fingertip are dropped. For every frame
with a target, the hand's wrist orientation and local pose are optimised with L-BFGS on eq. 3,
the mean over those frames of eq. 1 plus ``smooth_lambda`` times eq. 2 over consecutive frames;
the other fingertips of a corrected hand are held where they were (see ``docs/midi_ik.md`` for
that reading and the others). Frames without a target are not touched. A second pass sets
targets for what is still wrong and aims a tip that eq. 2 held short of its target past it; a
frame that ends with more key errors than it began with, or with a fingertip moved more than the
limit, is put back as it was.

Fit arrays (``results/fit.npz``, :func:`pipeline.data.fit_results.read_fit`; F frames, hands
0 = left, 1 = right):
``joints`` (F, 2, 21, 3) m, ``global_orient`` (F, 2, 3) axis-angle, ``pose`` (F, 2, 45) MANO
axis-angle, ``transl`` (F, 2, 3) m, ``betas`` (2, 10), optionally ``dofs`` (F, 2, 27) (then IK
works on the 27-DoF hand's rotation DoFs, :mod:`pipeline.core.hand_dofs`). ``results/ik.npz``
(:func:`write_ik`) has the same keys plus ``corrected`` (F,) bool and ``targets`` (F, 2, 5, 3).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import ArrayLike, NDArray

from pipeline.core.atomic import atomic_path
from pipeline.core.hand_dofs import dofs_to_pose
from pipeline.core.hand_model import HandModel
from pipeline.core.midi import Notes, piano_roll
from pipeline.core.piano import (
    GRAND,
    KEY_COUNT,
    PianoGeometry,
    key_top_z,
    key_under_point,
    press_depth,
    project_to_key_top,
)
from pipeline.core.progress import Progress, no_progress
from pipeline.core.skeleton import FINGERTIPS, SIDES
from pipeline.data.fit_results import TIPS_PER_HAND, check_fit_arrays
from pipeline.data.layout import IK_FILE, results_file

__all__ = [
    "IKResult",
    "KeyErrors",
    "TargetSet",
    "fit_from_dofs",
    "ik_targets",
    "key_errors",
    "omitted_key_targets",
    "project_inside_key",
    "run_ik",
    "write_ik",
    "wrong_press_exits",
    "wrong_press_targets",
]

TIPS = 2 * TIPS_PER_HAND
_MM2_PER_M2 = 1e6  # the loss is evaluated in mm^2: same minimiser, better conditioned in float32


# ---------------------------------------------------------------------------------------------
# Fit arrays: checking, reading, making


def _models(device: torch.device) -> tuple[HandModel, HandModel]:
    left, right = (HandModel(side, device=device) for side in SIDES)
    return left, right


@contextlib.contextmanager
def _torch_threads(device: torch.device, threads: int | None) -> Iterator[None]:
    """Run torch's CPU kernels on ``threads`` threads inside the block (CPU devices only).

    The IK batches are small (a few hundred hand-frames): extra threads cost more in
    synchronisation than they give, and many times more on a busy machine.
    """
    if device.type != "cpu" or threads is None:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


def _resolve_device(device: torch.device | str | None) -> torch.device:
    if device is None:
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(device)


def fit_from_dofs(
    dofs: ArrayLike, betas: ArrayLike, *, device: torch.device | str | None = None
) -> dict[str, NDArray[np.float32]]:
    """Fit-like arrays for a motion given in the 27-DoF joint space.

    Parameters
    ----------
    dofs
        (F, 2, 27) metres and radians (:mod:`pipeline.core.hand_dofs`).
    betas
        (2, 10) shape coefficients.
    device
        Where to run the hand model; default CUDA when available.

    Returns
    -------
    dict
        ``joints`` (F, 2, 21, 3), ``global_orient`` (F, 2, 3), ``pose`` (F, 2, 45), ``transl``
        (F, 2, 3), ``betas`` (2, 10), ``dofs`` (F, 2, 27), float32, as a fit stage writes them.
    """
    dofs = np.asarray(dofs, dtype=np.float32)
    betas = np.asarray(betas, dtype=np.float32)
    if dofs.ndim != 3 or dofs.shape[1:] != (2, 27) or betas.shape != (2, 10):
        raise ValueError(
            f"dofs must be (F, 2, 27) and betas (2, 10), got {dofs.shape}, {betas.shape}"
        )
    models = _models(_resolve_device(device))
    out = {key: [] for key in ("joints", "global_orient", "pose", "transl")}
    with torch.no_grad():
        for hand, model in enumerate(models):
            x = torch.as_tensor(dofs[:, hand], device=model.device)
            orient, pose, transl = dofs_to_pose(x, model.dof_frames)
            joints = model(orient, pose, betas[hand], transl).joints21
            for key, value in zip(out, (joints, orient, pose, transl), strict=True):
                value = value.cpu().numpy()
                out[key].append(value)
    arrays = {key: np.stack(values, axis=1).astype(np.float32) for key, values in out.items()}
    arrays["betas"] = betas
    arrays["dofs"] = dofs
    return arrays


def _finite_params(fit: Mapping[str, NDArray]) -> NDArray[np.bool_]:
    """(F, 2) bool: the (frame, hand) pairs whose parameters are all finite."""
    keys = ["global_orient", "pose", "transl", *(["dofs"] if "dofs" in fit else [])]
    return np.logical_and.reduce([np.isfinite(fit[k]).all(axis=-1) for k in keys])


def _model_joints(
    models: tuple[HandModel, HandModel], fit: Mapping[str, NDArray], which: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """(F, 2, 21, 3) model joints at the fit's parameters where ``which`` (F, 2); NaN elsewhere.

    From the DoFs when the fit has them (the parameters IK then optimises), else from the pose.
    """
    frames = fit["pose"].shape[0]
    joints = np.full((frames, 2, 21, 3), np.nan)
    which = which & _finite_params(fit)
    with torch.no_grad():
        for hand, model in enumerate(models):
            rows = np.flatnonzero(which[:, hand])
            if rows.size == 0:
                continue
            if "dofs" in fit:
                out = model.forward_dofs(fit["dofs"][rows, hand], fit["betas"][hand])
            else:
                out = model(
                    fit["global_orient"][rows, hand],
                    fit["pose"][rows, hand],
                    fit["betas"][hand],
                    fit["transl"][rows, hand],
                )
            joints[rows, hand] = out.joints21.cpu().numpy()
    return joints


# ---------------------------------------------------------------------------------------------
# Key errors and IK targets


@dataclass(frozen=True)
class KeyErrors:
    """The keys a motion presses against the keys held, per frame.

    Attributes
    ----------
    tip_key
        (F, 10) int: the key each fingertip presses (left hand's five tips first), -1 for none.
    tip_depth
        (F, 10) float: metres below the rest top of the key under the tip (NaN off the keys).
    pressed
        (F, 88) bool: keys pressed by any fingertip.
    wrong
        (F, 88) bool: pressed but not held.
    omitted
        (F, 88) bool: held but not pressed.
    """

    tip_key: NDArray[np.int64]
    tip_depth: NDArray[np.float64]
    pressed: NDArray[np.bool_]
    wrong: NDArray[np.bool_]
    omitted: NDArray[np.bool_]

    @property
    def frame_errors(self) -> NDArray[np.int64]:
        """(F,) int: wrong plus omitted keys in each frame."""
        return np.count_nonzero(self.wrong, axis=1) + np.count_nonzero(self.omitted, axis=1)

    @property
    def inaccurate(self) -> NDArray[np.bool_]:
        """(F,) bool: frames whose pressed keys differ from the held ones."""
        return self.frame_errors > 0


def key_errors(tips: ArrayLike, held: ArrayLike, *, geometry: PianoGeometry = GRAND) -> KeyErrors:
    """Compare the keys the fingertips press with the keys held.

    Parameters
    ----------
    tips
        (F, 10, 3) or (F, 2, 5, 3) fingertips in metres, NaN where missing.
    held
        (F, 88) bool: keys the MIDI holds down.
    geometry
        The keyboard.

    Returns
    -------
    KeyErrors
        ``pressed`` equals :func:`pipeline.core.piano.pressed_keys` of the tips.
    """
    tips = np.asarray(tips, dtype=float).reshape(-1, TIPS, 3)
    held = np.asarray(held, dtype=bool)
    if held.shape != (tips.shape[0], KEY_COUNT):
        raise ValueError(f"held must be (F, 88) for {tips.shape[0]} frames, got {held.shape}")
    key = key_under_point(tips, geometry=geometry)
    depth = np.where(key >= 0, press_depth(tips, key, geometry=geometry), np.nan)
    with np.errstate(invalid="ignore"):
        pressing = (key >= 0) & (depth > geometry.press_threshold)
    tip_key = np.where(pressing, key, -1)
    pressed = np.zeros((tips.shape[0], KEY_COUNT + 1), dtype=bool)
    pressed[np.arange(tips.shape[0])[:, None], np.where(pressing, key, KEY_COUNT)] = True
    pressed = pressed[:, :KEY_COUNT]
    return KeyErrors(tip_key, depth, pressed, pressed & ~held, held & ~pressed)


def _key_region_x(
    key: NDArray[np.int64], y: NDArray[np.float64], geometry: PianoGeometry
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """x extent (lo, hi) in metres of the region :func:`key_under_point` gives ``key`` at ``y``.

    A white key owns its whole cell in front of the black keys and the part of its cell between
    its black neighbours behind; a black key owns its width.
    """
    centre = geometry.key_center_x
    black = geometry.is_black
    half_cell, half_black = geometry.white_key_pitch / 2, geometry.black_key_width / 2
    c = centre[key]
    lo, hi = c - half_cell, c + half_cell
    back = y >= geometry.black_region_y
    left_black = (key > 0) & black[np.maximum(key - 1, 0)]
    right_black = (key < KEY_COUNT - 1) & black[np.minimum(key + 1, KEY_COUNT - 1)]
    lo = np.where(back & left_black, centre[np.maximum(key - 1, 0)] + half_black, lo)
    hi = np.where(back & right_black, centre[np.minimum(key + 1, KEY_COUNT - 1)] - half_black, hi)
    is_black = black[key]
    lo = np.where(is_black, c - half_black, lo)
    hi = np.where(is_black, c + half_black, hi)
    return lo, hi


def _presses_unheld(
    points: NDArray[np.float64], held_rows: NDArray[np.bool_], geometry: PianoGeometry
) -> NDArray[np.bool_]:
    """(N,) bool: each point (N, 3) presses a key that its frame's ``held_rows`` (N, 88) lacks."""
    key = key_under_point(points, geometry=geometry)
    depth = np.where(key >= 0, press_depth(points, key, geometry=geometry), np.nan)
    with np.errstate(invalid="ignore"):
        pressing = (key >= 0) & (depth > geometry.press_threshold)
    held = held_rows[np.arange(len(points)), np.maximum(key, 0)]
    return pressing & ~held


def wrong_press_exits(
    tips: ArrayLike,
    key: ArrayLike,
    held_rows: ArrayLike,
    *,
    margin_m: float = 0.001,
    geometry: PianoGeometry = GRAND,
) -> NDArray[np.float64]:
    """The nearest point out of a wrongly pressed key for each fingertip pressing it.

    Candidates: straight up to ``margin_m`` above the press depth of the key (always out), or
    sideways at the same height to ``margin_m`` past the left or right edge of the key's region
    at the tip's y, where that point presses no key its frame does not hold (a neighbour at the
    same height would be pressed in turn). Moves off the front or back of the keys are not
    considered (the tip would sit in the key's front face or the fallboard).

    Parameters
    ----------
    tips
        (N, 3) fingertips in metres, each pressing ``key``.
    key
        (N,) int key index each tip presses.
    held_rows
        (N, 88) bool: the keys held in each tip's frame.
    margin_m
        How far past the threshold or edge the target lies, metres.
    geometry
        The keyboard.

    Returns
    -------
    (N, 3) float: targets in metres.
    """
    tips = np.asarray(tips, dtype=float).reshape(-1, 3)
    key = np.asarray(key, dtype=np.int64).reshape(-1)
    held_rows = np.asarray(held_rows, dtype=bool).reshape(-1, KEY_COUNT)
    up = tips.copy()
    up[:, 2] = key_top_z(key, geometry=geometry) - (geometry.press_threshold - margin_m)
    lo, hi = _key_region_x(key, tips[:, 1], geometry)
    left, right = tips.copy(), tips.copy()
    left[:, 0] = lo - margin_m
    right[:, 0] = hi + margin_m
    candidates = np.stack([up, left, right], axis=1)  # (N, 3 candidates, 3)
    distance = np.linalg.norm(candidates - tips[:, None], axis=-1)
    for index, point in ((1, left), (2, right)):
        distance[:, index] = np.where(
            _presses_unheld(point, held_rows, geometry), np.inf, distance[:, index]
        )
    best = np.argmin(distance, axis=1)
    return candidates[np.arange(len(tips)), best]


def project_inside_key(
    points: ArrayLike,
    key: ArrayLike,
    *,
    inset_m: float = 0.001,
    geometry: PianoGeometry = GRAND,
) -> NDArray[np.float64]:
    """The nearest point to each point of a key's top outline shrunk by ``inset_m``.

    Like :func:`pipeline.core.piano.project_to_key_top` (and equal to it for points well inside),
    but kept ``inset_m`` from every edge, so that a fingertip that falls a little short of the
    point is still over the key. A white key's outline is its full-width front part joined to its
    narrower stem between the black keys; a black key's is its rectangle.

    Parameters
    ----------
    points
        (N, 3) positions in metres.
    key
        (N,) int key index.
    inset_m
        Distance kept from the outline's edges, metres.
    geometry
        The keyboard.

    Returns
    -------
    (N, 3) float: points on the key's rest top (z = its rest top).
    """
    points = np.asarray(points, dtype=float).reshape(-1, 3)
    key = np.asarray(key, dtype=np.int64).reshape(-1)
    x0, x1, y0, y1, _, _ = geometry.key_boxes[key].T
    back = geometry.key_back_x[key]
    black = geometry.is_black[key]
    x, y = points[:, 0], points[:, 1]
    # The stem (the whole key for a black key): the narrow width, all of the key's length.
    stem_x = np.clip(x, back[:, 0] + inset_m, back[:, 1] - inset_m)
    stem_y = np.clip(y, y0 + inset_m, y1 - inset_m)
    # A white key's front part, kept clear of the black keys' front edges too.
    front_x = np.clip(x, x0 + inset_m, x1 - inset_m)
    front_y = np.clip(y, inset_m, geometry.black_region_y - inset_m)
    stem_d = (stem_x - x) ** 2 + (stem_y - y) ** 2
    front_d = (front_x - x) ** 2 + (front_y - y) ** 2
    use_front = ~black & (front_d < stem_d)
    return np.stack(
        [
            np.where(use_front, front_x, stem_x),
            np.where(use_front, front_y, stem_y),
            key_top_z(key, geometry=geometry),
        ],
        axis=-1,
    )


def _wrong_press_subjects(errors: KeyErrors) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """(frame, tip) of the lowest fingertip pressing each wrongly pressed key."""
    frame, tip = np.nonzero(errors.tip_key >= 0)
    key = errors.tip_key[frame, tip]
    wrong = errors.wrong[frame, key]
    frame, tip, key = frame[wrong], tip[wrong], key[wrong]
    depth = errors.tip_depth[frame, tip]
    order = np.lexsort((-depth, key, frame))  # deepest first within each (frame, key)
    frame, tip, key = frame[order], tip[order], key[order]
    first = np.ones(frame.size, dtype=bool)
    first[1:] = (frame[1:] != frame[:-1]) | (key[1:] != key[:-1])
    return frame[first], tip[first]


def wrong_press_targets(
    tips: ArrayLike,
    errors: KeyErrors,
    held: ArrayLike,
    *,
    margin_m: float = 0.001,
    geometry: PianoGeometry = GRAND,
) -> NDArray[np.float64]:
    """Targets that take the lowest fingertip on each wrongly pressed key out of it.

    Parameters
    ----------
    tips
        (F, 10, 3) fingertips in metres.
    errors
        :func:`key_errors` of those tips.
    held
        (F, 88) bool keys held.
    margin_m, geometry
        See :func:`wrong_press_exits`.

    Returns
    -------
    (F, 10, 3) float: a target for each subject, NaN elsewhere (no distance limit applied).
    """
    tips = np.asarray(tips, dtype=float).reshape(-1, TIPS, 3)
    held = np.asarray(held, dtype=bool)
    targets = np.full(tips.shape, np.nan)
    frame, tip = _wrong_press_subjects(errors)
    if frame.size:
        targets[frame, tip] = wrong_press_exits(
            tips[frame, tip],
            errors.tip_key[frame, tip],
            held[frame],
            margin_m=margin_m,
            geometry=geometry,
        )
    return targets


def _needed_tips(errors: KeyErrors, held: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """(F, 10) bool: tips that alone press a held key (taking them away would omit it)."""
    frames = errors.tip_key.shape[0]
    key = errors.tip_key
    safe = np.maximum(key, 0)
    count = np.zeros((frames, KEY_COUNT + 1), dtype=np.int64)
    np.add.at(count, (np.arange(frames)[:, None], np.where(key >= 0, key, KEY_COUNT)), 1)
    rows = np.arange(frames)[:, None]
    return (key >= 0) & held[rows, safe] & (count[rows, safe] == 1)


def omitted_key_targets(
    tips: ArrayLike,
    errors: KeyErrors,
    held: ArrayLike,
    *,
    origin: ArrayLike | None = None,
    max_move_m: float = 0.01,
    margin_m: float = 0.001,
    geometry: PianoGeometry = GRAND,
) -> NDArray[np.float64]:
    """Targets that put the closest fingertip on each omitted key, pressing it.

    For every omitted key, all fingertips are projected onto its top surface
    (:func:`pipeline.core.piano.project_to_key_top`); the closest free tip is the subject. A tip is
    not free when it alone presses a held key, or when another omitted key of the frame already
    took it (keys are served in order of their closest distance). The target is the projection
    kept ``margin_m`` inside the key's outline (:func:`project_inside_key`) and ``margin_m``
    deeper than the press depth. A target more than ``max_move_m`` from ``origin`` is dropped
    (the key stays omitted; its subject is not reassigned, as in the paper).

    Parameters
    ----------
    tips
        (F, 10, 3) fingertips in metres.
    errors
        :func:`key_errors` of those tips.
    held
        (F, 88) bool keys held.
    origin
        (F, 10, 3) the positions the distance limit is measured from; default ``tips``.
    max_move_m, margin_m, geometry
        As above.

    Returns
    -------
    (F, 10, 3) float: a target for each subject, NaN elsewhere.
    """
    tips = np.asarray(tips, dtype=float).reshape(-1, TIPS, 3)
    origin = tips if origin is None else np.asarray(origin, dtype=float).reshape(tips.shape)
    held = np.asarray(held, dtype=bool)
    targets = np.full(tips.shape, np.nan)
    frame, key = np.nonzero(errors.omitted)
    if frame.size == 0:
        return targets
    frame_tips = tips[frame]  # (E, 10, 3)
    keys = np.repeat(key[:, None], TIPS, axis=1)
    surface = project_to_key_top(frame_tips, keys, geometry=geometry)
    distance = np.linalg.norm(surface - frame_tips, axis=-1)
    busy = _needed_tips(errors, held)[frame] | ~np.isfinite(distance)
    distance = np.where(busy, np.inf, distance)
    taken: set[tuple[int, int]] = set()
    for event in np.argsort(distance.min(axis=1), kind="stable"):
        f = int(frame[event])
        free = [t for t in np.argsort(distance[event], kind="stable") if (f, int(t)) not in taken]
        if not free or not np.isfinite(distance[event, free[0]]):
            continue
        tip = int(free[0])
        taken.add((f, tip))
        target = project_inside_key(
            frame_tips[event, tip], key[event], inset_m=margin_m, geometry=geometry
        )[0]
        target[2] -= geometry.press_threshold + margin_m
        if np.linalg.norm(target - origin[f, tip]) <= max_move_m:
            targets[f, tip] = target
    return targets


@dataclass(frozen=True)
class TargetSet:
    """IK targets of one pass.

    Attributes
    ----------
    targets
        (F, 10, 3) metres: the target of each subject fingertip, NaN for the others.
    omitted_set, wrong_set
        Targets set for omitted and for wrongly pressed keys.
    dropped
        Wrongly pressed keys whose target lay beyond the distance limit (an omitted key's
        dropped target is counted in ``omitted_dropped``).
    omitted_dropped
        Omitted keys with no target (none within the limit or no free fingertip).
    """

    targets: NDArray[np.float64]
    omitted_set: int
    wrong_set: int
    dropped: int
    omitted_dropped: int


def ik_targets(
    tips: ArrayLike,
    held: ArrayLike,
    *,
    origin: ArrayLike | None = None,
    max_move_m: float = 0.01,
    margin_m: float = 0.001,
    geometry: PianoGeometry = GRAND,
) -> TargetSet:
    """The IK targets of appendix A.2 for every inaccurate frame.

    Omitted keys are served first; a subject of a wrongly pressed key that already has a target
    on an omitted key keeps that one (it leaves the wrong key on its way). Targets farther than
    ``max_move_m`` from ``origin`` (default: ``tips``) are dropped.

    Parameters
    ----------
    tips
        (F, 10, 3) or (F, 2, 5, 3) fingertips in metres.
    held
        (F, 88) bool keys held by the MIDI.
    origin
        Same shape as ``tips``: where the 1 cm limit is measured from (the fitted tips).
    max_move_m, margin_m, geometry
        See :func:`omitted_key_targets` and :func:`wrong_press_exits`.

    Returns
    -------
    TargetSet
    """
    tips = np.asarray(tips, dtype=float).reshape(-1, TIPS, 3)
    origin = tips if origin is None else np.asarray(origin, dtype=float).reshape(tips.shape)
    held = np.asarray(held, dtype=bool)
    errors = key_errors(tips, held, geometry=geometry)
    omitted = omitted_key_targets(
        tips,
        errors,
        held,
        origin=origin,
        max_move_m=max_move_m,
        margin_m=margin_m,
        geometry=geometry,
    )
    wrong = wrong_press_targets(tips, errors, held, margin_m=margin_m, geometry=geometry)
    has_omitted = np.isfinite(omitted).all(axis=-1)
    has_wrong = np.isfinite(wrong).all(axis=-1) & ~has_omitted
    with np.errstate(invalid="ignore"):
        near = np.linalg.norm(wrong - origin, axis=-1) <= max_move_m
    keep_wrong = has_wrong & near
    targets = np.where(has_omitted[..., None], omitted, np.nan)
    targets = np.where(keep_wrong[..., None], wrong, targets)
    omitted_set = int(np.count_nonzero(has_omitted))
    return TargetSet(
        targets=targets,
        omitted_set=omitted_set,
        wrong_set=int(np.count_nonzero(keep_wrong)),
        dropped=int(np.count_nonzero(has_wrong & ~near)),
        omitted_dropped=int(np.count_nonzero(errors.omitted)) - omitted_set,
    )


# ---------------------------------------------------------------------------------------------
# The optimisation (eq. 1-3)


@dataclass
class _HandProblem:
    """One hand's share of the L-BFGS problem: B (frame) items with targets."""

    model: HandModel
    frames: NDArray[np.int64]  # (B,) frames optimised
    x0: torch.Tensor  # (B, D) initial variables
    transl: torch.Tensor  # (B, 3)
    betas: torch.Tensor  # (10,)
    targets: torch.Tensor  # (B, 5, 3) metres: subject targets, anchors elsewhere
    weights: torch.Tensor  # (B, 5): 1 / subjects in the frame (both hands), 0 for NaN tips
    theta_ext: torch.Tensor  # (E, D) the sequence around the items (constants)
    item_pos: torch.Tensor  # (B,) positions of the items in the extended sequence
    pair_first: torch.Tensor  # (P,) positions i whose pair (i, i + 1) are consecutive frames
    use_dofs: bool

    def joints(self, x: torch.Tensor) -> torch.Tensor:
        """(B, 21, 3) joints for variables ``x`` (B, D)."""
        if self.use_dofs:
            dofs = torch.cat([self.transl, x], dim=-1)
            return self.model.forward_dofs(dofs, self.betas).joints21
        return self.model(x[:, :3], x[:, 3:], self.betas, self.transl).joints21

    def loss_sums(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Sum over items of eq. 1 (mm^2) and over frame pairs of eq. 2's squared differences."""
        tips = self.joints(x)[:, list(FINGERTIPS)]
        error = ((tips - self.targets) * 1000.0).square().sum(-1)
        ik = (self.weights * error).sum()
        theta = self.theta_ext.index_copy(0, self.item_pos, x)
        step = theta[self.pair_first + 1] - theta[self.pair_first]
        return ik, step.square().sum()


def _variables(fit: Mapping[str, NDArray], hand: int, use_dofs: bool) -> NDArray[np.float32]:
    """(F, D) the optimised parameters Θ of one hand: rotation DoFs or orientation + pose."""
    if use_dofs:
        return fit["dofs"][:, hand, 3:]
    return np.concatenate([fit["global_orient"][:, hand], fit["pose"][:, hand]], axis=-1)


def _hand_problem(
    model: HandModel,
    fit: Mapping[str, NDArray],
    hand: int,
    frames: NDArray[np.int64],
    targets: NDArray[np.float64],
    weights: NDArray[np.float64],
    use_dofs: bool,
) -> _HandProblem:
    total = fit["pose"].shape[0]
    theta = _variables(fit, hand, use_dofs)
    ext = np.unique(np.concatenate([frames - 1, frames, frames + 1]))
    ext = ext[(ext >= 0) & (ext < total)]
    # Neighbours without finite parameters cannot anchor the smoothness term: leave them out.
    ext = ext[np.isfinite(theta[ext]).all(axis=-1) | np.isin(ext, frames)]
    pair_first = np.flatnonzero(np.diff(ext) == 1)
    device, dtype = model.device, model.dtype

    def tensor(value: ArrayLike) -> torch.Tensor:
        return torch.as_tensor(np.asarray(value), dtype=dtype, device=device)

    theta_ext = theta[ext].astype(np.float64)
    if use_dofs:
        # The wrist hinges wrap at +-pi: unwrap them so that eq. 2 sees the true differences.
        theta_ext[:, :3] = np.unwrap(theta_ext[:, :3], axis=0)
    item_pos = np.searchsorted(ext, frames)
    transl = fit["dofs"][frames, hand, :3] if use_dofs else fit["transl"][frames, hand]
    return _HandProblem(
        model=model,
        frames=frames,
        x0=tensor(theta_ext[item_pos]),
        transl=tensor(transl),
        betas=tensor(fit["betas"][hand]),
        targets=tensor(np.nan_to_num(targets)),
        weights=tensor(weights),
        theta_ext=tensor(theta_ext),
        item_pos=torch.as_tensor(item_pos, device=device),
        pair_first=torch.as_tensor(pair_first, device=device),
        use_dofs=use_dofs,
    )


def _problems(
    models: tuple[HandModel, HandModel],
    fit: Mapping[str, NDArray],
    tips: NDArray[np.float64],
    targets: NDArray[np.float64],
    use_dofs: bool,
) -> list[_HandProblem]:
    """The L-BFGS problem of one pass: each hand's frames with a target, their tips' goals.

    A corrected hand's subject tips aim at their targets and its other tips at where they are
    (so only what must move moves); each frame's terms are divided by its number of subjects
    (eq. 1's normaliser).
    """
    tips = tips.reshape(-1, 2, TIPS_PER_HAND, 3)
    targets = targets.reshape(tips.shape)
    subject = np.isfinite(targets).all(axis=-1)  # (F, 2, 5)
    subjects_per_frame = subject.reshape(len(tips), -1).sum(axis=1)
    finite = _finite_params(fit)
    problems = []
    for hand, model in enumerate(models):
        frames = np.flatnonzero(subject[:, hand].any(axis=-1) & finite[:, hand])
        if frames.size == 0:
            continue
        goal = np.where(subject[frames, hand][..., None], targets[frames, hand], tips[frames, hand])
        weight = np.isfinite(goal).all(axis=-1) / subjects_per_frame[frames, None]
        problems.append(_hand_problem(model, fit, hand, frames, goal, weight, use_dofs))
    return problems


def _optimise(
    problems: list[_HandProblem],
    *,
    smooth_lambda: float,
    iterations: int,
    progress: Progress,
) -> list[torch.Tensor]:
    """Minimise eq. 3 over all items of both hands at once with L-BFGS; the new variables."""
    sizes = [p.x0.shape[0] for p in problems]
    x = torch.cat([p.x0 for p in problems]).clone().requires_grad_(True)
    frames = len(np.unique(np.concatenate([p.frames for p in problems])))
    optimizer = torch.optim.LBFGS(
        [x],
        lr=1.0,
        max_iter=iterations,
        max_eval=iterations * 2,
        history_size=20,
        tolerance_grad=1e-10,
        tolerance_change=1e-12,
        line_search_fn="strong_wolfe",
    )
    evaluations = 0

    def closure() -> torch.Tensor:
        nonlocal evaluations
        progress(min(evaluations / (iterations * 1.25), 1.0), "MIDI-based IK: optimising")
        evaluations += 1
        optimizer.zero_grad()
        ik = x.new_zeros(())
        smooth = x.new_zeros(())
        for problem, part in zip(problems, torch.split(x, sizes), strict=True):
            ik_sum, smooth_sum = problem.loss_sums(part)
            ik, smooth = ik + ik_sum, smooth + smooth_sum
        loss = (ik + smooth_lambda * _MM2_PER_M2 * smooth) / frames
        loss.backward()
        return loss

    optimizer.step(closure)
    return [part.detach() for part in torch.split(x, sizes)]


# ---------------------------------------------------------------------------------------------
# The stage


@dataclass(frozen=True)
class IKResult:
    """What :func:`run_ik` gives: the corrected motion and what was done to it.

    Attributes
    ----------
    joints
        (F, 2, 21, 3) float32 metres; the fit's own joints in frames not corrected.
    global_orient, pose, transl, betas
        The hand parameters, shaped as in the fit (``transl`` and ``betas`` unchanged).
    dofs
        (F, 2, 27) float32 when the fit had them, else ``None``.
    corrected
        (F,) bool: frames whose parameters IK changed.
    targets
        (F, 2, 5, 3) float32 metres: each fingertip's IK target, NaN where it had none (the
        last one it got over the passes; kept for frames put back, for the app to show).
    extra
        The fit's other arrays, passed through unchanged.
    wrong_presses, omissions
        Wrongly pressed and omitted (frame, key) pairs before IK.
    wrong_presses_fixed, omissions_fixed
        Of those, how many are gone after IK.
    new_errors
        (frame, key) errors after IK that were not there before.
    targets_dropped
        First pass: wrongly pressed keys whose exit lay beyond ``max_move_m``, and omitted keys
        that got no target (beyond the limit, or no free fingertip).
    frames_reverted
        Frames put back as fitted: IK left more key errors in them than before, or moved a
        fingertip beyond ``max_move_m``.
    max_tip_move_m
        The largest distance any fingertip moved, metres.
    """

    joints: NDArray[np.float32]
    global_orient: NDArray[np.float32]
    pose: NDArray[np.float32]
    transl: NDArray[np.float32]
    betas: NDArray[np.float32]
    dofs: NDArray[np.float32] | None
    corrected: NDArray[np.bool_]
    targets: NDArray[np.float32]
    extra: Mapping[str, NDArray]
    wrong_presses: int
    omissions: int
    wrong_presses_fixed: int
    omissions_fixed: int
    new_errors: int
    targets_dropped: int
    frames_reverted: int
    max_tip_move_m: float

    def arrays(self) -> dict[str, NDArray]:
        """The arrays of ``results/ik.npz``."""
        arrays: dict[str, NDArray] = dict(self.extra)
        arrays.update(
            joints=self.joints,
            global_orient=self.global_orient,
            pose=self.pose,
            transl=self.transl,
            betas=self.betas,
            corrected=self.corrected,
            targets=self.targets,
        )
        if self.dofs is not None:
            arrays["dofs"] = self.dofs
        return arrays

    def summary(self) -> dict[str, Any]:
        """Plain numbers for the stage record."""
        return {
            "frames": int(self.corrected.size),
            "frames_corrected": int(np.count_nonzero(self.corrected)),
            "wrong_presses": self.wrong_presses,
            "wrong_presses_fixed": self.wrong_presses_fixed,
            "omissions": self.omissions,
            "omissions_fixed": self.omissions_fixed,
            "new_errors": self.new_errors,
            "targets_dropped": self.targets_dropped,
            "frames_reverted": self.frames_reverted,
            "max_tip_move_mm": round(self.max_tip_move_m * 1000.0, 3),
        }

    def summary_lines(self) -> list[str]:
        """One or two lines for the command line's report."""
        s = self.summary()
        lines = [
            f"{s['frames_corrected']} of {s['frames']} frames corrected: "
            f"{s['wrong_presses_fixed']} of {s['wrong_presses']} wrongly pressed and "
            f"{s['omissions_fixed']} of {s['omissions']} omitted keys fixed, "
            f"{s['new_errors']} new key errors; "
            f"fingertips moved up to {s['max_tip_move_mm']:.1f} mm"
        ]
        if s["targets_dropped"] or s["frames_reverted"]:
            lines.append(
                f"{s['targets_dropped']} targets dropped (beyond the move limit), "
                f"{s['frames_reverted']} frames put back as fitted"
            )
        return lines


def run_ik(
    fit: Mapping[str, ArrayLike],
    notes_on_common_timeline: Notes,
    fps: float,
    *,
    geometry: PianoGeometry = GRAND,
    max_move_m: float = 0.01,
    smooth_lambda: float = 0.0005,
    iterations: int = 100,
    margin_m: float = 0.001,
    passes: int = 2,
    progress: Progress | None = None,
    device: torch.device | str | None = None,
    cpu_threads: int | None = 1,
) -> IKResult:
    """Correct a fitted two-hand motion against the MIDI (appendix A.2).

    Parameters
    ----------
    fit
        The fit arrays (module docstring; other arrays pass through to the result). A (frame,
        hand) whose parameters are not all finite is left alone.
    notes_on_common_timeline
        The performance's notes, shifted onto the common timeline
        (``notes.shifted(session.sync.midi_offset_s)``).
    fps
        Frames per second of the common timeline (frame ``f`` at ``t = f / fps``).
    geometry
        The keyboard.
    max_move_m
        Targets farther than this from the fitted fingertip are dropped (1 cm), and no
        fingertip ends farther than this from where it was fitted.
    smooth_lambda
        Eq. 3's lambda, for the IK term in m^2 and Θ in radians (0.0005).
    iterations
        L-BFGS iterations per pass (the paper runs 100).
    margin_m
        How far past the press depth (and inside a key's edges) a target lies, metres.
    passes
        Rounds of targets and optimisation. Each later one starts from the result of the one
        before, sets targets for what is still wrong, aims a tip that fell short past its
        target by what it lacked, and measures the distance limit from the fitted tips.
    progress
        Reports and cancellation (nothing is written here in any case).
    device
        Torch device; default CUDA when available.
    cpu_threads
        Torch CPU threads while IK runs on the CPU (restored after); ``None`` leaves torch's
        setting. One is fastest for these small batches (``docs/midi_ik.md``).

    Returns
    -------
    IKResult

    Raises
    ------
    InputError
        The fit arrays are missing or have the wrong shapes.
    """
    progress = progress or no_progress()
    arrays = check_fit_arrays(fit)
    extra = {k: np.asarray(v) for k, v in fit.items() if k not in arrays and k not in _IK_KEYS}
    device = _resolve_device(device)
    held = piano_roll(notes_on_common_timeline, fps, arrays["joints"].shape[0])
    options = _Options(geometry, max_move_m, smooth_lambda, iterations, margin_m, passes)
    with _torch_threads(device, cpu_threads):
        return _run(arrays, extra, held, _models(device), options, progress)


_IK_KEYS = ("corrected", "targets")


@dataclass(frozen=True)
class _Options:
    geometry: PianoGeometry
    max_move_m: float
    smooth_lambda: float
    iterations: int
    margin_m: float
    passes: int


def _tips(joints: NDArray) -> NDArray[np.float64]:
    """(F, 2, 21, 3) joints -> (F, 10, 3) fingertips, left hand first."""
    return joints[:, :, list(FINGERTIPS)].reshape(len(joints), TIPS, 3).astype(np.float64)


def _run(
    arrays: dict[str, NDArray],
    extra: dict[str, NDArray],
    held: NDArray[np.bool_],
    models: tuple[HandModel, HandModel],
    options: _Options,
    progress: Progress,
) -> IKResult:
    """The passes of :func:`run_ik` on checked arrays and the held keys (F, 88)."""
    frames = len(held)
    progress(0.0, "MIDI-based IK: finding key errors")
    origin = _model_joints(models, arrays, np.ones((frames, 2), dtype=bool))
    origin_tips = _tips(origin)
    state: dict[str, NDArray] = {key: value.copy() for key, value in arrays.items()}
    state["joints"] = origin.astype(np.float32)
    state["changed"] = np.zeros((frames, 2), dtype=bool)  # (frame, hand) pairs IK moved
    targets = np.full((frames, TIPS, 3), np.nan)
    had_target = np.zeros((frames, TIPS), dtype=bool)
    dropped = 0
    for index in range(options.passes):
        tips = _tips(state["joints"])
        found = ik_targets(
            tips,
            held,
            origin=origin_tips,
            max_move_m=options.max_move_m,
            margin_m=options.margin_m,
            geometry=options.geometry,
        )
        dropped = found.dropped + found.omitted_dropped if index == 0 else dropped
        has = np.isfinite(found.targets).all(axis=-1)
        aim = _aim_past_shortfall(
            found.targets, tips, origin_tips, has & had_target, options.max_move_m
        )
        problems = _problems(models, state, tips, aim, "dofs" in arrays)
        if not problems:
            break
        targets[has] = found.targets[has]
        had_target |= has
        solved = _optimise(
            problems,
            smooth_lambda=options.smooth_lambda,
            iterations=options.iterations,
            progress=progress.part(index / options.passes, (index + 1) / options.passes),
        )
        for problem, x in zip(problems, solved, strict=True):
            _apply(state, problem, models.index(problem.model), x)
    progress(1.0, "MIDI-based IK: done")
    reverted = _put_back_worse_frames(state, arrays, origin, held, options)
    return _result(arrays, extra, state, origin, held, targets, dropped, reverted, options)


def _apply(state: dict[str, NDArray], problem: _HandProblem, hand: int, x: torch.Tensor) -> None:
    """Write one hand's optimised variables (and the joints they give) into ``state``."""
    frames = problem.frames
    with torch.no_grad():
        joints = problem.joints(x).cpu().numpy()
        if problem.use_dofs:
            dofs = torch.cat([problem.transl, x], dim=-1)
            orient, pose, _ = dofs_to_pose(dofs, problem.model.dof_frames)
            dofs = dofs.cpu().numpy()
            dofs[:, 3:6] = np.angle(np.exp(1j * dofs[:, 3:6]))  # back into (-pi, pi]
            state["dofs"][frames, hand] = dofs
        else:
            orient, pose = x[:, :3], x[:, 3:]
    state["global_orient"][frames, hand] = orient.cpu().numpy()
    state["pose"][frames, hand] = pose.cpu().numpy()
    state["joints"][frames, hand] = joints
    state["changed"][frames, hand] = True


def _aim_past_shortfall(
    targets: NDArray[np.float64],
    tips: NDArray[np.float64],
    origin: NDArray[np.float64],
    again: NDArray[np.bool_],
    max_move_m: float,
) -> NDArray[np.float64]:
    """Where the optimisation should pull each subject tip (F, 10, 3).

    Eq. 2 holds a corrected frame back towards its uncorrected neighbours, so a tip stops short
    of its target. A tip that is a subject again after a pass (``again``, (F, 10)) is aimed past
    its target by the distance it still lacks, but never farther than ``max_move_m`` from its
    fitted position ``origin``.
    """
    aim = targets.copy()
    offset = 2.0 * targets[again] - tips[again] - origin[again]
    length = np.linalg.norm(offset, axis=-1, keepdims=True)
    aim[again] = origin[again] + offset * np.minimum(1.0, max_move_m / np.maximum(length, 1e-12))
    return aim


def _put_back_worse_frames(
    state: dict[str, NDArray],
    arrays: dict[str, NDArray],
    origin: NDArray[np.float64],
    held: NDArray[np.bool_],
    options: _Options,
) -> int:
    """Restore the fitted parameters of corrected frames that IK made worse; how many.

    Worse: more wrong plus omitted keys than before, or a fingertip moved beyond the limit.
    """
    before = key_errors(_tips(origin), held, geometry=options.geometry).frame_errors
    after = key_errors(_tips(state["joints"]), held, geometry=options.geometry).frame_errors
    moved = np.linalg.norm(_tips(state["joints"]) - _tips(origin), axis=-1)
    too_far = (np.nan_to_num(moved) > options.max_move_m * (1 + 1e-4)).any(axis=1)
    worse = state["changed"].any(axis=1) & ((after > before) | too_far)
    for key in ("global_orient", "pose", "dofs"):
        if key in state:
            state[key][worse] = arrays[key][worse]
    state["joints"][worse] = origin[worse]
    state["changed"][worse] = False
    return int(np.count_nonzero(worse))


def _result(
    arrays: dict[str, NDArray],
    extra: dict[str, NDArray],
    state: dict[str, NDArray],
    origin: NDArray[np.float64],
    held: NDArray[np.bool_],
    targets: NDArray[np.float64],
    dropped: int,
    reverted: int,
    options: _Options,
) -> IKResult:
    """The result: the fit's own joints where nothing changed, and the counts."""
    changed = state["changed"]
    corrected = changed.any(axis=1)
    joints = np.where(changed[:, :, None, None], state["joints"], arrays["joints"])
    before = key_errors(_tips(arrays["joints"]), held, geometry=options.geometry)
    after = key_errors(_tips(joints), held, geometry=options.geometry)
    moved = np.linalg.norm(_tips(joints) - _tips(origin), axis=-1)[corrected]
    return IKResult(
        joints=joints.astype(np.float32),
        global_orient=state["global_orient"],
        pose=state["pose"],
        transl=arrays["transl"],
        betas=arrays["betas"],
        dofs=state.get("dofs"),
        corrected=corrected.copy(),
        targets=targets.reshape(len(held), 2, TIPS_PER_HAND, 3).astype(np.float32),
        extra=extra,
        wrong_presses=int(np.count_nonzero(before.wrong)),
        omissions=int(np.count_nonzero(before.omitted)),
        wrong_presses_fixed=int(np.count_nonzero(before.wrong & ~after.wrong)),
        omissions_fixed=int(np.count_nonzero(before.omitted & ~after.omitted)),
        new_errors=int(
            np.count_nonzero(after.wrong & ~before.wrong)
            + np.count_nonzero(after.omitted & ~before.omitted)
        ),
        targets_dropped=dropped,
        frames_reverted=reverted,
        max_tip_move_m=float(np.nanmax(moved, initial=0.0)),
    )


def write_ik(session_root: str | os.PathLike[str], result: IKResult) -> Path:
    """Write ``results/ik.npz`` atomically; returns its path.

    Keys: those of ``fit.npz`` (``dofs`` when present, and any others passed through) plus
    ``corrected`` (F,) bool and ``targets`` (F, 2, 5, 3) float32, NaN where a fingertip had no
    target.
    """
    path = results_file(Path(session_root), IK_FILE)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        np.savez(tmp, **result.arrays())
    return path
