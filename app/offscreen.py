"""Rendering synthetic camera views offscreen with VTK (EGL, no display needed).

Each calibrated camera becomes a VTK camera with the same pose, field of view and principal
point; the pinhole image is rendered with a margin and then distorted with the calibration's
OpenCV model (``cv2.remap``), so that the pixels agree with :meth:`Camera.project`.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from pipeline.core.piano import GRAND, PianoGeometry
from pipeline.data.calibration import Camera

MARGIN = 0.08
"""Extra width rendered on each side (share of the image) so distortion never samples outside."""

BACKGROUND_RGB = (0.20, 0.18, 0.17)


class CameraViewRenderer:
    """Renders the keyboard and two hand meshes as one calibrated camera sees them.

    Parameters
    ----------
    camera
        The calibrated camera (its size is the output size).
    hand_faces
        Triangles (T, 3) of the left and of the right hand mesh.
    hand_vertex_count
        Vertices per hand mesh.
    """

    def __init__(
        self,
        camera: Camera,
        hand_faces: list[NDArray[np.int64]],
        hand_vertex_count: int,
        geometry: PianoGeometry = GRAND,
    ) -> None:
        import cv2
        import pyvista as pv
        from vtkmodules.vtkCommonCore import vtkLogger, vtkUnsignedCharArray

        from widgets.piano_scene import CASE_RGB, SKIN_LOOK, KeyboardMesh, case_mesh, hand_mesh

        # Without a display VTK first tries X, warns, then renders through EGL: hide the warning.
        vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
        self.camera = camera
        width, height = camera.size
        self._pad = round(MARGIN * width), round(MARGIN * height)
        self._render_size = width + 2 * self._pad[0], height + 2 * self._pad[1]
        self.plotter = pv.Plotter(off_screen=True, window_size=self._render_size, lighting="none")
        # Multisampling costs Mesa's software rasterizer several times the render; a slight blur
        # after distortion (a real lens is not perfectly sharp either) hides the jagged edges.
        self.plotter.ren_win.SetMultiSamples(0)
        self.plotter.set_background(BACKGROUND_RGB)
        self.keyboard = KeyboardMesh(geometry)
        self.plotter.add_mesh(
            self.keyboard.mesh,
            scalars=self.keyboard.key_colors(),
            rgb=True,
            ambient=0.25,
            diffuse=0.75,
            specular=0.2,
            specular_power=30,
            preference="cell",
        )
        self.plotter.add_mesh(
            case_mesh(geometry),
            color=CASE_RGB,
            ambient=0.3,
            specular=0.4,
            specular_power=40,
        )
        zeros = np.zeros((hand_vertex_count, 3))
        self.hands = [hand_mesh(zeros, faces) for faces in hand_faces]
        for mesh in self.hands:
            self.plotter.add_mesh(mesh, **SKIN_LOOK)
        self._add_lights(pv)
        self._set_camera()
        self._pixels = vtkUnsignedCharArray()
        self._map_x, self._map_y = self._distortion_maps(cv2)
        self._cv2 = cv2

    def _add_lights(self, pv) -> None:
        # A key light from above the player, a fill from the side and a rim from behind, so that
        # neighbouring fingers separate by shading.
        for position, intensity in (
            ((0.0, -0.8, 1.6), 0.85),
            ((-1.2, 0.2, 0.8), 0.35),
            ((0.8, 1.2, 1.0), 0.35),
        ):
            light = pv.Light(position=position, focal_point=(0.0, 0.05, 0.0), intensity=intensity)
            light.positional = False
            self.plotter.add_light(light)

    def _set_camera(self) -> None:
        camera = self.camera
        rotation = camera.rotation_matrix
        centre = camera.center
        vtk_camera = self.plotter.camera
        vtk_camera.position = centre
        vtk_camera.focal_point = centre + rotation[2]
        vtk_camera.up = -rotation[1]
        width, height = self._render_size
        fx, fy = camera.matrix[0, 0], camera.matrix[1, 1]
        cx = camera.matrix[0, 2] + self._pad[0]
        cy = camera.matrix[1, 2] + self._pad[1]
        vtk_camera.view_angle = float(np.degrees(2 * np.arctan(height / (2 * fy))))
        # VTK's window centre is the principal point in normalized device coordinates (y up).
        vtk_camera.SetWindowCenter(-(2 * cx / width - 1), 2 * cy / height - 1)
        vtk_camera.clipping_range = (0.05, 6.0)
        del fx

    def _distortion_maps(self, cv2) -> tuple[NDArray[np.float32], NDArray[np.float32]]:
        """For each output (distorted) pixel, where to sample the rendered pinhole image."""
        width, height = self.camera.size
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        pixels = np.stack([u, v], axis=-1)
        undistorted = self.camera.undistort_pixels(pixels)
        map_x = (undistorted[..., 0] + self._pad[0]).astype(np.float32)
        map_y = (undistorted[..., 1] + self._pad[1]).astype(np.float32)
        return np.nan_to_num(map_x, nan=-1), np.nan_to_num(map_y, nan=-1)

    def render(
        self, hand_verts: NDArray[np.float64], key_dip_m: NDArray[np.float64]
    ) -> NDArray[np.uint8]:
        """(H, W, 3) uint8 RGB view with hands at ``hand_verts`` (2, V, 3), keys dipped (88,)."""
        for mesh, verts in zip(self.hands, hand_verts, strict=True):
            mesh.points = np.asarray(verts, dtype=np.float64)
        self.keyboard.set_depression(key_dip_m)
        window = self.plotter.ren_win
        window.Render()
        width, height = self._render_size
        window.GetPixelData(0, 0, width - 1, height - 1, 0, self._pixels, 0)
        from vtkmodules.util.numpy_support import vtk_to_numpy

        image = vtk_to_numpy(self._pixels).reshape(height, width, 3)[::-1]
        return self._cv2.remap(
            np.ascontiguousarray(image),
            self._map_x,
            self._map_y,
            self._cv2.INTER_LINEAR,
            borderMode=self._cv2.BORDER_REPLICATE,
        )

    def close(self) -> None:
        self.plotter.close()
