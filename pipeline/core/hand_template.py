"""The hand's skeleton layout (MANO's) and the built-in hand template.

The template is this project's own geometry, not MANO's data: a right hand built from
anthropometric bone lengths, a procedural skin of one tube per digit and a rounded palm slab,
linear-blend-skinning weights, and ten shape coefficients. The left hand is its mirror image.

Rest frame (the same as MANO's, so that MANO pose values move it the same way)
-------------------------------------------------------------------------------
Right hand, flat, wrist joint at the origin, metres:

- fingers point along **-x** (from the wrist towards the fingertips),
- the back of the hand faces **+y** (the palm faces -y),
- the thumb is on the **+z** side.

The left hand is the right one mirrored through the y-z plane (``x -> -x``): its fingers point
along +x, its palm faces -y, its thumb is on the +z side. As in MANO, the same rotation vector
means the same rotation in this frame for both hands, so a right-hand pose copied to the left
hand does *not* give mirrored motion; :func:`pipeline.core.hand_model.mirror_pose` converts one.

Shape coefficients
------------------
``betas`` move joints and skin linearly (``rest = template + shapedirs @ betas``). One unit is
about one standard deviation of adult variation; see :data:`SHAPE_COEFFICIENTS`. The shape
space is exactly linear: the skin is an affine function of the anatomical dimensions, and each
coefficient changes those dimensions linearly.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from pipeline.core.skeleton import SIDES, Side

__all__ = [
    "DIGIT_JOINTS",
    "DIGIT_NAMES",
    "MANO21_TO_MEDIAPIPE",
    "MANO_JOINT_NAMES",
    "MANO_PARENTS",
    "MANO_TIP_VERTEX_IDS",
    "NUM_BETAS",
    "SHAPE_COEFFICIENTS",
    "HandParams",
    "builtin_hand_params",
]


#: MANO's 16 joints, in MANO's order.
MANO_JOINT_NAMES: tuple[str, ...] = (
    "wrist",
    "index_mcp",
    "index_pip",
    "index_dip",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "pinky_mcp",
    "pinky_pip",
    "pinky_dip",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
)
#: Parent of each MANO joint (-1 for the wrist, the root).
MANO_PARENTS: tuple[int, ...] = (-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14)


#: Digits in the contract's order, and each digit's three MANO joints (base, middle, distal).
DIGIT_NAMES: tuple[str, ...] = ("thumb", "index", "middle", "ring", "pinky")
DIGIT_JOINTS: tuple[tuple[int, int, int], ...] = (
    (13, 14, 15),
    (1, 2, 3),
    (4, 5, 6),
    (10, 11, 12),
    (7, 8, 9),
)

#: Official MANO's fingertip vertices, thumb to pinky (what smplx and HaMeR use).
MANO_TIP_VERTEX_IDS: tuple[int, ...] = (745, 317, 444, 556, 673)

#: ``joints21 = mano21[..., MANO21_TO_MEDIAPIPE, :]`` where ``mano21`` is the 16 MANO joints
#: followed by the five tips (thumb, index, middle, ring, pinky), as smplx orders them.
MANO21_TO_MEDIAPIPE: tuple[int, ...] = (
    0,
    13,
    14,
    15,
    16,
    1,
    2,
    3,
    17,
    4,
    5,
    6,
    18,
    10,
    11,
    12,
    19,
    7,
    8,
    9,
    20,
)

NUM_BETAS = 10

#: What each shape coefficient of the built-in template does, per unit (about one SD).
SHAPE_COEFFICIENTS: tuple[str, ...] = (
    "size: every length and width +5% (hand length +0.95 cm)",
    "palm width: knuckle spread and palm breadth +5%",
    "finger-to-palm proportion: fingers +4.5%, palm ~3% shorter (hand length +0.2 cm)",
    "thumb length: thumb segments +5%",
    "knuckle arch: index and pinky knuckles 3 mm, ring 1.5 mm further palmar",
    "girth: digit widths and thicknesses +6%",
    "index vs ring: index +2%, ring -2% (the 2D:4D ratio)",
    "little finger length: pinky segments +5%",
    "palm thickness: +8%",
    "phalanx proportion: proximal segments +4%, middle and distal ones shorter",
)


@dataclass(frozen=True, eq=False)
class HandParams:
    """Everything the hand layer needs to know about one hand model (numpy, float64).

    Parameters
    ----------
    side
        ``"left"`` or ``"right"``.
    v_template
        ``(V, 3)`` rest-pose skin vertices for ``betas = 0``, metres.
    shapedirs
        ``(V, 3, 10)`` vertex offsets per unit shape coefficient, metres.
    posedirs
        ``(V, 3, 135)`` pose-corrective offsets per element of ``R_j - I`` (joints 1..15,
        row-major), as in MANO; ``None`` when the model has none (the built-in template).
    joints
        ``(16, 3)`` rest joint positions for ``betas = 0``, MANO order, metres.
    joint_shapedirs
        ``(16, 3, 10)`` joint offsets per unit shape coefficient.
    weights
        ``(V, 16)`` skinning weights, rows summing to 1.
    faces
        ``(T, 3)`` int64 triangles, counter-clockwise seen from outside.
    tip_vertex_ids
        ``(5,)`` the fingertip vertices, thumb to pinky.
    hands_mean
        ``(45,)`` MANO's mean pose (zeros for the built-in template). The layer never adds it:
        pass ``pose + hands_mean`` to reproduce MANO layers built with ``flat_hand_mean=False``.
    source
        Where the model came from (``"built-in"`` or the file path), for messages.
    """

    side: Side
    v_template: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray | None
    joints: np.ndarray
    joint_shapedirs: np.ndarray
    weights: np.ndarray
    faces: np.ndarray
    tip_vertex_ids: np.ndarray
    hands_mean: np.ndarray
    source: str = "built-in"

    def __post_init__(self) -> None:
        if self.side not in SIDES:
            raise ValueError(f"side must be 'left' or 'right', got {self.side!r}")
        v = self.v_template.shape[0]
        expected = {
            "v_template": (v, 3),
            "shapedirs": (v, 3, NUM_BETAS),
            "joints": (16, 3),
            "joint_shapedirs": (16, 3, NUM_BETAS),
            "weights": (v, 16),
            "tip_vertex_ids": (5,),
            "hands_mean": (45,),
        }
        if self.posedirs is not None:
            expected["posedirs"] = (v, 3, 135)
        for name, shape in expected.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"{name} must have shape {shape}, got {getattr(self, name).shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"faces must have shape (T, 3), got {self.faces.shape}")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= v):
            raise ValueError("faces index vertices that do not exist")
        if self.tip_vertex_ids.min() < 0 or self.tip_vertex_ids.max() >= v:
            raise ValueError("tip_vertex_ids index vertices that do not exist")

    @property
    def num_verts(self) -> int:
        return int(self.v_template.shape[0])

    def mirrored(self) -> HandParams:
        """The same model for the other hand: geometry mirrored ``x -> -x``, faces re-wound.

        Pose-corrective offsets, if any, cannot be mirrored without knowing the pose mapping,
        so a model with ``posedirs`` refuses (load the official file for the other side).
        """
        if self.posedirs is not None:
            raise ValueError(
                "a model with pose correctives cannot be mirrored; load its other side"
            )
        flip = np.array([-1.0, 1.0, 1.0])
        other: Side = "left" if self.side == "right" else "right"
        return HandParams(
            side=other,
            v_template=self.v_template * flip,
            shapedirs=self.shapedirs * flip[:, None],
            posedirs=None,
            joints=self.joints * flip,
            joint_shapedirs=self.joint_shapedirs * flip[:, None],
            weights=self.weights,
            # A reflection turns every triangle inside out; swapping two corners restores
            # outward normals.
            faces=self.faces[:, [0, 2, 1]],
            tip_vertex_ids=self.tip_vertex_ids,
            hands_mean=self.hands_mean * np.tile([1.0, -1.0, -1.0], 15),
            source=self.source,
        )


# --------------------------------------------------------------------------------------------
# Built-in anatomy (right hand, metres). Digit rows: thumb, index, middle, ring, pinky.
# --------------------------------------------------------------------------------------------

CM = 0.01


def _direction(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector: from -x turned ``azimuth`` towards +z (thumb side), ``elevation`` towards +y."""
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    return np.array([-np.cos(el) * np.cos(az), np.sin(el), np.cos(el) * np.sin(az)])


