"""Measure a detector profile from demo sessions with videos, ground truth and real detections.

    python scripts/calibrate_detector_profile.py SESSION... --out PROFILE.json [--markdown MD]

Each session is made by ``main.py demo OUT --size 1280x720 --seconds 6 --seed N`` and detected
by ``main.py detect OUT``. Against the truth (``ground_truth/joints3d.npz`` on the common
timeline, ``ground_truth/sync.json`` for the cameras' true offsets):

1. every camera frame's detected hands are matched to the projected true hands: a hand found
   under its own label, under the other one (swapped), under both (doubled), or not at all;
2. with the swaps undone, the landmarks are resampled onto the common timeline and
   triangulated; the median of ``R_j^T (landmark - joint)`` over the frames is the 3D offset of
   each joint in its own frame (``joint_frames``);
3. the 2D error against the projection of ``joint + R_j @ offset_j`` is split into the hand's
   shared shift (median over its landmarks) and each joint's own error, whose radial size is fit
   per joint and view-angle bin by a mixture of a core and a tail Gaussian;
4. the events' runs over frames give each event's Markov chain per view-angle bin.

``--markdown`` writes the tables that docs/synthetic.md, "Detections", shows. Only tuning
material may be measured on (Für Elise seeds 1-20, the pieces of ``resources/midi``).
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.core.errors import InputError  # noqa: E402
from pipeline.core.skeleton import FINGERTIPS, HANDS, JOINT_NAMES, JOINTS  # noqa: E402
from pipeline.data.calibration import Calibration, load_calibration  # noqa: E402
from pipeline.data.detector_profile import (  # noqa: E402
    EVENTS,
    REFERENCE_WIDTH_PX,
    DetectorProfile,
    EventChain,
    joint_frames,
    view_angles,
    write_profile,
)
from pipeline.data.keypoints2d import load_keypoints2d  # noqa: E402
from pipeline.data.session import load_session  # noqa: E402
from pipeline.reconstruction.triangulation import triangulate  # noqa: E402
from pipeline.synthetic.detections import joints_at_video_frames  # noqa: E402
from pipeline.synthetic.realistic_detections import (  # noqa: E402
    DOUBLE,
    MISS,
    OK,
    SWAP,
    classify_hands,
    detect_realistic,
    undo_swaps,
)

#: The view-angle bins' edges, degrees (0: the camera looks at the back of the hand).
VIEW_ANGLE_EDGES_DEG = (0.0, 30.0, 45.0, 60.0, 75.0, 180.0)
#: Fewest errors a (bin, joint) cell needs for its own fit; with fewer it takes the joint's.
MIN_CELL = 60
#: The cumulative probabilities at which hand scores are recorded.
SCORE_LEVELS = np.linspace(0.0, 1.0, 21)
#: Pieces and seeds held out of tuning: measuring on them is refused.
HELD_OUT_PIECES = ("Sonata H. 186", "Mazurka op. 6 no. 2")
HELD_OUT_SEED = 100
#: A 2D error component beyond this many core sigmas is left out of the correlation times.
CORE_LIMIT = 3.0


@dataclass
class Pooled:
    """Everything measured, pooled over the sessions' cameras."""

    offsets: list[np.ndarray] = field(default_factory=list)  # (F, 2, 21, 3) local, metres
    pressing: list[np.ndarray] = field(default_factory=list)  # (F, 2, 5) fingertips pressing
    radial: list[np.ndarray] = field(default_factory=list)  # (N, 21) px at 1920
    radial_bin: list[np.ndarray] = field(default_factory=list)  # (N,)
    lag: list[np.ndarray] = field(default_factory=list)  # (M, 2) standardized pairs
    shift: list[np.ndarray] = field(default_factory=list)  # (N, 2) px at 1920
    shift_bin: list[np.ndarray] = field(default_factory=list)
    shift_lag: list[np.ndarray] = field(default_factory=list)  # (M, 2)
    sequences: dict[str, list[tuple[np.ndarray, np.ndarray]]] = field(
        default_factory=lambda: {name: [] for name in EVENTS}
    )
    scores: dict[str, list[np.ndarray]] = field(
        default_factory=lambda: {"correct": [], "wrong": []}
    )
    cameras: list[dict] = field(default_factory=list)
    sessions: list[dict] = field(default_factory=list)
    raw_error: list[np.ndarray] = field(default_factory=list)  # (N, 21) px at 1920, vs joints


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sessions", nargs="+")
    parser.add_argument("--out", required=True)
    parser.add_argument("--markdown", help="write the docs' tables here")
    parser.add_argument("--detector", default="mediapipe_hands")
    args = parser.parse_args(argv)
    try:
        pooled = Pooled()
        edges = np.radians(VIEW_ANGLE_EDGES_DEG)
        for folder in args.sessions:
            measure_offsets(Path(folder), pooled)
        offset = robust_offsets(pooled)
        for folder in args.sessions:
            measure_2d_and_events(Path(folder), offset, edges, pooled)
        profile = build_profile(args.detector, edges, offset, pooled)
        pressing = robust_pressing_offsets(pooled, offset)
        reach = pressing_reach(pooled, pressing)
        profile = replace(profile, pressing_offset_m=pressing, pressing_reach_m=reach)
        profile = match_correlation_times(profile, [Path(f) for f in args.sessions], pooled)
        write_profile(args.out, profile)
        if args.markdown:
            Path(args.markdown).write_text(markdown(profile, pooled), encoding="utf-8")
    except InputError as error:
        print(f"calibrate_detector_profile: {error}", file=sys.stderr)
        return 2
    print(f"calibrate_detector_profile: wrote {args.out}", file=sys.stderr)
    return 0


