"""Speed of the fit stage (and the filter), in frames per second (one frame = both hands).

Run ``python benchmarks/bench_fitting.py`` (``--device cuda`` on a GPU machine). By default it
fits a synthetic 1300-frame, two-hand motion (a spline through random in-limit poses of the
built-in hand, with 1 mm of noise: about a 20 s demo session); ``--session DIR`` filters and fits
a session's ``results/keypoints3d.npz`` (or its ``ground_truth/joints3d.npz`` with ``--truth``)
instead. It prints one line per figure, and the MPJPEs against the truth when it is known.

Figures:

- filter: the filter stage (spike removal, bridging, zero-phase Butterworth) alone
- fit, whole stage: shape, warm start, Levenberg-Marquardt iterations, outputs
- fit per iteration: the LM part divided by the iteration count
- with ``--compare-threads``: the whole fit again with torch's own thread count
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.hand_dofs import clamp_to_limits, dof_limits
from pipeline.core.hand_model import HandModel
from pipeline.core.metrics import mpjpe_mm
from pipeline.reconstruction.filtering import run_filter
from pipeline.reconstruction.fitting import FitOptions, run_fit

FPS = 59.94


def synthetic_motion(frames: int, seed: int = 0) -> np.ndarray:
    """``(frames, 2, 21, 3)`` true joints of a smooth random two-hand motion, metres."""
    from scipy.interpolate import CubicSpline

    rng = np.random.default_rng(seed)
    lower, upper = (t.numpy()[6:] for t in dof_limits(torch.float64))
    keys = max(4, frames // 20)
    poses = np.zeros((keys, 2, 27))
    poses[..., 6:] = (lower + upper) / 2 + 0.35 * (upper - lower) * rng.uniform(
        -1, 1, (keys, 2, 21)
    )
    poses[..., 3:6] = rng.uniform(-0.4, 0.4, (keys, 2, 3))
    poses[..., :3] = rng.uniform(-0.1, 0.1, (keys, 2, 3)) + [0.0, 0.15, 0.08]
    poses[:, 0, 0] -= 0.25
    poses[:, 1, 0] += 0.25
    dofs = CubicSpline(np.linspace(0, frames - 1, keys), poses, axis=0)(np.arange(frames))
    dofs = clamp_to_limits(torch.as_tensor(dofs))
    betas = torch.as_tensor(np.clip(rng.normal(0, 0.7, 10), -2, 2))
    with torch.no_grad():
        hands = [HandModel(side, dtype=torch.float64) for side in ("left", "right")]
        return np.stack(
            [hands[h].forward_dofs(dofs[:, h], betas).joints21.numpy() for h in (0, 1)], 1
        )


def _load(args: argparse.Namespace) -> tuple[np.ndarray, np.ndarray | None]:
    """``(input joints, truth or None)``."""
    if args.session is None:
        truth = synthetic_motion(args.frames)
        noisy = truth + np.random.default_rng(1).normal(0.0, 0.001, truth.shape)
        return noisy, truth
    root = Path(args.session)
    truth_path = root / "ground_truth" / "joints3d.npz"
    truth = np.load(truth_path)["xyz"].astype(np.float64) if truth_path.is_file() else None
    if args.truth:
        return truth, truth
    return np.load(root / "results" / "keypoints3d.npz")["xyz"].astype(np.float64), truth


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--frames", type=int, default=1300, help="synthetic motion length")
    parser.add_argument("--session", help="a session folder with results/keypoints3d.npz")
    parser.add_argument("--truth", action="store_true", help="fit the session's ground truth")
    parser.add_argument("--iterations", type=int, default=FitOptions().iterations)
    parser.add_argument("--compare-threads", action="store_true")
    args = parser.parse_args(argv)
    xyz, truth = _load(args)
    frames = len(xyz)
    print(
        f"fit benchmark: {frames} frames x 2 hands, device={args.device}, torch "
        f"{torch.__version__}, {torch.get_num_threads()} torch CPU threads available"
    )
    start = time.perf_counter()
    filtered = run_filter(xyz, fps=FPS)
    elapsed = time.perf_counter() - start
    print(f"  {'filter':<34s} {frames / elapsed:>10,.0f} frames/s  ({elapsed:.2f} s)")

    cpu: dict[str, float] = {}

    def fit(options: FitOptions, label: str = "") -> tuple[float, object]:
        begin, begin_cpu = time.perf_counter(), time.process_time()
        result = run_fit(
            filtered.xyz, bridged=filtered.bridged, options=options, device=args.device
        )
        cpu[label] = time.process_time() - begin_cpu
        return time.perf_counter() - begin, result

    options = FitOptions(iterations=args.iterations)
    fit(FitOptions(iterations=1))  # warm-up: allocator, lazy imports
    whole, result = fit(options, "whole")
    setup, _ = fit(FitOptions(iterations=0))
    per_iteration = (whole - setup) / max(args.iterations, 1)
    print(
        f"  {'fit, whole stage':<34s} {frames / whole:>10,.0f} frames/s  ({whole:.2f} s; "
        f"{cpu['whole']:.2f} s of CPU)"
    )
    print(
        f"  {'fit, one LM iteration':<34s} {frames / per_iteration:>10,.0f} frames/s  "
        f"({per_iteration:.3f} s; shape and warm start {setup:.2f} s)"
    )
    if args.compare_threads:
        threads, _ = fit(FitOptions(iterations=args.iterations, cpu_threads=None), "threads")
        print(
            f"  {'fit, torch threads as they are':<34s} {frames / threads:>10,.0f} frames/s  "
            f"({threads:.2f} s; {cpu['threads']:.2f} s of CPU)"
        )
    if truth is not None:
        figures = [("input", xyz), ("filtered", filtered.xyz), ("fitted", result.joints)]
        text = ", ".join(f"{name} {mpjpe_mm(joints, truth):.3f} mm" for name, joints in figures)
        print(f"MPJPE vs truth: {text}")
    budget = 30.0 * frames / 1300
    verdict = "met" if whole < budget else "MISSED"
    print(f"target (fit well under 30 s for 1300 frames x 2 hands): {verdict} ({whole:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