@dataclass(frozen=True)
class _Anatomy:
    """The dimensions the template is built from; every field is linear in the betas."""

    # Base joint of each digit: thumb CMC, then the four MCPs.
    base: np.ndarray  # (5, 3)
    # Segment lengths: base -> middle joint, middle -> distal joint, distal joint -> tip.
    length: np.ndarray  # (5, 3)
    # Lateral half-width of the skin at the base, middle and distal joints and at the tip cap.
    halfwidth: np.ndarray  # (5, 4)
    # Half-width of the skin where the digit's tube starts, inside the palm.
    entry_halfwidth: np.ndarray  # (5,)
    # Palm slab: half-width and half-thickness at the wrist, half-thickness at the knuckles,
    # skin margin beyond the outer fingers, lateral (z) centre at the wrist, how far the slab
    # reaches behind the wrist joint, and its dorsal-palmar (y) centre.
    palm_wrist_halfwidth: np.ndarray
    palm_wrist_halfthickness: np.ndarray
    palm_knuckle_halfthickness: np.ndarray
    palm_margin: np.ndarray
    palm_wrist_z: np.ndarray
    palm_behind_wrist: np.ndarray
    palm_y: np.ndarray


# Fixed (shape-independent) rest directions of the digits and thickness/width ratios.
_DIRECTIONS = np.stack(
    [
        _direction(36.0, -12.0),  # thumb: spread from the index and slightly palmar
        _direction(4.0, 0.0),
        _direction(0.0, 0.0),
        _direction(-4.0, 0.0),
        _direction(-9.0, 0.0),
    ]
)
_THICKNESS_RATIO = np.array([0.82, 0.86, 0.86, 0.86, 0.86])
# Angle by which the thumb pad faces away from the palm normal towards the fingers.
_THUMB_PAD_DEG = 45.0