# ----------------------------------------------------------------------------------------------
# Reading a session


@dataclass(frozen=True)
class Material:
    """One session's truth and detections."""

    name: str
    cameras: tuple[str, ...]
    calibration: Calibration
    joints: np.ndarray  # (F, 2, 21, 3) common timeline
    offsets: dict[str, float]
    xy: dict[str, np.ndarray]  # (F_c, 2, 21, 2)
    score: dict[str, np.ndarray]  # (F_c, 2, 21)


def read_material(folder: Path) -> Material:
    session = load_session(folder)
    described = json.dumps(session.to_json_dict(), ensure_ascii=False)
    seed = session.to_json_dict().get("synthetic", {}).get("seed")
    if any(piece in described for piece in HELD_OUT_PIECES) or (
        isinstance(seed, int) and seed >= HELD_OUT_SEED
    ):
        raise InputError(folder, "is held-out material (not for tuning): refused")
    if session.to_json_dict().get("synthetic") is None or not session.ground_truth_dir.is_dir():
        raise InputError(folder, "is not a demo session with ground truth")
    calibration = load_calibration(session.calibration_path, session.cameras)
    keypoints = load_keypoints2d(session.keypoints2d_path, session.cameras)
    with np.load(session.ground_truth_dir / "joints3d.npz") as truth:
        joints = np.asarray(truth["xyz"], dtype=np.float64)
    sync = json.loads((session.ground_truth_dir / "sync.json").read_text(encoding="utf-8"))
    return Material(
        name=folder.name,
        cameras=tuple(session.cameras),
        calibration=calibration,
        joints=joints,
        offsets={c: float(v) for c, v in sync["camera_offsets"].items()},
        xy={c: np.asarray(keypoints[c].xy, np.float64) for c in session.cameras},
        score={c: np.asarray(keypoints[c].score, np.float64) for c in session.cameras},
    )


def camera_views(m: Material, camera: str):
    """The true joints each video frame shows, their projection, and the hands' outcomes."""
    cam = m.calibration[camera]
    frames = len(m.xy[camera])
    seen = joints_at_video_frames(m.joints, m.offsets[camera], frames)
    true_xy = cam.project(seen)
    outcomes = classify_hands(m.xy[camera], true_xy, cam.size)
    return cam, seen, true_xy, outcomes


# ----------------------------------------------------------------------------------------------
# 3D offsets


def measure_offsets(folder: Path, pooled: Pooled) -> None:
    """Triangulate the swap-corrected landmarks; pool their offsets in the joints' frames."""
    m = read_material(folder)
    frames = len(m.joints)
    xy = np.full((len(m.cameras), frames, HANDS, JOINTS, 2), np.nan)
    score = np.zeros((len(m.cameras), frames, HANDS, JOINTS))
    for c, camera in enumerate(m.cameras):
        _, _, _, outcomes = camera_views(m, camera)
        fixed_xy, fixed_score = undo_swaps(m.xy[camera], m.score[camera], outcomes)
        xy[c], score[c] = on_common_timeline(fixed_xy, fixed_score, m.offsets[camera], frames)
    result = triangulate(xy, score, m.calibration.ordered(m.cameras))
    frames_r = joint_frames(m.joints)
    local = np.einsum("fhjba,fhjb->fhja", frames_r, result.xyz - m.joints)
    pooled.offsets.append(local)
    pooled.pressing.append(m.joints[:, :, list(FINGERTIPS), 2] < PRESSING_TIP_Z_M)


