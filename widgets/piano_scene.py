"""Meshes of the piano scene for pyvista views: the 88 keys (which move), the case, the hands.

Shared by the application's 3D view and the offscreen renderer of synthetic camera views, so that
both draw the same keyboard. No Qt here: these are plain pyvista meshes.
"""

from __future__ import annotations

import numpy as np
import pyvista as pv
from numpy.typing import NDArray

from pipeline.core.piano import GRAND, PianoGeometry

WHITE_KEY_RGB = (0.93, 0.91, 0.86)
BLACK_KEY_RGB = (0.05, 0.05, 0.06)
CASE_RGB = (0.09, 0.07, 0.06)
SKIN_RGB = (0.86, 0.66, 0.55)
PRESSED_RGB = (0.30, 0.78, 0.36)
#: How skin is shaded, for ``add_mesh`` (the 3D view and the synthetic cameras alike).
SKIN_LOOK = {
    "color": SKIN_RGB,
    "smooth_shading": True,
    "ambient": 0.22,
    "diffuse": 0.8,
    "specular": 0.15,
    "specular_power": 12,
}
# Keys pivot far behind their back ends; the front dips the most.
PIVOT_BEHIND_BACK_M = 0.25


class KeyboardMesh:
    """All 88 keys as one mesh whose keys can be pushed down.

    Attributes
    ----------
    mesh
        The pyvista mesh; its points move in :meth:`set_depression`.
    key_of_point
        (P,) key index of every point.
    """

    def __init__(self, geometry: PianoGeometry = GRAND) -> None:
        self.geometry = geometry
        boxes = []
        for key, (x0, x1, y0, y1, z0, z1) in enumerate(geometry.key_boxes):
            box = pv.Box((x0, x1, y0, y1, z0, z1))
            box.point_data["key"] = np.full(box.n_points, key, dtype=np.int32)
            box.cell_data["black"] = np.full(box.n_cells, geometry.is_black[key], dtype=np.uint8)
            boxes.append(box)
        self.mesh = pv.merge(boxes, merge_points=False)
        self.key_of_point = np.asarray(self.mesh.point_data["key"])
        self.rest_points = np.array(self.mesh.points)
        pivot_y = geometry.white_key_length + PIVOT_BEHIND_BACK_M
        front_y = 0.0
        # How much of the front edge's dip each point gets (1 at the front, less further back).
        self._lever = (pivot_y - self.rest_points[:, 1]) / (pivot_y - front_y)
        self.colors = np.where(
            np.asarray(self.mesh.cell_data["black"])[:, None] > 0, BLACK_KEY_RGB, WHITE_KEY_RGB
        )

    def set_depression(self, front_dip_m: NDArray[np.float64]) -> None:
        """Push each key down by ``front_dip_m`` (88,) metres at its front edge."""
        dip = np.clip(np.asarray(front_dip_m, dtype=np.float64), 0.0, self.geometry.key_travel)
        points = self.rest_points.copy()
        points[:, 2] -= dip[self.key_of_point] * self._lever
        self.mesh.points = points

    def key_colors(self, highlight: NDArray[np.bool_] | None = None) -> NDArray[np.uint8]:
        """(cells, 3) uint8 colours, ``highlight`` (88,) keys drawn green."""
        colors = self.colors.copy()
        if highlight is not None:
            key_of_cell = self.key_of_point[self.mesh.regular_faces[:, 0]]
            colors[np.asarray(highlight)[key_of_cell]] = PRESSED_RGB
        return (colors * 255).astype(np.uint8)


def case_mesh(geometry: PianoGeometry = GRAND) -> pv.PolyData:
    """The keybed under the keys, the key slip in front and the fallboard behind, merged."""
    x0, x1 = geometry.x_range
    margin = 0.02
    keybed = pv.Box(
        (x0 - margin, x1 + margin, -0.01, geometry.white_key_length + 0.02, -0.06, -0.024)
    )
    slip = pv.Box((x0 - margin, x1 + margin, -0.025, -0.012, -0.06, -0.004))
    fallboard = pv.Box(
        (
            x0 - margin,
            x1 + margin,
            geometry.white_key_length + 0.003,
            geometry.white_key_length + 0.03,
            -0.024,
            0.07,
        )
    )
    cheeks = [
        pv.Box((x - 0.025, x, -0.025, geometry.white_key_length + 0.03, -0.06, 0.05))
        for x in (x0 - margin, x1 + margin + 0.025)
    ]
    return pv.merge([keybed, slip, fallboard, *cheeks])


def hand_mesh(verts: NDArray[np.float64], faces: NDArray[np.int64]) -> pv.PolyData:
    """A pyvista mesh of one hand from vertices (V, 3) and triangles (T, 3)."""
    faces = np.asarray(faces, dtype=np.int64)
    cells = np.hstack([np.full((len(faces), 1), 3, dtype=np.int64), faces]).ravel()
    return pv.PolyData(np.asarray(verts, dtype=np.float64), cells)
