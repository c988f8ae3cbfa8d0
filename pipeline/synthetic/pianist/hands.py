"""Which hand plays each note, when the score does not say.

A Viterbi pass over chord events (notes of both hands starting within ``CHORD_WINDOW_S``): each
event is split at one place in pitch order, the notes below going to the left hand. The cost keeps
each hand's part within a hand's reach (the fingering's thumb-to-little-finger span at the hand's
size) together with the notes that hand still holds, keeps the hands apart and on their own side of
the keyboard, and makes each hand move as little as the music allows (moves cost more when they
are quick). A span beyond an octave costs a little, so a free hand takes a note that would
stretch the other one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

CHORD_WINDOW_S = 0.03

LEFT, RIGHT = 0, 1


@dataclass(frozen=True)
class SplitCosts:
    """Weights, in units of one white key (23.5 mm at scale 1) of hand movement."""

    white_pitch_m: float = 0.0235
    max_span: float = 8.0
    comfortable_span: float = 5.5
    stretch: float = 3.0
    held_too_wide: float = 10.0
    held_grace_s: float = 0.09
    max_notes: int = 5
    move: float = 1.0
    move_floor: float = 0.5
    reach_without_move: float = 1.5
    move_urgency_s: float = 0.12
    wrong_side: float = 0.35
    side_margin: float = 5.0
    min_gap: float = 4.0
    too_close: float = 3.0
    too_wide: float = 30.0


def split_hands(
    onset_s: NDArray[np.float64],
    key: NDArray[np.int64],
    key_x: NDArray[np.float64],
    *,
    offset_s: NDArray[np.float64] | None = None,
    hand_scale: float = 1.0,
    costs: SplitCosts | None = None,
) -> NDArray[np.int8]:
    """Assign each note to the left (0) or right (1) hand.

    Parameters
    ----------
    onset_s
        (n,) note start times in seconds.
    key
        (n,) key indices 0..87.
    key_x
        (88,) x of each key centre in metres; x = 0 is middle C in the piano frame.
    offset_s
        (n,) note end times in seconds: a note still held when a hand plays the next counts in
        that hand's span (a hand that cannot hold it must release it). ``None``: not counted.
    hand_scale
        Hand size relative to an average adult hand.

    Returns
    -------
    (n,) int8, 0 for the left hand and 1 for the right.
    """
    costs = costs or SplitCosts()
    hands = np.zeros(len(key), dtype=np.int8)
    if len(key) == 0:
        return hands
    pitch = costs.white_pitch_m * hand_scale
    x = key_x[key] / pitch  # in white keys from middle C
    events = _events(onset_s, x)
    offsets = np.full(len(key), -np.inf) if offset_s is None else np.asarray(offset_s, float)
    splits = _viterbi(events, onset_s, offsets, x, costs)
    for notes, split in zip(events, splits, strict=True):
        hands[notes[split:]] = RIGHT
    return hands


def _events(onset_s, x) -> list[NDArray[np.int64]]:
    order = np.lexsort((x, onset_s))
    events, start = [], 0
    for i in range(1, len(order) + 1):
        if i == len(order) or onset_s[order[i]] - onset_s[order[start]] > CHORD_WINDOW_S:
            notes = order[start:i]
            events.append(notes[np.argsort(x[notes], kind="stable")])
            start = i
    return events


def _part_cost(part, held, costs: SplitCosts) -> float:
    """Cost of one hand's notes ``part`` (white keys, sorted) with the notes it holds ``held``."""
    if not len(part):
        return 0.0
    cost = 0.0
    if len(part) > costs.max_notes:
        cost += costs.too_wide * (len(part) - costs.max_notes)
    span = part[-1] - part[0]
    cost += costs.too_wide * max(span - costs.max_span, 0.0)
    if len(held):
        low, high = min(part[0], np.min(held)), max(part[-1], np.max(held))
        cost += costs.held_too_wide * max(high - low - costs.max_span, 0.0)
        span = high - low
    # A hand stretched beyond a sixth with the notes it holds: a free hand should help, the
    # more so the more fingers must spread inside the stretch.
    fingers = len(part) + len(held)
    cost += costs.stretch * max(span - costs.comfortable_span, 0.0) * max(fingers - 1, 1)
    return cost