def on_common_timeline(xy, score, offset: float, frames: int):
    """Sample a camera's detections at the common frames (linear between video frames)."""
    video = np.arange(frames) + offset
    lo = np.floor(video).astype(np.int64)
    w = (video - lo)[:, None, None, None]
    valid = (lo >= 0) & (lo + 1 < len(xy))
    lo_c, hi_c = np.clip(lo, 0, len(xy) - 1), np.clip(lo + 1, 0, len(xy) - 1)
    sampled = xy[lo_c] * (1 - w) + xy[hi_c] * w
    sampled[~valid] = np.nan
    s = np.minimum(score[lo_c], score[hi_c])
    s[~valid] = 0.0
    s[np.isnan(sampled[..., 0])] = 0.0
    return sampled, s


#: A true fingertip this far below the white keys' tops (metres) is pressing a key.
PRESSING_TIP_Z_M = -0.002


#: A finger needs this many pressing samples for its own pressing offset.
MIN_PRESSING_SAMPLES = 30


def robust_pressing_offsets(pooled: Pooled, offset: np.ndarray) -> np.ndarray:
    """``(2, 5, 3)`` the fingertips' median local offset while they press a key, both hands
    pooled (their frames are mirrored, so a component means the same in both); a finger with
    too few samples keeps its all-frame ``offset`` (2, 21, 3)."""
    local = np.concatenate(pooled.offsets)[:, :, list(FINGERTIPS)]  # (N, 2, 5, 3)
    pressing = np.concatenate(pooled.pressing)
    local[np.linalg.norm(local, axis=-1) > 0.06] = np.nan
    local[~pressing] = np.nan
    both = local.reshape(-1, len(FINGERTIPS), 3)  # (2N, 5, 3)
    count = np.isfinite(both).all(axis=-1).sum(axis=0)  # (5,)
    result = np.array(offset[:, list(FINGERTIPS)], dtype=np.float64)
    for finger in np.flatnonzero(count >= MIN_PRESSING_SAMPLES):
        result[:, finger] = np.nanmedian(both[:, finger], axis=0)
    return result


def pressing_reach(pooled: Pooled, pressing_offset: np.ndarray) -> float:
    """The 90th percentile (metres) of a pressing fingertip's distance from where its pressing
    offset puts it."""
    local = np.concatenate(pooled.offsets)[:, :, list(FINGERTIPS)]
    pressing = np.concatenate(pooled.pressing)
    distance = np.linalg.norm(local - pressing_offset, axis=-1)[pressing]
    return float(np.percentile(distance[np.isfinite(distance)], 90))


def robust_offsets(pooled: Pooled) -> np.ndarray:
    """``(2, 21, 3)`` the median local offset per hand, joint and axis."""
    local = np.concatenate(pooled.offsets)
    # A joint off by more than 6 cm is a triangulation gone wrong, not the detector's bias.
    far = np.linalg.norm(local, axis=-1) > 0.06
    local[far] = np.nan
    return np.nan_to_num(np.nanmedian(local, axis=0))


# ----------------------------------------------------------------------------------------------
# 2D errors and events


def measure_2d_and_events(folder: Path, offset, edges, pooled: Pooled) -> None:
    m = read_material(folder)
    offsets_profile = _offset_only_profile(offset, edges)
    pooled.sessions.append(_describe(folder, m))
    for camera in m.cameras:
        cam, seen, true_xy, outcomes = camera_views(m, camera)
        scale = REFERENCE_WIDTH_PX / cam.size[0]
        biased = cam.project(offsets_profile.landmarks(seen))
        bins = offsets_profile.angle_bin(view_angles(seen, cam.center))  # (F, 2)
        fixed_xy, _ = undo_swaps(m.xy[camera], m.score[camera], outcomes)
        error = (fixed_xy - biased) * scale  # (F, 2, 21, 2)
        shift = _hand_shift(error)
        residual = error - shift[:, :, None]
        found = outcomes.source >= 0
        radial = np.linalg.norm(residual, axis=-1)
        pooled.radial.append(radial[found])
        pooled.radial_bin.append(bins[found])
        pooled.raw_error.append(np.linalg.norm(fixed_xy - true_xy, axis=-1)[found] * scale)
        pooled.shift.append(shift[found])
        pooled.shift_bin.append(bins[found])
        pooled.lag.append(_lag_pairs(residual, radial))
        pooled.shift_lag.append(_shift_pairs(shift, found))
        _event_sequences(outcomes, bins, pooled)
        _scores(outcomes, m.score[camera], pooled)
        pooled.cameras.append(_camera_row(m.name, camera, cam, outcomes, radial, fixed_xy, true_xy))


