"""Colours shared by the views, so that a finger or a hand looks the same everywhere."""

from __future__ import annotations

FINGER_COLORS = ("#d55e00", "#e69f00", "#f0e442", "#56b4e9", "#cc79a7")
"""Thumb to little finger (Okabe-Ito colours, told apart with colour-blindness too). No green:
the 3D view draws pressed keys green."""


HAND_COLORS = ("#4fc3f7", "#ffb74d")
"""Left hand sky blue, right hand orange: in the camera views, the 3D view and the timeline."""


def hex_to_rgb(color: str) -> tuple[float, float, float]:
    """``"#rrggbb"`` as RGB in [0, 1]."""
    value = color.lstrip("#")
    return tuple(int(value[i : i + 2], 16) / 255.0 for i in (0, 2, 4))  # type: ignore[return-value]
