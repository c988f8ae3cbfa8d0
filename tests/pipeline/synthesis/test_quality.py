"""The motion-quality measures on motions whose answers are known."""

from __future__ import annotations

import numpy as np

from pipeline.core.piano import key_target_point
from pipeline.core.skeleton import FINGERTIPS
from pipeline.data.dataset import FPS
from pipeline.synthesis.quality import (
    hands_intersect,
    jerk,
    joint_limits,
    tips_in_unheld_keys,
)
from tests.pipeline.synthesis.tiny import melody, motion


def _hands(frames: int = 20):
    return motion(melody(1, 2.0), frames)


def test_jerk_is_zero_at_constant_velocity_and_exact_on_a_cubic():
    t = np.arange(30) / FPS
    joints = np.zeros((30, 2, 21, 3))
    joints[..., 0] = (0.1 * t)[:, None, None]
    assert jerk(joints) < 1e-9
    joints[..., 0] = (t**3)[:, None, None]  # third derivative 6 m/s^3 everywhere
    assert abs(jerk(joints) - 6.0) < 1e-4
    assert jerk(joints[:3]) is None


def test_hands_apart_do_not_intersect_and_hands_on_top_of_each_other_do():
    joints, _ = _hands()
    joints[:, 1] = joints[:, 0] + np.array([0.3, 0.0, 0.0])
    assert hands_intersect(joints) == 0.0
    joints[:, 1] = joints[:, 0] + np.array([0.005, 0.0, 0.0])
    assert hands_intersect(joints) == 1.0


def test_a_fingertip_inside_a_key_counts_only_where_the_key_is_not_held():
    joints = np.zeros((2, 2, 21, 3))
    joints[:] = np.array([0.0, -0.5, 0.5])  # every point far above and in front of the keys
    tip = FINGERTIPS[1]
    joints[:, 1, tip] = key_target_point(39) - np.array([0.0, 0.0, 0.005])  # inside key 39
    held = np.zeros((2, 88), dtype=bool)
    held[0, 39] = True
    assert tips_in_unheld_keys(joints, held) == 1 / 20  # frame 1 of 10 tips x 2 frames


def test_joint_limits_see_a_finger_bent_backwards():
    _, mano = _hands()
    assert joint_limits(mano)["share"] == 0.0
    left, right = mano
    bent = right.pose.copy()
    bent[:, 0:3] = [0.0, 0.0, -2.5]  # the index MCP far past any limit
    from pipeline.data.dataset import ManoParams

    wrong = ManoParams(right.global_translation, right.global_rotation, bent, right.shape)
    figures = joint_limits((left, wrong))
    assert figures["share"] == 0.5 and figures["max_excess_deg"] > 30