def _offset_only_profile(offset, edges) -> DetectorProfile:
    bins = len(edges) - 1
    chain = EventChain(np.zeros(bins), 1.0, np.zeros(bins))
    return DetectorProfile(
        detector="offsets",
        view_angle_edges_rad=edges,
        offset_m=offset,
        sigma_px=np.ones((bins, JOINTS)),
        tail_share=np.zeros((bins, JOINTS)),
        tail_scale=np.ones((bins, JOINTS)),
        joint_noise_frames=0.0,
        hand_shift_px=np.zeros(bins),
        hand_shift_frames=0.0,
        events=dict.fromkeys(EVENTS, chain),
        score_levels=np.array([0.0, 1.0]),
        score_quantiles={"correct": np.array([0.0, 1.0]), "wrong": np.array([0.0, 1.0])},
    )


def _lag_pairs(residual, radial) -> np.ndarray:
    """Consecutive frames' per-axis errors of one joint, scaled by its median (core only)."""
    scale = np.nanmedian(radial, axis=0) / 1.1774  # (2, 21): rough core sigma per axis
    z = residual / scale[None, :, :, None]
    a, b = z[:-1].reshape(-1), z[1:].reshape(-1)
    keep = np.isfinite(a) & np.isfinite(b) & (np.abs(a) < CORE_LIMIT) & (np.abs(b) < CORE_LIMIT)
    return np.stack([a[keep], b[keep]], axis=1)


def _shift_pairs(shift, found) -> np.ndarray:
    both = found[:-1] & found[1:]
    a, b = shift[:-1][both].reshape(-1), shift[1:][both].reshape(-1)
    keep = np.isfinite(a) & np.isfinite(b)
    return np.stack([a[keep], b[keep]], axis=1)


def _event_sequences(outcomes, bins, pooled: Pooled) -> None:
    """Per true hand: the event's state over the frames where it can be judged."""
    for h in range(HANDS):
        outcome = outcomes.outcome[:, h]
        visible = outcomes.visible[:, h]
        detected = visible & (outcome != MISS)
        judged = {"miss": visible, "swap": detected, "double": detected}
        state = {"miss": outcome == MISS, "swap": outcome == SWAP, "double": outcome == DOUBLE}
        for name in EVENTS:
            # Unjudged frames are dropped; the chain's time runs on over them (a gap, not a run's
            # end): a hand swapped before a miss is mostly still swapped after it.
            keep = judged[name]
            pooled.sequences[name].append((state[name][keep], bins[keep, h]))


def _scores(outcomes, score, pooled: Pooled) -> None:
    for h in range(HANDS):
        source = outcomes.source[:, h]
        rows = source >= 0
        values = score[np.nonzero(rows)[0], source[rows], 0]
        outcome = outcomes.outcome[rows, h]
        pooled.scores["correct"].append(values[outcome == OK])
        pooled.scores["wrong"].append(values[(outcome == SWAP) | (outcome == DOUBLE)])


def _describe(folder: Path, m: Material) -> dict:
    data = load_session(folder).to_json_dict()
    cam = m.calibration[m.cameras[0]]
    return {
        "session": folder.name,
        "piece": data.get("name", ""),
        "seed": data.get("synthetic", {}).get("seed"),
        "size": f"{cam.size[0]}x{cam.size[1]}",
        "frames": len(m.joints),
    }


