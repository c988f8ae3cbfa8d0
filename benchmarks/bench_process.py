"""The whole reconstruction of a session: every stage's time and the quality figures against their
targets.

Run ``python benchmarks/bench_process.py [SESSION] [--noise-px X --outlier-rate R]``. SESSION is
a synthetic session written by ``python main.py demo`` (with videos, so that sync runs from the
audio); without one, a default 20 s demo is written to a temporary folder first (with the noise
options given). The session is copied, its offsets set to zero as the demo writes them, and
``process`` runs every stage on the copy (sync, triangulate, filter, fit, ik), then ``evaluate``
scores it. Figures, one per line: each stage's wall time, the total, and each quality figure with
its target (``met`` / ``MISSED``). The noisy setting (``--noise-px 4`` or more) is judged by its
looser targets; with SESSION, ``--noise-px`` only chooses which targets apply.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.process import process_session
from pipeline.reconstruction.evaluation import evaluate_session
from pipeline.synthetic.demo import DemoOptions, copy_unprocessed, write_demo_session

PROCESS_TARGET_S = 90.0


def targets(noisy: bool) -> list[tuple[str, tuple[str, ...], str, float]]:
    """(label, path in the report, ``"<="`` or ``">="``, bound) of each figure's target."""
    return [
        ("camera offsets, worst (frames)", ("sync_error", "camera_frames_max"), "<=", 0.5),
        ("MIDI offset error (ms)", ("sync_error", "midi_ms"), "<=", 8.0),
        ("planted outliers rejected", ("outliers", "recall"), ">=", 0.95),
        ("good detections kept", ("outliers", "inliers_kept"), ">=", 0.98),
        ("MPJPE triangulated (mm)", ("mpjpe_mm", "triangulated"), "<=", 8.0 if noisy else 5.0),
        ("MPJPE after IK (mm)", ("mpjpe_mm", "ik"), "<=", 8.0 if noisy else 6.0),
        ("F1 after IK", ("f1_after_ik",), ">=", 0.92 if noisy else 0.95),
    ]


def figure(report: dict, path: tuple[str, ...]) -> float | None:
    value = report
    for key in path:
        value = value.get(key) if isinstance(value, dict) else None
    return None if value is None else abs(float(value)) if "sync_error" in path else float(value)


def bench(session: Path, noisy: bool) -> None:
    with tempfile.TemporaryDirectory() as scratch:
        folder = copy_unprocessed(session, Path(scratch) / "session")
        start = time.perf_counter()
        outcomes = process_session(folder)
        total = time.perf_counter() - start
        report = evaluate_session(folder)
    print(f"process of {session} ({report['frames']} frames):")
    for outcome in outcomes:
        print(f"  {outcome.stage:<12} {outcome.status:<11} {outcome.seconds:6.2f} s")
    verdict = "met" if total <= PROCESS_TARGET_S else "MISSED"
    print(f"  {'all':<12} {'':<11} {total:6.2f} s   target <= {PROCESS_TARGET_S:g} s: {verdict}")
    print("quality (targets of the " + ("noisy" if noisy else "default") + " setting):")
    for label, path, sense, bound in targets(noisy):
        value = figure(report, path)
        if value is None:
            print(f"  {label:<32} n/a")
            continue
        ok = value <= bound if sense == "<=" else value >= bound
        verdict = "met" if ok else "MISSED"
        print(f"  {label:<32} {value:10.4f}   target {sense} {bound:g}: {verdict}")
    before, after = report["f1_before_ik"], report["f1_after_ik"]
    if before is not None and after is not None:
        rises = "met" if after > before else "MISSED"
        print(f"  {'F1 before IK':<32} {before:10.4f}   after IK above it: {rises}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("session", nargs="?", type=Path)
    parser.add_argument("--noise-px", type=float, default=2.0)
    parser.add_argument("--outlier-rate", type=float, default=0.03)
    args = parser.parse_args()
    noisy = args.noise_px >= 4.0
    if args.session is not None:
        bench(args.session, noisy)
        return
    with tempfile.TemporaryDirectory() as scratch:
        session = Path(scratch) / "demo"
        options = DemoOptions(noise_px=args.noise_px, outlier_rate=args.outlier_rate)
        print(
            f"writing a 20 s demo session ({options.noise_px} px, {options.outlier_rate:.0%} "
            "outliers)...",
            file=sys.stderr,
        )
        write_demo_session(session, options)
        bench(session, noisy)


if __name__ == "__main__":
    main()