def _base_anatomy() -> _Anatomy:
    """Adult mean proportions.

    Joint-centre segment lengths follow published phalanx and metacarpal lengths (e.g.
    Buryanov & Kotiuk 2010; Hamilton & Dunsmuir 2002), with the soft tissue of the fingertip
    added to the distal segment. Hand length, wrist to middle fingertip, is 19.0 cm; the palm is
    about 8.5 cm wide across the knuckles.
    """
    a = np.array
    return _Anatomy(
        base=a(
            [
                [-2.6, -0.8, 2.2],  # thumb CMC
                [-9.0, -0.2, 2.4],  # index MCP
                [-9.3, 0.0, 0.4],  # middle MCP
                [-8.8, -0.2, -1.5],  # ring MCP
                [-8.0, -0.5, -3.3],  # pinky MCP
            ]
        )
        * CM,
        length=a(
            [
                [4.6, 3.2, 2.7],
                [4.0, 2.45, 2.15],
                [4.5, 2.8, 2.4],
                [4.2, 2.7, 2.35],
                [3.3, 2.0, 2.1],
            ]
        )
        * CM,
        halfwidth=a(
            [
                [1.55, 1.15, 1.05, 0.90],
                [1.10, 1.02, 0.88, 0.78],
                [1.10, 1.04, 0.90, 0.80],
                [1.05, 0.98, 0.85, 0.76],
                [0.95, 0.86, 0.75, 0.68],
            ]
        )
        * CM,
        entry_halfwidth=a([1.2, 1.0, 1.0, 0.95, 0.85]) * CM,
        palm_wrist_halfwidth=a(2.9 * CM),
        palm_wrist_halfthickness=a(1.75 * CM),
        palm_knuckle_halfthickness=a(1.35 * CM),
        palm_margin=a(0.3 * CM),
        palm_wrist_z=a(0.2 * CM),
        palm_behind_wrist=a(1.5 * CM),
        palm_y=a(-0.3 * CM),
    )


def _scaled(anatomy: _Anatomy, factor: float) -> _Anatomy:
    return dataclasses.replace(
        anatomy, **{f.name: getattr(anatomy, f.name) * factor for f in dataclasses.fields(anatomy)}
    )


def _with_lengths(anatomy: _Anatomy, rows: list[int], cols: list[int], factor: float) -> _Anatomy:
    length = anatomy.length.copy()
    length[np.ix_(rows, cols)] *= factor
    return dataclasses.replace(anatomy, length=length)