def _camera_row(session, camera, cam, outcomes, radial, fixed_xy, true_xy) -> dict:
    """One camera's figures for the docs' table; errors at 1280 px width, as issue 12 gives them."""
    visible = outcomes.visible
    outcome = outcomes.outcome
    detected = visible & (outcome != MISS)
    to_1280 = 1280.0 / cam.size[0]
    raw = np.linalg.norm(fixed_xy - true_xy, axis=-1)[outcomes.source >= 0] * to_1280
    labels = outcomes.label_hand
    del radial
    return {
        "session": session,
        "camera": camera,
        "width": cam.size[0],
        "both_found": float(np.mean(np.all(outcome != MISS, axis=1))),
        "miss": float(np.mean(outcome[visible] == MISS)),
        "swap": float(np.sum(outcome[detected] == SWAP) / max(detected.sum(), 1)),
        "double": float(np.sum(outcome[detected] == DOUBLE) / max(detected.sum(), 1)),
        "stray": int(np.sum(np.isfinite(fixed_xy[:, :, 0, 0]) & (labels < 0))),
        "median_px_1280": float(np.nanmedian(raw)),
        "p90_px_1280": float(np.nanpercentile(raw, 90)),
    }


# ----------------------------------------------------------------------------------------------
# Fits


def fit_core_and_tail(r: np.ndarray) -> tuple[float, float, float]:
    """A two-Rayleigh mixture fit to radial errors ``r`` (px): core sigma, tail share, scale.

    Per image axis a Gaussian of the core sigma with probability ``1 - share``, else one of
    ``sigma * scale``; expectation-maximization from the median's sigma."""
    r = r[np.isfinite(r)]
    s1 = max(float(np.median(r)) / 1.1774, 1e-3)
    s2, w = 4.0 * s1, 0.1
    for _ in range(200):
        p1 = (1 - w) * _rayleigh(r, s1)
        p2 = w * _rayleigh(r, s2)
        g = p2 / np.maximum(p1 + p2, 1e-300)
        w = float(np.clip(g.mean(), 1e-4, 0.9))
        s1 = max(math.sqrt(np.sum((1 - g) * r * r) / (2 * max(np.sum(1 - g), 1e-9))), 1e-3)
        s2 = max(math.sqrt(np.sum(g * r * r) / (2 * max(np.sum(g), 1e-9))), s1)
    return s1, w, s2 / s1


def _rayleigh(r, s):
    return r / (s * s) * np.exp(-0.5 * (r / s) ** 2)


def _correlation_frames(pairs: np.ndarray) -> float:
    """The AR(1) time constant (frames) from lag-1 pairs."""
    if len(pairs) < 10:
        return 0.0
    rho = float(np.corrcoef(pairs[:, 0], pairs[:, 1])[0, 1])
    rho = min(max(rho, 0.01), 0.995)
    return -1.0 / math.log(rho)


def fit_chain(sequences, bins: int) -> EventChain:
    """Enter probability per bin, mean run length and share per bin, from state sequences."""
    enter_n, enter_d = np.zeros(bins), np.zeros(bins)
    share_n, share_d = np.zeros(bins), np.zeros(bins)
    runs = []
    for state, b in sequences:
        np.add.at(share_n, b, state)
        np.add.at(share_d, b, 1)
        if len(state) < 2:
            continue
        prev, cur, cur_bin = state[:-1], state[1:], b[1:]
        np.add.at(enter_d, cur_bin[~prev], 1)
        np.add.at(enter_n, cur_bin[~prev & cur], 1)
        runs.extend(_run_lengths(state))
    pooled_enter = enter_n.sum() / max(enter_d.sum(), 1)
    enter = np.where(enter_d >= 30, enter_n / np.maximum(enter_d, 1), pooled_enter)
    pooled_share = share_n.sum() / max(share_d.sum(), 1)
    share = np.where(share_d >= 30, share_n / np.maximum(share_d, 1), pooled_share)
    mean_run = float(np.mean(runs)) if runs else 1.0
    return EventChain(enter=enter, mean_run_frames=max(mean_run, 1.0), share=share)


def _run_lengths(state: np.ndarray) -> list[int]:
    padded = np.concatenate([[False], state, [False]]).astype(np.int8)
    change = np.diff(padded)
    starts, ends = np.nonzero(change == 1)[0], np.nonzero(change == -1)[0]
    return (ends - starts).tolist()


