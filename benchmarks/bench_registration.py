"""How well the register stage finds the piano, on sessions it was not tuned on.

For each piece (the held-out pieces of ``resources/midi`` and the built-in piece at seeds not used
in tuning), a keypoints-only demo is written in the piano frame and processed; copies of it, its
calibration re-expressed in random rigid frames in millimetres, centimetres and metres (every
pixel projection the same), are registered and processed too. Printed per session: the pose's
error at the keyboard's centre (mm) and its rotation (degrees), the unit inferred, and F1 after
IK and MPJPE after IK beside those of the piano-frame session.

    python benchmarks/bench_registration.py [--seconds 20] [--pieces chords,runs,...] [--full]

``--full`` processes every re-expressed copy to the end (otherwise only the first unit's).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.core.rigid import apply_rigid, invert_rigid, rigid_from, rotation_angle_deg  # noqa: E402
from pipeline.data.calibration import METRES_PER_UNIT, load_calibration, save_calibration  # noqa: E402
from pipeline.data.session import load_session  # noqa: E402
from pipeline.process import process_session  # noqa: E402
from pipeline.reconstruction.evaluation import evaluate_session  # noqa: E402
from pipeline.synthetic.demo import DemoOptions, write_demo_session  # noqa: E402

#: Pieces and seeds never used while the registration was tuned (its tuning used the built-in
#: piece at seeds 0, 3, 5 and 11).
HELD_OUT = {
    "chords": ("resources/midi/chords.mid", 31),
    "close_hands_tempo": ("resources/midi/close_hands_tempo.mid", 32),
    "runs": ("resources/midi/runs.mid", 33),
    "fur_elise_s21": (None, 21),
    "fur_elise_s22": (None, 22),
}
KEYBOARD_CENTRE = np.array([0.0, 0.075, 0.0])


def random_frame(seed: int) -> np.ndarray:
    """``(4, 4)`` piano to a random board frame: any rotation, origin within 1.5 m."""
    import cv2

    rng = np.random.default_rng([seed, 7])
    axis = rng.normal(size=3)
    rotation, _ = cv2.Rodrigues(axis / np.linalg.norm(axis) * rng.uniform(0, np.pi))
    return rigid_from(rotation, rng.uniform(-1.5, 1.5, 3))


def reexpress(session: Path, out: Path, piano_to_board: np.ndarray, units: str) -> np.ndarray:
    shutil.copytree(session, out)
    shutil.rmtree(out / "results", ignore_errors=True)
    calibration = load_calibration(out / "calibration.toml")
    scale = 1 / METRES_PER_UNIT[units]
    save_calibration(
        out / "calibration.toml", calibration.in_frame(piano_to_board).in_frame(np.eye(4), scale)
    )
    truth = invert_rigid(piano_to_board)
    (out / "ground_truth" / "registration.json").write_text(
        json.dumps({"world_to_piano": truth.tolist(), "units": units})
    )
    return truth


def pose_error(found: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    error = found @ invert_rigid(truth)
    moved = apply_rigid(error, KEYBOARD_CENTRE) - KEYBOARD_CENTRE
    return 1000 * float(np.linalg.norm(moved)), rotation_angle_deg(error)


def figures(session: Path) -> tuple[float, float]:
    report = evaluate_session(session)
    return report["f1_after_ik"], report["mpjpe_mm"]["ik"]


def run_piece(name: str, midi: str | None, seed: int, seconds: float, full: bool, work: Path):
    piano = work / name / "piano"
    piano.parent.mkdir(parents=True)
    piece = None if midi is None else str(ROOT / midi)
    write_demo_session(piano, DemoOptions(piece=piece, seconds=seconds, video=False, seed=seed))
    process_session(piano)
    f1_piano, mpjpe_piano = figures(piano)
    kept = json.loads((piano / "results" / "registration.json").read_text())["kept_identity"]
    print(f"{name}: piano frame kept {kept}, F1 after IK {f1_piano:.4f}, MPJPE {mpjpe_piano:.2f}")
    for index, units in enumerate(("mm", "cm", "m")):
        board = work / name / units
        truth = reexpress(piano, board, random_frame(seed * 10 + index), units)
        start = time.perf_counter()
        stages = None if (full or index == 0) else ["sync", "register"]
        outcomes = process_session(board, stages)
        seconds_taken = time.perf_counter() - start
        session = load_session(board)
        register = next(o for o in outcomes if o.stage == "register")
        if register.status != "ran":
            print(f"  {units:>2}: not registered: {register.lines[-1]}", flush=True)
            continue
        mm, degrees = pose_error(session.world_to_piano, truth)
        line = (
            f"  {units:>2}: units found {session.units or 'm'}, {mm:.2f} mm, {degrees:.2f} deg "
            f"({seconds_taken:.1f} s)"
        )
        if stages is None:
            f1, mpjpe = figures(board)
            if f1 is None or mpjpe is None:
                line += f"; F1 after IK {f1}, MPJPE {mpjpe} (not reconstructed)"
            else:
                line += f"; F1 after IK {f1:.4f} ({f1 - f1_piano:+.4f}), MPJPE {mpjpe:.2f} mm"
                line += f" ({mpjpe - mpjpe_piano:+.2f})"
        print(line, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0)
    parser.add_argument("--pieces", default=",".join(HELD_OUT))
    parser.add_argument("--full", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as folder:
        for name in args.pieces.split(","):
            midi, seed = HELD_OUT[name]
            run_piece(name, midi, seed, args.seconds, args.full, Path(folder))


if __name__ == "__main__":
    main()