def _palm_width(anatomy: _Anatomy, factor: float) -> _Anatomy:
    base = anatomy.base.copy()
    centre = base[1:, 2].mean()
    base[1:, 2] = centre + (base[1:, 2] - centre) * factor
    base[0, 2] *= factor
    return dataclasses.replace(
        anatomy,
        base=base,
        palm_margin=anatomy.palm_margin * factor,
        palm_wrist_halfwidth=anatomy.palm_wrist_halfwidth * (1.0 + (factor - 1.0) * 0.6),
    )


def _knuckle_arch(anatomy: _Anatomy, depth: float) -> _Anatomy:
    """Deepen the transverse metacarpal arch: outer knuckles move palmar (-y)."""
    base = anatomy.base.copy()
    base[[1, 4], 1] -= depth
    base[3, 1] -= 0.5 * depth
    return dataclasses.replace(anatomy, base=base)


def _finger_to_palm(anatomy: _Anatomy, factor: float) -> _Anatomy:
    """Longer fingers on a shorter palm.

    The knuckles move towards the wrist by 0.62 times the middle finger's growth: the value
    that makes the change orthogonal to uniform scaling (in joint space), so that this
    coefficient alters proportion, not size.
    """
    length = anatomy.length.copy()
    base = anatomy.base.copy()
    growth = anatomy.length[2].sum() * (factor - 1.0)
    length[1:] *= factor
    base[1:, 0] *= (base[2, 0] + 0.62 * growth) / base[2, 0]
    return dataclasses.replace(anatomy, length=length, base=base)


def _phalanx_proportion(anatomy: _Anatomy, factor: float) -> _Anatomy:
    """Longer proximal segments, shorter middle and distal ones.

    The two outer segments lose 1.76 times what the proximal one gains, again the value that
    makes the change orthogonal to uniform scaling.
    """
    length = anatomy.length.copy()
    growth = length[:, 0] * (factor - 1.0)
    length[:, 0] *= factor
    outer = length[:, 1] + length[:, 2]
    length[:, 1:] *= ((outer - 1.76 * growth) / outer)[:, None]
    return dataclasses.replace(anatomy, length=length)


def _girth(anatomy: _Anatomy, factor: float) -> _Anatomy:
    return dataclasses.replace(
        anatomy,
        halfwidth=anatomy.halfwidth * factor,
        entry_halfwidth=anatomy.entry_halfwidth * factor,
    )


def _palm_thickness(anatomy: _Anatomy, factor: float) -> _Anatomy:
    return dataclasses.replace(
        anatomy,
        palm_wrist_halfthickness=anatomy.palm_wrist_halfthickness * factor,
        palm_knuckle_halfthickness=anatomy.palm_knuckle_halfthickness * factor,
    )


THUMB, INDEX, RING, PINKY = [0], [1], [3], [4]
ALL_SEGMENTS = [0, 1, 2]

# One function per coefficient: the anatomy at +1 unit of that coefficient alone. The set is
# chosen to be non-redundant (no coefficient is nearly a sum of others, as "palm length" +
# "finger length" + "thumb length" would be of "size"), so that the directions are close to
# orthogonal in joint space.
_SHAPE_EFFECTS: tuple[Callable[[_Anatomy], _Anatomy], ...] = (
    lambda a: _scaled(a, 1.05),
    lambda a: _palm_width(a, 1.05),
    lambda a: _finger_to_palm(a, 1.045),
    lambda a: _with_lengths(a, THUMB, ALL_SEGMENTS, 1.05),
    lambda a: _knuckle_arch(a, 0.3 * CM),
    lambda a: _girth(a, 1.06),
    lambda a: _with_lengths(_with_lengths(a, INDEX, ALL_SEGMENTS, 1.02), RING, ALL_SEGMENTS, 0.98),
    lambda a: _with_lengths(a, PINKY, ALL_SEGMENTS, 1.05),
    lambda a: _palm_thickness(a, 1.08),
    lambda a: _phalanx_proportion(a, 1.04),
)
assert len(_SHAPE_EFFECTS) == NUM_BETAS == len(SHAPE_COEFFICIENTS)


def _anatomy_for(betas: np.ndarray) -> _Anatomy:
    """The anatomy at ``betas``: the base plus the linear sum of each coefficient's change."""
    base = _base_anatomy()
    fields = {f.name: getattr(base, f.name).copy() for f in dataclasses.fields(base)}
    for beta, effect in zip(betas, _SHAPE_EFFECTS, strict=True):
        moved = effect(base)
        for name in fields:
            fields[name] = fields[name] + beta * (getattr(moved, name) - getattr(base, name))
    return _Anatomy(**fields)


