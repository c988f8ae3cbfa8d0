"""Which finger plays each note: dynamic programming over an ergonomic cost.

The model is physical rather than symbolic. A hand at lateral position ``c`` (metres along the
keyboard) holds each finger ``f`` near ``c + natural_offset[f]``; pressing a set of keys with a set
of fingers costs the stretch away from those natural places, and going from one set to the next
costs the move of ``c`` (more when there is little time) plus the awkward transitions: the same
finger on a new key, the thumb passing under, a finger crossing over the thumb, short fingers on
black keys. The left hand is the right hand on a mirrored keyboard (``x -> -x``), so one model
serves both.

The search is a Viterbi pass over the hand's chord events (notes starting within
``CHORD_WINDOW_S`` of each other). Each state assigns distinct fingers to the chord's notes in
pitch order; a finger that still holds an earlier note cannot take a new one, which the pass
tracks along the best path to each state.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

CHORD_WINDOW_S = 0.03
"""Notes of one hand starting within this many seconds form one chord event."""

FINGERS = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class FingeringCosts:
    """Weights of the ergonomic cost, in units of "one white key of hand shift".

    Spans are in white-key pitches (23.5 mm at ``hand_scale`` 1) between the lower and the higher
    finger of a right hand: ``max_span[(1, 5)] = 8.0`` lets an average hand take an octave on
    any keys, not a ninth (a wider chord is rolled, :mod:`pipeline.synthetic.pianist.articulation`).
    """

    white_pitch_m: float = 0.0235
    natural_spacing: float = 1.0
    stretch: float = 0.6
    shift: float = 1.0
    shift_urgency_s: float = 0.12
    same_finger_new_key: float = 4.0
    same_finger_fast: float = 6.0
    fast_s: float = 0.14
    repeat_same_finger_fast: float = 1.5
    # Passing the thumb under (or crossing over it) is easiest from the middle finger.
    thumb_under: dict[int, float] = field(default_factory=lambda: {2: 2.4, 3: 1.0, 4: 1.5})
    bad_crossing: float = 12.0
    thumb_on_black: float = 2.5
    pinky_on_black: float = 1.0
    # The ring finger is the weakest and least independent: between a thumb and a little finger
    # on white keys it cannot both reach forward onto a black key and hold its own.
    ring_on_black: float = 0.8
    busy_finger: float = 60.0
    overreach: float = 100.0
    held_stretch: float = 25.0
    approach_s: float = 0.09
    # What the hand model presses with both fingers (IK on a held two-note chord, average hand):
    # the thumb reaches an octave from any finger, a little more from the little finger (so a
    # hand of scale 0.9 still takes an octave).
    max_span: dict[tuple[int, int], float] = field(
        default_factory=lambda: {
            (1, 2): 7.0,
            (1, 3): 7.5,
            (1, 4): 7.5,
            (1, 5): 8.0,
            (2, 3): 2.8,
            (2, 4): 4.2,
            (2, 5): 5.8,
            (3, 4): 2.3,
            (3, 5): 4.4,
            (4, 5): 3.2,
        }
    )
    # How far (white pitches) the thumb may pass under a finger, or a finger cross over it.
    max_crossing: dict[int, float] = field(default_factory=lambda: {2: 3.0, 3: 4.0, 4: 4.5})


@dataclass(frozen=True)
class _Event:
    """One chord event of one hand, notes sorted by x (mirrored for the left hand)."""

    notes: NDArray[np.int64]  # indices into the caller's note arrays
    onset_s: float
    x: NDArray[np.float64]  # (k,) key centres, mirrored for the left hand
    black: NDArray[np.bool_]  # (k,)
    offsets_s: NDArray[np.float64]  # (k,)
    keys: NDArray[np.int64]  # (k,)


def plan_fingering(
    onset_s: NDArray[np.float64],
    offset_s: NDArray[np.float64],
    key: NDArray[np.int64],
    key_x: NDArray[np.float64],
    is_black: NDArray[np.bool_],
    *,
    right_hand: bool,
    hand_scale: float = 1.0,
    costs: FingeringCosts | None = None,
) -> NDArray[np.int8]:
    """Choose a finger (1 thumb .. 5 little finger) for every note of one hand.

    Parameters
    ----------
    onset_s, offset_s
        (n,) note start and end times in seconds.
    key
        (n,) key indices 0..87.
    key_x
        (88,) x of each key's centre in metres (the piano frame).
    is_black
        (88,) True for black keys.
    right_hand
        Which hand plays these notes; the left hand is planned on the mirrored keyboard.
    hand_scale
        Hand size relative to an average adult hand (spans scale with it).

    Returns
    -------
    (n,) int8 fingers 1..5. Chords of more than five notes keep the five widest-spaced notes
    planned and give the rest the finger of their nearest planned neighbour.
    """
    costs = costs or FingeringCosts()
    fingers = np.zeros(len(key), dtype=np.int8)
    if len(key) == 0:
        return fingers
    mirror = 1.0 if right_hand else -1.0
    events = _chord_events(onset_s, offset_s, key, key_x * mirror, is_black)
    choice = _viterbi(events, costs, hand_scale)
    for event, assignment in zip(events, choice, strict=True):
        fingers[event.notes] = assignment
    return fingers


def _chord_events(onset_s, offset_s, key, x, is_black) -> list[_Event]:
    order = np.lexsort((x[key], onset_s))
    events: list[_Event] = []
    start = 0
    for i in range(1, len(order) + 1):
        if i == len(order) or onset_s[order[i]] - onset_s[order[start]] > CHORD_WINDOW_S:
            notes = order[start:i]
            notes = notes[np.argsort(x[key[notes]], kind="stable")]
            events.append(_make_event(notes, onset_s, offset_s, key, x, is_black))
            start = i
    return events


def _make_event(notes, onset_s, offset_s, key, x, is_black) -> _Event:
    keys = key[notes]
    return _Event(
        notes=notes,
        onset_s=float(onset_s[notes].min()),
        x=x[keys],
        black=is_black[keys],
        offsets_s=offset_s[notes],
        keys=keys,
    )


def _states(k: int) -> NDArray[np.int64]:
    """(m, k) every increasing choice of k fingers out of five (k <= 5)."""
    return np.array(list(itertools.combinations(FINGERS, min(k, 5))), dtype=np.int64)


def _natural_offsets(costs: FingeringCosts, scale: float) -> NDArray[np.float64]:
    """(6,) natural x of each finger relative to the hand (index 0 unused), in metres."""
    spacing = costs.white_pitch_m * costs.natural_spacing * scale
    return np.array([0.0, -2, -1, 0, 1, 2]) * spacing


def _state_costs(event: _Event, states, costs: FingeringCosts, scale: float):
    """Hand position (m,) and unary cost (m,) of each state; inf where a span is impossible."""
    x, black = _planned_notes(event)
    natural = _natural_offsets(costs, scale)
    centre = np.mean(x[None, :] - natural[states], axis=1)
    deviation = (x[None, :] - natural[states] - centre[:, None]) / (costs.white_pitch_m * scale)
    cost = costs.stretch * np.sum(deviation**2, axis=1)
    cost += costs.thumb_on_black * np.sum((states == 1) & black[None, :], axis=1)
    cost += costs.pinky_on_black * np.sum((states == 5) & black[None, :], axis=1)
    cost += costs.ring_on_black * np.sum((states == 4) & black[None, :], axis=1)
    cost += _span_penalty(x, states, costs, scale)
    return centre, cost


def _planned_notes(event: _Event):
    """The notes a state assigns fingers to: all, or five of a chord that has more."""
    if len(event.x) <= 5:
        return event.x, event.black
    keep = _widest_five(len(event.x))
    return event.x[keep], event.black[keep]


def _widest_five(k: int) -> NDArray[np.int64]:
    return np.unique(np.round(np.linspace(0, k - 1, 5)).astype(np.int64))


def _span_penalty(x, states, costs: FingeringCosts, scale: float) -> NDArray[np.float64]:
    """(m,) the cost of the finger pairs of each state that span more than a hand can.

    ``overreach`` per white key beyond a pair's limit: a chord out of every state's reach still
    gets the fingering that misses it least (the performer rolls it). Two fingers on one key
    are impossible (inf).
    """
    penalty = np.zeros(len(states))
    k = states.shape[1]
    for a, b in itertools.combinations(range(k), 2):
        span = (x[b] - x[a]) / (costs.white_pitch_m * scale)
        limit = np.array([costs.max_span[(int(fa), int(fb))] for fa, fb in states[:, [a, b]]])
        penalty += costs.overreach * np.maximum(span - limit, 0.0)
        penalty[span <= 0.0] = np.inf
    return penalty


def _viterbi(events: list[_Event], costs: FingeringCosts, scale: float) -> list[NDArray]:
    states = [_states(len(e.x)) for e in events]
    positions, unary = zip(
        *(_state_costs(e, s, costs, scale) for e, s in zip(events, states, strict=True)),
        strict=True,
    )
    total = _feasible(unary[0].copy())
    busy = [_busy_after(events[0], s) for s in states[0]]
    back: list[NDArray[np.int64]] = []
    for i in range(1, len(events)):
        step = _transition_costs(
            events[i - 1],
            events[i],
            states[i - 1],
            states[i],
            positions[i - 1],
            positions[i],
            busy,
            costs,
            scale,
        )
        # An event no state can play (two notes on one key) must not choose its predecessor
        # by index: every state of it then costs the same.
        here = unary[i] if np.any(np.isfinite(unary[i])) else np.zeros_like(unary[i])
        candidates = total[:, None] + step + here[None, :]
        best = np.argmin(candidates, axis=0)
        total = _feasible(candidates[best, np.arange(len(best))])
        busy = [_merge_busy(busy[b], events[i], s) for b, s in zip(best, states[i], strict=True)]
        back.append(best)
    return _backtrack(states, events, total, back)


def _feasible(total: NDArray[np.float64]) -> NDArray[np.float64]:
    # A chord no state can play (too wide) keeps every state possible at a high price, so the
    # pass never dead-ends; such chords are rare and reported by the caller's checks.
    if np.all(~np.isfinite(total)):
        return np.full_like(total, 1e6)
    return total


def _busy_after(event: _Event, state) -> NDArray[np.float64]:
    """(6,) time until which each finger is held down after ``event`` with ``state``."""
    busy = np.full(6, -np.inf)
    offsets = _planned_offsets(event)
    busy[state] = offsets
    return busy


def _merge_busy(previous: NDArray[np.float64], event: _Event, state) -> NDArray[np.float64]:
    busy = previous.copy()
    busy[state] = _planned_offsets(event)
    return busy


def _planned_offsets(event: _Event) -> NDArray[np.float64]:
    if len(event.x) <= 5:
        return event.offsets_s
    return event.offsets_s[_widest_five(len(event.x))]


def _transition_costs(
    a: _Event, b: _Event, states_a, states_b, pos_a, pos_b, busy_a, costs, scale
) -> NDArray[np.float64]:
    """(m_a, m_b) cost of going from each state of ``a`` to each state of ``b``."""
    dt = max(b.onset_s - a.onset_s, 1e-3)
    pitch = costs.white_pitch_m * scale
    shift = np.abs(pos_b[None, :] - pos_a[:, None]) / pitch
    cost = costs.shift * shift * (1.0 + costs.shift_urgency_s / dt)
    cost += _busy_cost(b, states_b, busy_a, costs)
    x_a, _ = _planned_notes(a)
    x_b, _ = _planned_notes(b)
    keys_a = a.keys if len(a.x) <= 5 else a.keys[_widest_five(len(a.x))]
    keys_b = b.keys if len(b.x) <= 5 else b.keys[_widest_five(len(b.x))]
    offsets_a = _planned_offsets(a)
    for i, j in itertools.product(range(states_a.shape[1]), range(states_b.shape[1])):
        fa = states_a[:, i][:, None]
        fb = states_b[:, j][None, :]
        dx = (x_b[j] - x_a[i]) / pitch
        cost += _pair_cost(fa, fb, dx, keys_a[i] == keys_b[j], dt, costs)
        if offsets_a[i] > b.onset_s - costs.approach_s and keys_a[i] != keys_b[j]:
            cost += _held_stretch_cost(fa, fb, dx, costs)
    return cost


def _held_stretch_cost(fa, fb, dx, costs: FingeringCosts) -> NDArray[np.float64]:
    """A note still held while the next is approached: both fingers must be on their keys.

    The same finger would have to leave its key early; two fingers must span the distance in
    their natural order, except that the thumb may pass under (or a finger over it) within
    reach, which is how legato scales are played.
    """
    low = np.where(dx >= 0, fa, fb)
    high = np.where(dx >= 0, fb, fa)
    table = np.zeros((6, 6))
    for (f1, f2), span in costs.max_span.items():
        table[f1, f2] = span
    limit = table[np.minimum(low, high), np.maximum(low, high)]
    in_order = (low < high) & (np.abs(dx) <= limit)
    reach = np.array([costs.max_crossing.get(f, 0.0) for f in range(6)])
    thumb = (low == 1) | (high == 1)
    crossing = thumb & (low > high) & (np.abs(dx) <= reach[np.maximum(low, high)])
    return np.where(in_order | crossing, 0.0, costs.held_stretch)


def _busy_cost(b: _Event, states_b, busy_a, costs: FingeringCosts) -> NDArray[np.float64]:
    """(m_a, m_b): a finger still holding an earlier note cannot press a new one."""
    held = np.stack([busy > b.onset_s + 0.01 for busy in busy_a])  # (m_a, 6)
    uses = np.zeros((len(states_b), 6), dtype=bool)
    np.put_along_axis(uses, states_b, True, axis=1)
    conflicts = held.astype(np.int64) @ uses.T.astype(np.int64)
    return costs.busy_finger * conflicts


def _pair_cost(fa, fb, dx, same_key: bool, dt: float, costs: FingeringCosts):
    """Cost of note (finger ``fa``) followed by a note ``dx`` white pitches away (finger ``fb``)."""
    cost = np.zeros(np.broadcast_shapes(fa.shape, fb.shape))
    same = fa == fb
    if same_key:
        cost += np.where(same & (dt < costs.fast_s), costs.repeat_same_finger_fast, 0.0)
        return cost
    cost += np.where(same, costs.same_finger_new_key, 0.0)
    cost += np.where(same & (dt < costs.fast_s), costs.same_finger_fast, 0.0)
    if abs(dx) > 6.0 or dt > 0.6:
        return cost  # a leap or a pause: the hand repositions, crossings do not apply
    up = dx > 0
    crossed = (fb < fa) if up else (fb > fa)
    if not np.any(crossed):
        return cost
    thumb_under = (fb == 1) & (fa > 1) if up else (fa == 1) & (fb > 1)
    other = fa if up else fb
    reach_by_finger = np.array([costs.max_crossing.get(f, 0.0) for f in range(6)])
    reach = reach_by_finger[other]
    ok = thumb_under & (abs(dx) <= reach)
    weight_by_finger = np.array([costs.thumb_under.get(f, costs.bad_crossing) for f in range(6)])
    cost += np.where(crossed & ok, weight_by_finger[other], 0.0)
    cost += np.where(crossed & ~ok, costs.bad_crossing, 0.0)
    return cost


def _backtrack(states, events, total, back) -> list[NDArray]:
    index = int(np.argmin(total))
    chosen = [index]
    for pointers in reversed(back):
        index = int(pointers[index])
        chosen.append(index)
    chosen.reverse()
    return [_assign(e, s[c]) for e, s, c in zip(events, states, chosen, strict=True)]


def _assign(event: _Event, state) -> NDArray[np.int64]:
    """Fingers for every note of ``event`` (extra chord notes take their neighbour's finger)."""
    if len(event.x) <= 5:
        return state
    keep = _widest_five(len(event.x))
    nearest = np.abs(np.arange(len(event.x))[:, None] - keep[None, :]).argmin(axis=1)
    return state[nearest]
