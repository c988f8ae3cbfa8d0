"""Speed and effect of the MIDI-based IK stage, in frames of the common timeline per second.

Run ``python benchmarks/bench_ik.py [SESSION]`` (``--device cuda`` on a GPU machine). SESSION is a
synthetic session (``python main.py demo OUT --no-video``); without one, a 20 s demo is written to
a temporary folder first. The input is either the session's ``results/fit.npz`` (``--input fit``,
after ``python main.py process``) or, by default, its ground-truth motion with slow noise on every
DoF (``--input perturbed``): fingertips off by a few millimetres, as a triangulated fit errs.

Figures, one per line:

- frames, frames corrected, wrongly pressed / omitted keys fixed
- F1 and MPJPE before and after IK (the contract's figures against the session's MIDI and truth)
- IK frames/s: timeline frames per second of ``run_ik`` wall time (best of ``--repeats``), and
  the same per corrected frame
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from scipy.ndimage import gaussian_filter1d

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys, mpjpe_mm
from pipeline.core.midi import piano_roll, read_midi
from pipeline.data.fit_results import read_fit
from pipeline.data.layout import FIT_FILE, results_file
from pipeline.data.session import load_session
from pipeline.reconstruction.midi_ik import fit_from_dofs, run_ik


def perturbed_fit(session_root: Path, noise: float, seed: int, device: str) -> dict:
    """The session's true motion with slow noise: ``noise`` x (2 mm, 0.01 rad, 0.05 rad)."""
    with np.load(session_root / "ground_truth" / "motion.npz") as motion:
        dofs, betas = motion["dofs"], motion["betas"]
    rng = np.random.default_rng(seed)
    sigma = 3.0  # frames; the gain keeps the filtered noise at unit standard deviation
    slow = gaussian_filter1d(rng.normal(size=dofs.shape), sigma, axis=0)
    slow *= np.sqrt(2 * np.sqrt(np.pi) * sigma)
    scale = noise * np.array([0.002] * 3 + [0.01] * 3 + [0.05] * 21)
    return fit_from_dofs((dofs + slow * scale).astype(np.float32), betas, device=device)


def _figures(joints, truth, held) -> tuple[float | None, float | None]:
    scores = key_press_scores_during_notes(motion_pressed_keys(joints), held)
    return scores.f1, mpjpe_mm(joints, truth)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", help="synthetic session (default: write a demo)")
    parser.add_argument("--input", choices=("perturbed", "fit"), default="perturbed")
    parser.add_argument("--noise", type=float, default=1.0, help="scale of the perturbation")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args(argv)

    with tempfile.TemporaryDirectory() as scratch:
        root = Path(args.session) if args.session else _demo(Path(scratch) / "demo")
        session = load_session(root)
        if args.input == "fit":
            fit = read_fit(results_file(root, FIT_FILE))
        else:
            fit = perturbed_fit(root, args.noise, args.seed, args.device)
        with np.load(root / "ground_truth" / "joints3d.npz") as data:
            truth = data["xyz"]
        notes = read_midi(session.midi_path).notes.shifted(session.sync.midi_offset_s)
        frames = len(fit["joints"])
        held = piano_roll(notes, session.fps, frames)
        run_ik(
            {k: v[:30] if v.ndim > 2 else v for k, v in fit.items()},
            notes,
            session.fps,
            device=args.device,
        )  # warm-up: imports, allocator
        best, result = float("inf"), None
        for _ in range(max(1, args.repeats)):
            start = time.perf_counter()
            result = run_ik(fit, notes, session.fps, device=args.device)
            best = min(best, time.perf_counter() - start)
    f1_before, mpjpe_before = _figures(fit["joints"], truth, held)
    f1_after, mpjpe_after = _figures(result.joints, truth, held)
    corrected = int(np.count_nonzero(result.corrected))
    summary = result.summary()
    print(f"device: {args.device}; input: {args.input}; session: {root}")
    print(f"frames: {frames}; corrected: {corrected}")
    print(f"wrongly pressed fixed: {summary['wrong_presses_fixed']} of {summary['wrong_presses']}")
    print(f"omitted fixed: {summary['omissions_fixed']} of {summary['omissions']}")
    print(f"new key errors: {summary['new_errors']}; targets dropped: {summary['targets_dropped']}")
    print(f"F1 before IK: {f1_before:.4f}; after: {f1_after:.4f}")
    print(f"MPJPE before IK: {mpjpe_before:.3f} mm; after: {mpjpe_after:.3f} mm")
    print(f"IK time: {best:.2f} s")
    print(f"IK frames/s: {frames / best:.0f} (timeline), {corrected / best:.0f} (corrected)")
    return 0


def _demo(folder: Path) -> Path:
    from pipeline.synthetic.demo import DemoOptions, write_demo_session

    print("writing a 20 s demo session (no video) ...", file=sys.stderr)
    write_demo_session(folder, DemoOptions(video=False))
    return folder


if __name__ == "__main__":
    raise SystemExit(main())