# --------------------------------------------------------------------------------------------
# Skin construction.
# --------------------------------------------------------------------------------------------

_FINGER_AROUND = 10
_PALM_AROUND = 20
# Ring stations per stretch of a digit's tube: entry -> base joint, base -> middle joint,
# middle -> distal joint, distal joint -> start of the tip cap (fractions of each stretch).
_DIGIT_STATIONS = ((0.0, 0.5), (0.0, 0.2, 0.4, 0.6, 0.8), (0.0, 0.25, 0.5, 0.75), (0.0, 0.35, 0.7))
_CAP_ANGLES_DEG = (0.0, 30.0, 55.0, 75.0)
# Half-widths (metres) of the weight blend across the root->base, base->middle and
# middle->distal joints: wide at the knuckles, narrower at the small joints.
_BLEND = (0.009, 0.0045, 0.0035)
_THUMB_BLEND = (0.012, 0.006, 0.004)
_PALM_STATIONS = 11
_PALM_DOME_DEG = (35.0, 65.0)
_PALM_EXPONENT = 0.6  # superellipse: < 1 gives the palm its boxy cross-section


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _palmar() -> np.ndarray:
    return np.array([0.0, -1.0, 0.0])


def _digit_frame(digit: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Right-handed ``(u, v, d)``: lateral, pad (palmar) and along-the-digit unit vectors."""
    d = _DIRECTIONS[digit]
    pad = _palmar()
    if digit == 0:
        toward_fingers = np.array([0.0, 0.0, -1.0])
        t = np.radians(_THUMB_PAD_DEG)
        pad = np.cos(t) * pad + np.sin(t) * toward_fingers
    v = _unit(pad - np.dot(pad, d) * d)
    u = np.cross(v, d)
    return u, v, d


@dataclass(frozen=True)
class _Tube:
    """Ring centres and radii of one generalized cylinder, plus per-ring skin weights."""

    centres: np.ndarray  # (R, 3)
    radius_u: np.ndarray  # (R,)
    radius_v: np.ndarray  # (R,)
    weights: np.ndarray  # (R, 16)
    start_apex: np.ndarray | None  # (3,) closes the first ring, or None for a flat cap
    end_apex: np.ndarray  # (3,)
    end_weights: np.ndarray  # (16,)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def _chain_weights(
    s: np.ndarray, boundaries: np.ndarray, halfwidths: tuple[float, ...], joints: tuple[int, ...]
) -> np.ndarray:
    """Weights along a digit: ``joints[k]`` owns ``boundaries[k-1] <= s < boundaries[k]``,
    blended smoothly over ``+-halfwidths[k]`` around each boundary."""
    steps = [
        _smoothstep((s - b) / (2.0 * h) + 0.5) for b, h in zip(boundaries, halfwidths, strict=True)
    ]
    w = np.zeros((s.size, 16))
    owners = (
        [1.0 - steps[0]] + [steps[k] - steps[k + 1] for k in range(len(steps) - 1)] + [steps[-1]]
    )
    for joint, share in zip(joints, owners, strict=True):
        w[:, joint] += share
    return w


def _digit_tube(
    anatomy: _Anatomy, digit: int, weights_anatomy: _Anatomy
) -> tuple[_Tube, np.ndarray]:
    """The tube of one digit and its three joint positions (base, middle, distal) plus tip."""
    _, _, d = _digit_frame(digit)
    base = anatomy.base[digit]
    lengths = anatomy.length[digit]
    halfwidth = anatomy.halfwidth[digit]
    joints = base + np.cumsum(np.concatenate([[0.0], lengths]))[:, None] * d  # base, mid, dist, tip
    entry = base - 0.45 * lengths[0] * d
    cap = halfwidth[3]
    cap_start = joints[2] + (lengths[2] - cap) * d
    knots = np.stack([entry, joints[0], joints[1], joints[2], cap_start])
    knot_radius = np.array([anatomy.entry_halfwidth[digit], *halfwidth])
    centres, radius = [], []
    for stretch, fractions in enumerate(_DIGIT_STATIONS):
        for f in fractions:
            centres.append(knots[stretch] + f * (knots[stretch + 1] - knots[stretch]))
            radius.append(
                knot_radius[stretch] + f * (knot_radius[stretch + 1] - knot_radius[stretch])
            )
    for angle in np.radians(_CAP_ANGLES_DEG):
        centres.append(cap_start + np.sin(angle) * cap * d)
        radius.append(np.cos(angle) * cap)
    centres_arr, radius_arr = np.array(centres), np.array(radius)

    # Weights come from the base anatomy (they do not change with shape): arc length of each
    # ring past the base joint, against the joint boundaries along the digit.
    ref_lengths = weights_anatomy.length[digit]
    ref_tube_s = _digit_arc_lengths(ref_lengths, weights_anatomy.halfwidth[digit, 3])
    boundaries = np.array([0.0, ref_lengths[0], ref_lengths[0] + ref_lengths[1]])
    chain = (0, *DIGIT_JOINTS[digit])
    blend = _THUMB_BLEND if digit == 0 else _BLEND
    weights = _chain_weights(ref_tube_s, boundaries, blend, chain)
    end_weights = np.zeros(16)
    end_weights[DIGIT_JOINTS[digit][2]] = 1.0
    tube = _Tube(
        centres=centres_arr,
        radius_u=radius_arr,
        radius_v=radius_arr * _THICKNESS_RATIO[digit],
        weights=weights,
        start_apex=entry - 0.3 * knot_radius[0] * d,
        end_apex=joints[3],
        end_weights=end_weights,
    )
    return tube, joints


def _digit_arc_lengths(lengths: np.ndarray, cap: float) -> np.ndarray:
    """Position of each ring along a digit, measured from the base joint (metres)."""
    knots = np.array(
        [-0.45 * lengths[0], 0.0, lengths[0], lengths[0] + lengths[1], lengths.sum() - cap]
    )
    s = [
        knots[k] + f * (knots[k + 1] - knots[k]) for k, fr in enumerate(_DIGIT_STATIONS) for f in fr
    ]
    s += [knots[-1] + np.sin(a) * cap for a in np.radians(_CAP_ANGLES_DEG)]
    return np.array(s)


def _palm_shape(anatomy: _Anatomy) -> dict[str, np.ndarray]:
    """Centre, half-width and half-thickness of each palm station, wrist to knuckles."""
    fingers = anatomy.base[1:]
    index_edge = fingers[0, 2] + anatomy.halfwidth[1, 0] + anatomy.palm_margin
    pinky_edge = fingers[3, 2] - anatomy.halfwidth[4, 0] - anatomy.palm_margin
    t = np.linspace(0.0, 1.0, _PALM_STATIONS)
    # The palm widens quickly beyond the wrist and keeps its width to the knuckles.
    widen = np.sin(0.5 * np.pi * t) ** 0.7
    x_start = anatomy.palm_behind_wrist
    x_end = fingers[1, 0] + 0.3 * CM  # just short of the middle knuckle; the dome covers it
    return {
        "x": x_start + t * (x_end - x_start),
        "z": anatomy.palm_wrist_z
        + widen * (0.5 * (index_edge + pinky_edge) - anatomy.palm_wrist_z),
        "halfwidth": anatomy.palm_wrist_halfwidth
        + widen * (0.5 * (index_edge - pinky_edge) - anatomy.palm_wrist_halfwidth),
        "halfthickness": anatomy.palm_wrist_halfthickness
        + t * (anatomy.palm_knuckle_halfthickness - anatomy.palm_wrist_halfthickness),
        "t": t,
    }


# The knuckle line slants: the pinky knuckle sits ~1 cm behind the index one. The palm's
# distal end is sheared to follow it (a fixed slope, so the skin stays linear in the betas).
_KNUCKLE_SLOPE = (-9.0 + 8.0) / (2.4 + 3.3)


def _superellipse(n: int) -> tuple[np.ndarray, np.ndarray]:
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    c, s = np.cos(phi), np.sin(phi)
    return np.sign(c) * np.abs(c) ** _PALM_EXPONENT, np.sign(s) * np.abs(s) ** _PALM_EXPONENT


def _ring_vertices(
    centre: np.ndarray,
    u: np.ndarray,
    v: np.ndarray,
    ru: float,
    rv: float,
    cos_t: np.ndarray,
    sin_t: np.ndarray,
) -> np.ndarray:
    return centre + ru * cos_t[:, None] * u + rv * sin_t[:, None] * v


def _tube_faces(
    n_rings: int, n_around: int, offset: int, start_cap: int, end_cap: int
) -> np.ndarray:
    """Triangles of a tube of ``n_rings`` rings, outward for a right-handed ``(u, v, d)``."""
    faces = []
    k = np.arange(n_around)
    k1 = (k + 1) % n_around
    for r in range(n_rings - 1):
        a, b = offset + r * n_around + k, offset + r * n_around + k1
        c, e = a + n_around, b + n_around
        faces.append(np.stack([a, b, e], axis=1))
        faces.append(np.stack([a, e, c], axis=1))
    first = offset + k
    last = offset + (n_rings - 1) * n_around + k
    last1 = offset + (n_rings - 1) * n_around + k1
    faces.append(np.stack([offset + k1, first, np.full(n_around, start_cap)], axis=1))
    faces.append(np.stack([last, last1, np.full(n_around, end_cap)], axis=1))
    return np.concatenate(faces)


@dataclass(frozen=True)
class _Skin:
    verts: np.ndarray
    faces: np.ndarray
    weights: np.ndarray
    tip_ids: np.ndarray


def _palm_weights(verts: np.ndarray, anatomy: _Anatomy) -> np.ndarray:
    """Palm skin belongs to the wrist, blending towards the nearest knuckle near the fingers."""
    fingers = anatomy.base[1:]
    nearest = np.argmin(np.abs(verts[:, None, 2] - fingers[None, :, 2]), axis=1)
    knuckle_x = fingers[nearest, 0]
    # Ramp from 2 cm behind the knuckle (0) to 1 cm beyond it (0.6).
    share = 0.6 * _smoothstep((knuckle_x + 2.0 * CM - verts[:, 0]) / (3.0 * CM))
    w = np.zeros((verts.shape[0], 16))
    w[:, 0] = 1.0 - share
    mcp = np.array([DIGIT_JOINTS[f + 1][0] for f in range(4)])
    w[np.arange(verts.shape[0]), mcp[nearest]] += share
    return w


def _build_skin(anatomy: _Anatomy, reference: _Anatomy) -> tuple[np.ndarray, _Skin]:
    """Joints ``(16, 3)`` and skin of the right hand with the given dimensions.

    ``reference`` is the base anatomy; skinning weights come from it so that they do not
    depend on shape.
    """
    joints16 = np.zeros((16, 3))
    verts, faces, weights, tips = [], [], [], []
    count = 0
    ring = np.linspace(0.0, 2.0 * np.pi, _FINGER_AROUND, endpoint=False)
    cos_f, sin_f = np.cos(ring), np.sin(ring)
    for digit in range(5):
        tube, joints = _digit_tube(anatomy, digit, reference)
        for joint, position in zip(DIGIT_JOINTS[digit], joints[:3], strict=True):
            joints16[joint] = position
        u, v, _ = _digit_frame(digit)
        rings = [
            _ring_vertices(c, u, v, ru, rv, cos_f, sin_f)
            for c, ru, rv in zip(tube.centres, tube.radius_u, tube.radius_v, strict=True)
        ]
        n_rings = len(rings)
        ring_count = n_rings * _FINGER_AROUND
        verts += [*rings, tube.start_apex[None], tube.end_apex[None]]
        weights += [
            np.repeat(tube.weights, _FINGER_AROUND, axis=0),
            tube.weights[:1],
            tube.end_weights[None],
        ]
        faces.append(
            _tube_faces(n_rings, _FINGER_AROUND, count, count + ring_count, count + ring_count + 1)
        )
        tips.append(count + ring_count + 1)
        count += ring_count + 2

    palm_verts, palm_faces = _palm_skin(anatomy, count)
    verts.append(palm_verts)
    faces.append(palm_faces)
    weights.append(_palm_weights(palm_verts, reference))
    skin = _Skin(
        verts=np.concatenate(verts),
        faces=np.concatenate(faces).astype(np.int64),
        weights=np.concatenate(weights),
        tip_ids=np.array(tips, dtype=np.int64),
    )
    return joints16, skin


def _palm_skin(anatomy: _Anatomy, offset: int) -> tuple[np.ndarray, np.ndarray]:
    """The palm slab: superellipse rings from behind the wrist to the knuckles, then a dome."""
    shape = _palm_shape(anatomy)
    cos_p, sin_p = _superellipse(_PALM_AROUND)
    # Frame with d = -x (towards the fingers), v = -y (palmar), u = v x d = -z.
    d, v = np.array([-1.0, 0.0, 0.0]), np.array([0.0, -1.0, 0.0])
    u = np.cross(v, d)
    shear = np.clip((shape["t"] - 0.5) / 0.5, 0.0, 1.0)
    rings = []
    for i in range(_PALM_STATIONS):
        centre = np.array([shape["x"][i], anatomy.palm_y, shape["z"][i]])
        r = _ring_vertices(
            centre, u, v, shape["halfwidth"][i], shape["halfthickness"][i], cos_p, sin_p
        )
        r[:, 0] += shear[i] * _KNUCKLE_SLOPE * (r[:, 2] - shape["z"][i])
        rings.append(r)
    dome_length = 1.2 * CM * (anatomy.palm_knuckle_halfthickness / (1.35 * CM))
    end = np.array([shape["x"][-1], anatomy.palm_y, shape["z"][-1]])
    for angle in np.radians(_PALM_DOME_DEG):
        centre = end + np.sin(angle) * dome_length * d
        r = _ring_vertices(
            centre,
            u,
            v,
            np.cos(angle) * shape["halfwidth"][-1],
            np.cos(angle) * shape["halfthickness"][-1],
            cos_p,
            sin_p,
        )
        r[:, 0] += _KNUCKLE_SLOPE * (r[:, 2] - shape["z"][-1])
        rings.append(r)
    start_apex = np.array([shape["x"][0], anatomy.palm_y, shape["z"][0]])
    end_apex = end + dome_length * d
    n_rings = len(rings)
    ring_count = n_rings * _PALM_AROUND
    verts = np.concatenate([*rings, start_apex[None], end_apex[None]])
    faces = _tube_faces(n_rings, _PALM_AROUND, offset, offset + ring_count, offset + ring_count + 1)
    return verts, faces


@functools.cache
def _right_template() -> HandParams:
    reference = _base_anatomy()
    joints0, skin0 = _build_skin(reference, reference)
    joint_dirs = np.zeros((16, 3, NUM_BETAS))
    vert_dirs = np.zeros((skin0.verts.shape[0], 3, NUM_BETAS))
    # The skin is affine in the anatomy and the anatomy linear in the betas, so the difference
    # at one unit of each coefficient *is* that coefficient's exact direction.
    for k in range(NUM_BETAS):
        unit = np.zeros(NUM_BETAS)
        unit[k] = 1.0
        joints_k, skin_k = _build_skin(_anatomy_for(unit), reference)
        joint_dirs[:, :, k] = joints_k - joints0
        vert_dirs[:, :, k] = skin_k.verts - skin0.verts
    return HandParams(
        side="right",
        v_template=skin0.verts,
        shapedirs=vert_dirs,
        posedirs=None,
        joints=joints0,
        joint_shapedirs=joint_dirs,
        weights=skin0.weights,
        faces=skin0.faces,
        tip_vertex_ids=skin0.tip_ids,
        hands_mean=np.zeros(45),
    )


def _read_only(params: HandParams) -> HandParams:
    for f in dataclasses.fields(params):
        value = getattr(params, f.name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False
    return params


@functools.cache
def builtin_hand_params(side: Side) -> HandParams:
    """The built-in template for one hand (cached; its arrays are read-only).

    Parameters
    ----------
    side
        ``"left"`` or ``"right"``; the left hand is the right one mirrored ``x -> -x``.
    """
    if side not in SIDES:
        raise ValueError(f"side must be 'left' or 'right', got {side!r}")
    right = _right_template()
    return _read_only(right if side == "right" else dataclasses.replace(right.mirrored()))


def builtin_skin_for(betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Joints ``(16, 3)`` and skin vertices ``(V, 3)`` of the right template built directly at
    ``betas`` (not through ``shapedirs``); tests use it to check the shape space is linear."""
    reference = _base_anatomy()
    joints, skin = _build_skin(_anatomy_for(np.asarray(betas, dtype=float)), reference)
    return joints, skin.verts