def build_profile(detector: str, edges, offset, pooled: Pooled) -> DetectorProfile:
    bins = len(edges) - 1
    radial = np.concatenate(pooled.radial)  # (N, 21)
    radial_bin = np.concatenate(pooled.radial_bin)
    sigma = np.zeros((bins, JOINTS))
    share = np.zeros((bins, JOINTS))
    scale = np.zeros((bins, JOINTS))
    for j in range(JOINTS):
        whole = fit_core_and_tail(radial[:, j])
        for b in range(bins):
            r = radial[radial_bin == b, j]
            fit = fit_core_and_tail(r) if np.isfinite(r).sum() >= MIN_CELL else whole
            sigma[b, j], share[b, j], scale[b, j] = fit
    shift = np.concatenate(pooled.shift)
    shift_bin = np.concatenate(pooled.shift_bin)
    overall = _mad_sigma(shift)
    hand_shift = np.array(
        [
            _mad_sigma(shift[shift_bin == b]) if (shift_bin == b).sum() >= MIN_CELL else overall
            for b in range(bins)
        ]
    )
    scores = {name: np.concatenate(v) for name, v in pooled.scores.items()}
    quantiles = {
        name: np.quantile(v, SCORE_LEVELS)
        if len(v) >= 10
        else np.quantile(scores["correct"], SCORE_LEVELS)
        for name, v in scores.items()
    }
    events = {name: fit_chain(pooled.sequences[name], bins) for name in EVENTS}
    return DetectorProfile(
        detector=detector,
        view_angle_edges_rad=np.asarray(edges, dtype=np.float64),
        offset_m=offset,
        sigma_px=sigma,
        tail_share=share,
        tail_scale=scale,
        joint_noise_frames=_correlation_frames(np.concatenate(pooled.lag)),
        hand_shift_px=hand_shift,
        hand_shift_frames=_correlation_frames(np.concatenate(pooled.shift_lag)),
        events=events,
        score_levels=SCORE_LEVELS,
        score_quantiles=quantiles,
        measured_on={
            "sessions": pooled.sessions,
            "commit": _commit(),
            "hand_detections": len(radial),
            "cameras": pooled.cameras,
        },
    )


#: The correlation times (frames) tried when matching the generator's to the detector's.
CORRELATION_GRID = (0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0, 20.0, 30.0, 50.0)


def match_correlation_times(profile: DetectorProfile, folders, pooled: Pooled) -> DetectorProfile:
    """The time constants with which the realistic model's draws measure as the detector's did.

    The lag-1 estimate is biased (the tail and the shift's removal decorrelate it, the core's
    cut at :data:`CORE_LIMIT` too), so the constants measured are not the generator's: each is
    found by drawing the sessions again with candidate constants, measuring them the same way,
    and interpolating to the detector's figure."""
    targets = {
        "joint_noise_frames": _correlation_frames(np.concatenate(pooled.lag)),
        "hand_shift_frames": _correlation_frames(np.concatenate(pooled.shift_lag)),
    }
    materials = [read_material(folder) for folder in folders]
    for name, target in targets.items():
        measured = []
        for tau in CORRELATION_GRID:
            candidate = replace(profile, **{name: tau})
            measured.append(_redrawn_correlations(candidate, materials)[name])
        # The measure grows with the constant; interpolate on the grid (clamped at its ends).
        order = np.maximum.accumulate(np.array(measured))
        profile = replace(profile, **{name: float(np.interp(target, order, CORRELATION_GRID))})
    measured_on = {**profile.measured_on, "lag1_estimate_frames": targets}
    return replace(profile, measured_on=measured_on)


def _redrawn_correlations(profile: DetectorProfile, materials) -> dict[str, float]:
    rng = np.random.default_rng(0)
    lag, shift_lag = [], []
    for m in materials:
        for camera in m.cameras:
            cam = m.calibration[camera]
            seen = joints_at_video_frames(m.joints, m.offsets[camera], len(m.xy[camera]))
            drawn = detect_realistic(seen, cam, profile, rng)
            landmarks = cam.project(profile.landmarks(seen))
            outcomes = classify_hands(drawn.xy, landmarks, cam.size)
            xy, _ = undo_swaps(drawn.xy, drawn.score, outcomes)
            error = (xy - landmarks) * (REFERENCE_WIDTH_PX / cam.size[0])
            shift = _hand_shift(error)
            residual = error - shift[:, :, None]
            lag.append(_lag_pairs(residual, np.linalg.norm(residual, axis=-1)))
            shift_lag.append(_shift_pairs(shift, outcomes.source >= 0))
    return {
        "joint_noise_frames": _correlation_frames(np.concatenate(lag)),
        "hand_shift_frames": _correlation_frames(np.concatenate(shift_lag)),
    }


