"""Throughput of the corpus mode, in seconds of motion per second of wall time.

Run ``python benchmarks/bench_corpus.py [--minutes M] [--workers W] [--chorales N]
[--hand-scales 0.9,1.0,1.1]``. It generates M minutes (default 2) of exercise sessions
(:func:`pipeline.synthetic.corpus.exercise_scores`), then the first N Bach chorales, writes them
as a corpus in a temporary folder with the default solver settings (each source at every hand
scale, stopping once M minutes of motion are planned, as ``main.py corpus --minutes M`` does),
and prints:

- motion-seconds per wall-second (the target: at least 2, i.e. an hour of motion in 30 minutes
  on 2 cores);
- motion-seconds per CPU-second of all processes (this one and the workers): what the figure
  would be per core on an otherwise idle machine, since a busy machine stretches wall time but
  not CPU time;
- the key-press F1 of the pieces (lowest, 5th percentile, median and mean; the target is at
  least 0.97 for each) and how many solver windows needed the retry with the demo's settings;
- the load average before and after, to judge the wall-time figure.
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.synthetic.corpus import bach_chorales, exercise_scores, write_corpus


def _cpu_seconds() -> float:
    """CPU time (user + system) of this process and of its finished children."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    children = resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=2.0, help="minutes of exercises")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--keep", type=Path, help="write the corpus here instead of a temp dir")
    parser.add_argument("--chorales", type=int, default=0, help="the first N Bach chorales too")
    parser.add_argument("--hand-scales", default="1.0", help="hand sizes, e.g. 0.9,1.0,1.1")
    args = parser.parse_args(argv)
    scales = [float(s) for s in args.hand_scales.split(",")]

    sources = exercise_scores(args.minutes, seed=args.seed)
    if args.chorales:
        sources += bach_chorales(args.chorales)
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_corpus.") as scratch:
        root = args.keep or Path(scratch) / "corpus"
        cpu_start, wall_start = _cpu_seconds(), time.perf_counter()
        report = write_corpus(
            root,
            sources,
            seed=args.seed,
            hand_scales=scales,
            max_minutes=args.minutes,
            workers=args.workers,
        )
        wall = time.perf_counter() - wall_start
        cpu = _cpu_seconds() - cpu_start
    f1 = [p.f1 for p in report.pieces if p.f1 is not None]
    windows = sum(p.windows for p in report.pieces)
    retried = sum(p.windows_retried for p in report.pieces)
    print(f"pieces                          {len(report.pieces)}")
    print(f"motion                          {report.motion_s:.1f} s")
    print(f"wall time                       {wall:.1f} s ({report.workers} workers)")
    print(f"motion-seconds per wall-second  {report.motion_s / wall:.2f}")
    print(f"CPU time, all processes         {cpu:.1f} s")
    print(f"motion-seconds per CPU-second   {report.motion_s / cpu:.2f}")
    print(
        f"key-press F1                    lowest {min(f1):.4f}, 5th percentile "
        f"{np.percentile(f1, 5):.4f}, median {statistics.median(f1):.4f}, mean "
        f"{sum(f1) / len(f1):.4f}; below 0.97: {sum(v < 0.97 for v in f1)} of {len(f1)}"
    )
    print(f"windows retried                 {retried} of {windows}")
    print(
        f"load average                    {load_before:.1f} before, {os.getloadavg()[0]:.1f} after"
    )
    for piece in report.pieces:
        f1_text = "n/a" if piece.f1 is None else f"{piece.f1:.4f}"
        print(
            f"  {piece.piece_id}  F1 {f1_text}  {piece.seconds:6.1f} s  hand "
            f"{piece.hand_scale:.2f}  {piece.name}"
        )
    for warning in report.warnings:
        print(f"warning: {warning}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