def _split_cost(xs, split, held, costs: SplitCosts) -> float:
    """Cost of giving ``xs[:split]`` to the left hand and the rest to the right, with ``held``
    the (left, right) positions of the notes each hand still holds."""
    left, right = xs[:split], xs[split:]
    cost = _part_cost(left, held[0], costs) + _part_cost(right, held[1], costs)
    margin = costs.side_margin
    cost += costs.wrong_side * np.sum(np.maximum(left - margin, 0.0))
    cost += costs.wrong_side * np.sum(np.maximum(-margin - right, 0.0))
    return float(cost)


@dataclass(frozen=True)
class _Path:
    """Where the best path to a state leaves the hands: positions and the notes they hold."""

    centres: tuple[float, float]
    last_s: tuple[float, float]  # when each hand last struck a note
    held: tuple[tuple[tuple[float, float], ...], tuple[tuple[float, float], ...]]

    def holding(self, t: float, grace_s: float) -> tuple[NDArray, NDArray]:
        """(left, right) positions of the notes each hand still holds ``grace_s`` after ``t``."""
        return tuple(np.array([x for x, end in hand if end > t + grace_s]) for hand in self.held)

    def after(self, xs, offsets, split, t: float) -> _Path:
        parts = ((xs[:split], offsets[:split]), (xs[split:], offsets[split:]))
        held = tuple(
            tuple((x, e) for x, e in old if e > t) + tuple(zip(p, o, strict=True))
            for old, (p, o) in zip(self.held, parts, strict=True)
        )
        last = (t if split > 0 else self.last_s[0], t if split < len(xs) else self.last_s[1])
        return _Path(_resolve(self.centres, _centres_after(xs, split)), last, held)


BEAM = 4
"""Paths kept per state: the cost depends on the path (the notes each hand holds), so the best
path to a state now need not be the start of the best path later."""


def _viterbi(events, onset_s, offset_s, x, costs: SplitCosts) -> list[int]:
    # A beam search over the splits of each event: each kept path carries the hands' positions
    # and held notes (a hand that does not play keeps its place).
    start = _Path((-7.0, 7.0), (-np.inf, -np.inf), ((), ()))
    beams: list[list[tuple[float, _Path, int, int]]] = [[(0.0, start, 0, 0)]]
    history: list[list[list[tuple[float, _Path, int, int]]]] = []
    for notes in events:
        xs, ends = x[notes], offset_s[notes]
        t = float(onset_s[notes].min())
        new_beams = []
        for split in range(len(xs) + 1):
            centres = _centres_after(xs, split)
            options = []
            for p, beam in enumerate(beams):
                for b, (total, path, _, _) in enumerate(beam):
                    held = path.holding(t, costs.held_grace_s)
                    cost = _split_cost(xs, split, held, costs)
                    cost += _move_cost(path.centres, centres, t - np.array(path.last_s), costs)
                    options.append((total + cost, p, b))
            options.sort(key=lambda option: option[0])
            new_beams.append(
                [
                    (total, beams[p][b][1].after(xs, ends, split, t), p, b)
                    for total, p, b in options[:BEAM]
                ]
            )
        history.append(new_beams)
        beams = new_beams
    return _backtrack_beams(history)


def _backtrack_beams(history) -> list[int]:
    last = history[-1]
    split, b = min(
        ((s, b) for s, beam in enumerate(last) for b in range(len(beam))),
        key=lambda sb: last[sb[0]][sb[1]][0],
    )
    chosen = []
    for beams in reversed(history):
        chosen.append(split)
        _, _, split, b = beams[split][b]
    chosen.reverse()
    return chosen


def _centres_after(xs, split) -> tuple[float | None, float | None]:
    left = float(np.mean(xs[:split])) if split > 0 else None
    right = float(np.mean(xs[split:])) if split < len(xs) else None
    return left, right


def _resolve(previous, centres) -> tuple[float, float]:
    return tuple(p if c is None else c for p, c in zip(previous, centres, strict=True))


def _move_cost(previous, centres, dt_s, costs: SplitCosts) -> float:
    """Moving each hand from ``previous`` to ``centres`` (``None``: it stays), ``dt_s`` (2,)
    seconds after that hand last struck a note: a quick move costs more."""
    cost = 0.0
    for p, c, dt in zip(previous, centres, dt_s, strict=True):
        if c is not None:
            # A hand that has had time to get there moves cheaply.
            urgency = costs.move_floor + costs.move_urgency_s / max(float(dt), 1e-3)
            # Fingers reach a few keys either side without the hand moving.
            cost += costs.move * max(abs(c - p) - costs.reach_without_move, 0.0) * urgency
    left, right = _resolve(previous, centres)
    gap = right - left
    if gap < costs.min_gap:
        cost += costs.too_close * (costs.min_gap - gap)
    return cost