def _hand_shift(error: np.ndarray) -> np.ndarray:
    """``(F, 2, 2)`` the median of a hand's landmark errors ``(F, 2, 21, 2)``; NaN if none."""
    found = np.isfinite(error[:, :, 0, 0])
    shift = np.full((*error.shape[:2], 2), np.nan)
    shift[found] = np.median(error[found], axis=1)
    return shift


def _mad_sigma(values: np.ndarray) -> float:
    values = values[np.isfinite(values)]
    if len(values) == 0:
        return 0.0
    return float(1.4826 * np.median(np.abs(values - np.median(values))))


def _commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip()


# ----------------------------------------------------------------------------------------------
# Tables


def markdown(profile: DetectorProfile, pooled: Pooled) -> str:
    lines = [
        "Per joint (both hands, mm in the joint's frame; 2D figures over all view angles):",
        "",
    ]
    lines.append(
        "| joint | along mm | thumbward mm | dorsal mm | sigma px | tail share | tail scale | "
        "median error to the joint px |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")
    radial = np.concatenate(pooled.radial)
    raw = np.concatenate(pooled.raw_error)
    for j in range(JOINTS):
        s, w, k = fit_core_and_tail(radial[:, j])
        o = profile.offset_m[:, j].mean(axis=0) * 1000
        lines.append(
            f"| {JOINT_NAMES[j]} | {o[0]:+.1f} | {o[1]:+.1f} | {o[2]:+.1f} | {s:.1f} | "
            f"{w:.2f} | {k:.1f} | {np.nanmedian(raw[:, j]):.1f} |"
        )
    lines += ["", "Per view-angle bin:", ""]
    lines.append(
        "| view angle deg | hand detections | median sigma px | mean tail share | "
        "hand shift px | swap share | miss share | double share |"
    )
    lines.append("|---|---|---|---|---|---|---|---|")
    radial_bin = np.concatenate(pooled.radial_bin)
    edges = np.degrees(profile.view_angle_edges_rad)
    for b in range(profile.bins):
        lines.append(
            f"| {edges[b]:.0f}-{edges[b + 1]:.0f} | {int((radial_bin == b).sum())} | "
            f"{np.median(profile.sigma_px[b]):.1f} | {profile.tail_share[b].mean():.2f} | "
            f"{profile.hand_shift_px[b]:.1f} | {profile.events['swap'].share[b]:.3f} | "
            f"{profile.events['miss'].share[b]:.3f} | {profile.events['double'].share[b]:.3f} |"
        )
    lines += ["", "Events (Markov chains over frames):", ""]
    lines.append("| event | share | mean run frames | enter per frame (by bin) |")
    lines.append("|---|---|---|---|")
    for name, chain in profile.events.items():
        share = _overall_share(pooled.sequences[name])
        enter = ", ".join(f"{e:.4f}" for e in chain.enter)
        lines.append(f"| {name} | {share:.3f} | {chain.mean_run_frames:.1f} | {enter} |")
    lines += [
        "",
        "Correlation times (the generator's AR(1) constants, matched so that its draws measure "
        f"as the detector's; the detector's lag-1 estimates in brackets): joint error "
        f"{profile.joint_noise_frames:.1f} frames ({_lag1(profile, 'joint_noise_frames')}), "
        f"hand shift {profile.hand_shift_frames:.1f} frames "
        f"({_lag1(profile, 'hand_shift_frames')}).",
        "",
        "Per camera:",
        "",
        "| session | camera | both hands found | miss | swap | double | median px at 1280 | "
        "p90 px at 1280 |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for row in pooled.cameras:
        lines.append(
            f"| {row['session']} | {row['camera']} | {row['both_found']:.2f} | {row['miss']:.2f} | "
            f"{row['swap']:.2f} | {row['double']:.3f} | {row['median_px_1280']:.1f} | "
            f"{row['p90_px_1280']:.1f} |"
        )
    return "\n".join(lines) + "\n"


def _lag1(profile: DetectorProfile, name: str) -> str:
    value = profile.measured_on.get("lag1_estimate_frames", {}).get(name)
    return "n/a" if value is None else f"{value:.1f}"


def _overall_share(sequences) -> float:
    total = sum(len(s) for s, _ in sequences)
    return sum(int(s.sum()) for s, _ in sequences) / max(total, 1)


if __name__ == "__main__":
    sys.exit(main())
