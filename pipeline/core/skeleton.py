"""The contract's two-hand skeleton: every array of joints is ``(..., HANDS, JOINTS, ...)``.

Hand 0 is the left hand, 1 the right. The 21 joints of a hand follow MediaPipe's order: the
wrist, then four joints per digit from the thumb to the little finger, base to tip::

    0 wrist
    1-4   thumb   (CMC, MCP, IP, tip)
    5-8   index   (MCP, PIP, DIP, tip)
    9-12  middle
    13-16 ring
    17-20 little
"""

from __future__ import annotations

from typing import Literal

#: Hands per frame: 0 left, 1 right.
HANDS = 2
#: Joints per hand.
JOINTS = 21
Side = Literal["left", "right"]
#: The hands' names, in the order of the hand axis.
SIDES: tuple[Side, Side] = ("left", "right")
FINGER_NAMES: tuple[str, ...] = ("thumb", "index", "middle", "ring", "little")

#: The fingertips, thumb to little finger.
FINGERTIPS: tuple[int, ...] = (4, 8, 12, 16, 20)
#: Each finger's first joint: the thumb's CMC and the four knuckles (MCPs).
FINGER_BASES: tuple[int, ...] = (1, 5, 9, 13, 17)
#: Joints rigid with the wrist: the wrist and the finger bases.
PALM_JOINTS: tuple[int, ...] = (0, *FINGER_BASES)
#: Parent of each joint (-1 for the wrist): a finger base hangs from the wrist.
PARENTS: tuple[int, ...] = (-1, *(0 if j in FINGER_BASES else j - 1 for j in range(1, JOINTS)))
#: The 20 bones as ``(parent, child)``.
BONES: tuple[tuple[int, int], ...] = tuple((PARENTS[j], j) for j in range(1, JOINTS))

JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
    "index_mcp",
    "index_pip",
    "index_dip",
    "index_tip",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "middle_tip",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "ring_tip",
    "pinky_mcp",
    "pinky_pip",
    "pinky_dip",
    "pinky_tip",
)
