"""The virtual pianist on real repertoire: key-press F1 per piece, errors grouped by cause.

Run ``python benchmarks/bench_pianist.py [--seconds S] [--hand-scales 0.9,1.0,1.1] [--only TEXT]
[--set dev|held-out|all] [--cut-windows L [--cut-step S] [--cut-only]]``. Material
(``pipeline/synthetic/repertoire.py``): every keyboard piece of music21's corpus (piano staves,
hands chosen by the pianist as for a user's MIDI file), the project's own pieces (Für Elise with
its hands and split by the pianist, ``resources/midi/``) and generated stress cases. Each is
performed as the corpus performs it (humanized when quantized, windows of 12 s, the retry rule)
at every hand scale, and measured on:

- the contract's key-press F1, precision and recall over the whole excerpt;
- the lowest F1 over every window of ``--window-s`` seconds (step 1 s) with notes in it;
- the missed notes and frames and the false presses grouped by cause
  (:mod:`pipeline.synthetic.pianist.diagnosis`);
- with ``--cut-windows L``: every window of ``L`` seconds (one starting every ``--cut-step``
  seconds, and one ending at the excerpt's end) cut out of the score
  (:func:`pipeline.core.midi.cut_window`: notes struck in it, clipped at its end, the pedal
  clipped) and performed on its own, as a user's window is: the lowest and the median F1
  (``--cut-only``: these alone, each window's F1 printed).

Pieces marked ``held_out`` are never used for tuning; the summary gives them apart.
Takes about a minute per 30 s of music and hand scale on one core.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.core.metrics import key_press_scores_during_notes, motion_pressed_keys
from pipeline.core.midi import cut_window, piano_roll
from pipeline.core.piano import pitch_name
from pipeline.data.dataset import FPS
from pipeline.data.pieces import load_piece
from pipeline.synthetic.corpus import Score, perform_score, score_from_midi
from pipeline.synthetic.pianist.diagnosis import diagnose
from pipeline.synthetic.repertoire import keyboard_pieces, stress_cases

ROOT = Path(__file__).resolve().parents[1]


def sources(seconds: float) -> list[tuple[str, str, Score, bool]]:
    """``(kind, name, score, held_out)`` for every piece of the benchmark, cut to ``seconds``."""
    out = []
    for piece, score in keyboard_pieces(max_seconds=seconds):
        out.append(("music21", piece.name, score, piece.held_out))
    elise = load_piece()
    cut = elise.notes.onset_s < seconds
    out.append(
        (
            "own",
            "Für Elise (score's hands)",
            Score("Für Elise", "Beethoven", elise.notes[cut], hands=elise.hands[cut]),
            False,
        )
    )
    out.append(
        (
            "own",
            "Für Elise (pianist's hands)",
            Score("Für Elise", "Beethoven", elise.notes[cut]),
            False,
        )
    )
    for path in sorted((ROOT / "resources" / "midi").glob("*.mid")):
        out.append(("own", path.name, score_from_midi(path, max_seconds=seconds), False))
    for case in stress_cases():
        cut = case.score.notes.onset_s < seconds
        notes, hands = case.score.notes[cut], case.score.hands[cut]
        out.append(
            ("stress", case.name, Score(case.name, "stress", notes, hands=hands), case.held_out)
        )
    return out


def window_f1(joints: np.ndarray, held: np.ndarray, window_s: float) -> float | None:
    """The lowest key-press F1 over windows of ``window_s`` seconds (step 1 s) holding notes."""
    pressed = motion_pressed_keys(joints)
    length, step = round(window_s * FPS), round(FPS)
    lowest = None
    for start in range(0, max(len(held) - length, 0) + 1, step):
        part = slice(start, start + length)
        f1 = key_press_scores_during_notes(pressed[part], held[part]).f1
        if f1 is not None:
            lowest = f1 if lowest is None else min(lowest, f1)
    return lowest


def cut_windows(score: Score, length_s: float, step_s: float) -> list[tuple[float, Score]]:
    """``(start, window)`` for every window of ``length_s`` seconds cut out of ``score`` (starts
    every ``step_s`` seconds from its first onset, and one window ending at its last onset),
    each holding the notes struck in it; a score shorter than ``length_s`` is one window."""
    notes = score.notes
    if not len(notes):
        return []
    first, last = float(notes.onset_s.min()), float(notes.onset_s.max())
    starts = list(np.arange(first, max(last - length_s, first) + 1e-9, step_s))
    if last - length_s > starts[-1] + 1e-6:
        # The piece's last notes get a window too (it ends just after the last onset).
        starts.append(last - length_s + 1e-3)
    out = []
    for start in starts:
        keep, part, sustain = cut_window(notes, score.sustain, start, start + length_s)
        if not len(part):
            continue
        hands = None if score.hands is None else np.asarray(score.hands)[keep]
        out.append(
            (float(start), Score(score.name, score.composer, part, hands=hands, sustain=sustain))
        )
    return out


def cut_window_f1(
    score: Score, scale: float, length_s: float, step_s: float, seed: int
) -> list[tuple[float, float]]:
    """``(start, F1)`` of each window of ``score`` performed on its own."""
    out = []
    for start, window in cut_windows(score, length_s, step_s):
        played = perform_score(window, hand_scale=scale, seed=seed)
        if played.f1 is not None:
            out.append((start, played.f1))
    return out


def worst_notes(played, report, count: int) -> list[str]:
    """The ``count`` notes with the most missed frames, one line each."""
    order = np.argsort(-report.missed_frames, kind="stable")[:count]
    notes, plan = played.notes, played.plan
    return [
        f"{pitch_name(int(notes.pitch[i]))} at {notes.onset_s[i]:.2f}-{notes.offset_s[i]:.2f} s "
        f"hand {plan.hands[i]} finger {plan.fingers[i]}: {report.missed_frames[i]} of "
        f"{report.held_frames[i]} frames missed ({report.cause[i]})"
        for i in order
        if report.missed_frames[i] > 0
    ]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="excerpt of each piece")
    parser.add_argument("--hand-scales", default="0.9,1.0,1.1")
    parser.add_argument("--only", default="", help="pieces whose name holds this text")
    parser.add_argument("--set", choices=("dev", "held-out", "all"), default="all")
    parser.add_argument("--window-s", type=float, default=5.0)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--details", type=int, default=0, help="print the N worst notes")
    parser.add_argument(
        "--cut-windows",
        type=float,
        default=0.0,
        help="also perform every window of this many seconds (at least 5) cut from the score",
    )
    parser.add_argument("--cut-step", type=float, default=2.5, help="seconds between windows")
    parser.add_argument(
        "--cut-only",
        action="store_true",
        help="with --cut-windows, only the cut windows (not the whole excerpt)",
    )
    args = parser.parse_args(argv)
    if args.cut_windows and not (args.cut_windows >= 5.0 and args.cut_step > 0):
        parser.error("--cut-windows needs at least 5 s and --cut-step above 0")
    if args.cut_only and not args.cut_windows:
        parser.error("--cut-only needs --cut-windows")
    scales = [float(s) for s in args.hand_scales.split(",")]

    rows = []
    started = time.perf_counter()
    for kind, name, score, held_out in sources(args.seconds):
        if args.only.lower() not in name.lower():
            continue
        if (args.set == "dev" and held_out) or (args.set == "held-out" and not held_out):
            continue
        for scale in scales:
            t0 = time.perf_counter()
            if args.cut_only:
                cut = cut_window_f1(score, scale, args.cut_windows, args.cut_step, args.seed)
                rows.append((kind, name, scale, held_out, None, None, [f for _, f in cut]))
                _print_cut(kind, name, scale, held_out, cut, args.cut_windows, t0)
                continue
            played = perform_score(score, hand_scale=scale, seed=args.seed)
            report = diagnose(
                played.notes,
                played.plan.hands,
                played.plan.fingers,
                played.joints,
                hand_scale=scale,
            )
            held = piano_roll(played.notes, FPS, len(played.joints))
            worst = window_f1(played.joints, held, args.window_s)
            s = report.scores
            cut = []
            if args.cut_windows:
                cut = cut_window_f1(score, scale, args.cut_windows, args.cut_step, args.seed)
            rows.append((kind, name, scale, held_out, s.f1, worst, [f for _, f in cut]))
            mark = " (held out)" if held_out else ""
            took = time.perf_counter() - t0
            print(
                f"{kind:8s} {name[:34]:34s}{mark} hand {scale:.1f}  notes {len(played.notes):4d}"
                f"  F1 {s.f1:.4f}  P {s.precision:.4f}  R {s.recall:.4f}"
                f"  worst {args.window_s:g}s window {worst:.4f}  [{took:.0f} s]",
                flush=True,
            )
            art = played.plan.articulation
            print(
                f"         {report.summary()}; rolled {int(art.rolled.sum())}, released "
                f"{int(art.released.sum())}, unplayable {int((~art.played).sum())}",
                flush=True,
            )
            if cut:
                start, lowest = min(cut, key=lambda c: c[1])
                median = statistics.median(f for _, f in cut)
                print(
                    f"         {len(cut)} windows of {args.cut_windows:g} s cut from the score: "
                    f"F1 lowest {lowest:.4f} (from {start:.1f} s), median {median:.4f}",
                    flush=True,
                )
            for line in worst_notes(played, report, args.details):
                print(f"           {line}")
    print(f"\n{len(rows)} performances in {time.perf_counter() - started:.0f} s")
    for label, keep in (("dev", False), ("held out", True)):
        chosen = [r for r in rows if r[3] == keep]
        if not chosen:
            continue
        for scale in scales:
            mine = [r for r in chosen if r[2] == scale]
            if mine:
                print(f"{label:9s} hand {scale:.1f}: {_summary(mine, args.window_s)}")
        print(f"{label:9s} all:      {_summary(chosen, args.window_s)}")
    return 0


def _print_cut(kind, name, scale, held_out, cut, length_s: float, t0: float) -> None:
    """One line for a piece's cut windows alone (``--cut-only``): each window's start and F1."""
    mark = " (held out)" if held_out else ""
    each = ", ".join(f"{start:.1f} s {f1:.4f}" for start, f1 in cut)
    line = (
        f"{kind:8s} {name[:34]:34s}{mark} hand {scale:.1f}  {len(cut)} cut {length_s:g} s windows"
    )
    if cut:
        lowest, median = min(f for _, f in cut), statistics.median(f for _, f in cut)
        line += f": lowest {lowest:.4f}, median {median:.4f} ({each})"
    print(f"{line}  [{time.perf_counter() - t0:.0f} s]", flush=True)


def _summary(rows, window_s: float) -> str:
    """One line of figures over benchmark rows ``(kind, name, scale, held_out, f1, worst
    window, cut-window F1s)``; ``f1`` and the worst window are ``None`` with ``--cut-only``."""
    f1 = [r[4] for r in rows if r[4] is not None]
    worst = [r[5] for r in rows if r[5] is not None]
    line = f"{len(rows):3d} performances"
    if f1:
        line += (
            f": F1 min {min(f1):.4f} median {statistics.median(f1):.4f}; worst {window_s:g} s "
            f"window {min(worst):.4f}; below 0.97: {sum(v < 0.97 for v in f1)}"
        )
    cut = [f for r in rows for f in r[6]]
    if cut:
        line += (
            f"; {len(cut)} cut windows: lowest {min(cut):.4f}, median "
            f"{statistics.median(cut):.4f}, below 0.97: {sum(v < 0.97 for v in cut)}"
        )
    return line


if __name__ == "__main__":
    raise SystemExit(main())
