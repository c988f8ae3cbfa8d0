"""Throughput of the hand layer, in hand-frames per second.

Run ``python benchmarks/bench_hand_model.py`` (``--device cuda`` on a GPU machine). It prints one
line per figure and finishes in well under a minute. The target is at least 100,000 hand-frames
per second for joints without gradients, float32, on a 2-core CPU.

Figures:

- joints, no grad: forward kinematics to the 21 joints, per-frame betas and translation
- joints, shared betas: the same with one shape for all frames (the usual case)
- joints, forward + backward: with gradients to every input (what a fit or IK step costs)
- skinned mesh, no grad: joints plus the skinned surface
- from 27 DoFs, no grad: the DoF-to-rotation mapping followed by the joints
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.hand_model import HandModel


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _frames_per_second(
    step: Callable[[], object], frames: int, device: torch.device, seconds: float
) -> float:
    """Best of three timed rounds, each repeating ``step`` for about ``seconds / 3``."""
    for _ in range(2):  # warm-up: allocator, kernels
        step()
    _sync(device)
    start = time.perf_counter()
    step()
    _sync(device)
    once = max(time.perf_counter() - start, 1e-6)
    repeats = max(1, int(seconds / 3 / once))
    best = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(repeats):
            step()
        _sync(device)
        best = min(best, (time.perf_counter() - start) / repeats)
    return frames / best


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--batch", type=int, default=16384, help="hand-frames per call")
    parser.add_argument("--seconds", type=float, default=3.0, help="time per figure")
    parser.add_argument("--threads", type=int, default=None, help="torch CPU threads")
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    model = HandModel("right", device=device)
    n = args.batch
    gen = torch.Generator().manual_seed(0)
    go = (torch.randn(n, 3, generator=gen) * 0.5).to(device)
    pose = (torch.randn(n, 45, generator=gen) * 0.3).to(device)
    betas = torch.randn(n, 10, generator=gen).to(device)
    transl = (torch.randn(n, 3, generator=gen) * 0.1).to(device)
    dofs = (torch.rand(n, 27, generator=gen) * 0.6 - 0.3).to(device)
    shape = betas[0]

    def joints() -> object:
        with torch.no_grad():
            return model(go, pose, betas, transl).joints21

    def joints_shared() -> object:
        with torch.no_grad():
            return model(go, pose, shape, transl).joints21

    inputs = [t.clone().requires_grad_() for t in (go, pose, betas, transl)]

    def joints_grad() -> object:
        out = model(*inputs).joints21
        out.square().sum().backward()
        return out

    def from_dofs() -> object:
        with torch.no_grad():
            return model.forward_dofs(dofs, shape).joints21

    # The skinned mesh is ~1200 points per frame: a smaller batch keeps memory modest.
    mesh_batch = min(n, 2048)

    def mesh_small() -> object:
        with torch.no_grad():
            return model(
                go[:mesh_batch], pose[:mesh_batch], shape, transl[:mesh_batch], return_verts=True
            ).verts

    print(
        f"hand layer benchmark: device={device}, float32, batch={n}, "
        f"torch {torch.__version__}, {torch.get_num_threads()} CPU threads, "
        f"{model.num_verts} mesh vertices"
    )
    figures = [
        ("joints, no grad (per-frame betas)", joints, n),
        ("joints, no grad (shared betas)", joints_shared, n),
        ("joints, forward + backward", joints_grad, n),
        (f"skinned mesh, no grad (batch {mesh_batch})", mesh_small, mesh_batch),
        ("from 27 DoFs, no grad", from_dofs, n),
    ]
    target_met = True
    for label, step, frames in figures:
        rate = _frames_per_second(step, frames, device, args.seconds)
        print(f"  {label:<42s} {rate:>12,.0f} hand-frames/s")
        if label.startswith("joints, no grad (per"):
            target_met = rate >= 100_000
    verdict = "met" if target_met else "MISSED"
    print(f"target (>= 100,000 hand-frames/s, joints, no grad): {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
