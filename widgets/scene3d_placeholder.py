"""What the window shows for the 3D view where OpenGL cannot run (no display at all).

It answers the calls the window makes of :class:`widgets.view3d.Scene3D` (the same names and
arguments) and draws nothing but a line saying why, so the window never asks which view it has.
Importing it loads neither VTK nor pyvista.
"""

from __future__ import annotations

from typing import Any

from PySide6.QtCore import Qt
from PySide6.QtWidgets import QLabel, QWidget

__all__ = ["Scene3DPlaceholder"]


class Scene3DPlaceholder(QLabel):
    """A label in place of the 3D view; its Scene3D methods do nothing."""

    def __init__(self, reason: str, parent: QWidget | None = None) -> None:
        super().__init__(reason, parent)
        self.setAlignment(Qt.AlignmentFlag.AlignCenter)
        self.setWordWrap(True)

    @property
    def has_hand_meshes(self) -> bool:
        return False

    @property
    def hand_style(self) -> str:
        return "skeleton"

    def set_motion(
        self,
        joints: Any,
        pressed: Any = None,
        fps: float = 59.94,
        depression: Any = None,
        *,
        render: bool = True,
    ) -> None:
        """Nothing to draw."""

    def set_hand_meshes(self, verts: Any, faces: Any = None, *, render: bool = True) -> None:
        """Nothing to draw."""

    def set_hand_style(self, style: str, *, render: bool = True) -> None:
        """Nothing to draw."""

    def render(self) -> None:
        """Nothing to draw."""

    def set_calibration(self, calibration: Any) -> None:
        """Nothing to draw."""

    def set_frame(self, frame: int) -> None:
        """Nothing to draw."""
