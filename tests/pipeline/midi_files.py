"""Standard MIDI Files built byte by byte, for tests that need what no writer produces.

Independent of mido and of :mod:`pipeline.core.midi`, so that the reader is checked against the
format
itself: running status, SMPTE division, foreign chunks, cut and corrupt files.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable


def vlq(value: int) -> bytes:
    """A variable-length quantity (7 bits a byte, high bit set on all but the last)."""
    if value < 0:
        raise ValueError("variable-length quantities are non-negative")
    out = [value & 0x7F]
    value >>= 7
    while value:
        out.append(0x80 | (value & 0x7F))
        value >>= 7
    return bytes(reversed(out))


def chunk(name: bytes, data: bytes) -> bytes:
    """A chunk: 4-byte name, 32-bit big-endian length, data."""
    return name + struct.pack(">L", len(data)) + data


def header(midi_type: int, n_tracks: int, division: int = 480) -> bytes:
    """The MThd chunk; ``division`` is ticks per beat, or the raw 16-bit field for SMPTE."""
    return chunk(b"MThd", struct.pack(">HHH", midi_type, n_tracks, division))


def smpte_division(fps: int, ticks_per_frame: int) -> int:
    """The raw division field of an SMPTE file (``fps`` 24, 25, 29 or 30)."""
    return ((256 - fps) << 8) | ticks_per_frame


def track(events: Iterable[tuple[int, bytes]], *, end: bool = True) -> bytes:
    """An MTrk chunk from ``(delta_ticks, event_bytes)``; the bytes are written as given, so
    dropping a status byte writes running status."""
    data = b"".join(vlq(delta) + raw for delta, raw in events)
    if end:
        data += vlq(0) + END_OF_TRACK
    return chunk(b"MTrk", data)


def smf(midi_type: int, tracks: list[bytes], division: int = 480) -> bytes:
    """A whole file."""
    return header(midi_type, len(tracks), division) + b"".join(tracks)


def on(pitch: int, velocity: int = 64, channel: int = 0) -> bytes:
    return bytes([0x90 | channel, pitch, velocity])


def off(pitch: int, velocity: int = 0, channel: int = 0) -> bytes:
    return bytes([0x80 | channel, pitch, velocity])


def cc(number: int, value: int, channel: int = 0) -> bytes:
    return bytes([0xB0 | channel, number, value])


def tempo(us_per_beat: int) -> bytes:
    return b"\xff\x51\x03" + us_per_beat.to_bytes(3, "big")


def time_signature(numerator: int, denominator: int) -> bytes:
    return b"\xff\x58\x04" + bytes([numerator, denominator.bit_length() - 1, 24, 8])


def track_name(name: str) -> bytes:
    raw = name.encode("latin1")
    return b"\xff\x03" + vlq(len(raw)) + raw


END_OF_TRACK = b"\xff\x2f\x00"
