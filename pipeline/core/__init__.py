"""The domain's vocabulary and shared plumbing; imports nothing else from ``pipeline``.

Skeleton and piano geometry, MIDI, the hand template, model and 27 DoFs, rotations, the
key-press metrics, and the helpers every stage uses: errors, progress, atomic writes and the
checked JSON, NPZ and pickle readers.
"""
