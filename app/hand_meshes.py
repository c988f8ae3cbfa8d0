"""The fitted hands as skinned meshes for the 3D view, posed a few frames at a time.

A fit (``results/fit.npz`` or ``results/ik.npz``) holds each frame's pose, wrist orientation and
translation and each hand's shape. The meshes of a ten-minute piece would take most of a
gigabyte, so :class:`FittedHandMeshes` poses them when a frame is shown: a chunk of frames around
it at once (one batched pass costs about what two single frames do), the last chunks kept.
"""

from __future__ import annotations

import functools
import os
from collections import OrderedDict

import numpy as np
import torch
from numpy.typing import NDArray

from pipeline.core.hand_model import HandModel
from pipeline.core.skeleton import FINGERTIPS, SIDES
from pipeline.core.torch_threads import one_torch_thread
from pipeline.data.fit_results import read_mesh_parameters

#: Frames posed together, and how many such chunks are kept (about 7 MB).
CHUNK_FRAMES = 32
CACHED_CHUNKS = 8


class FittedHandMeshes:
    """``shape`` (F, 2, V, 3); ``meshes[f]`` the (2, V, 3) float32 vertices of frame ``f`` in
    metres (NaN for a hand not fitted there), with the built-in hand model the fit used.

    Parameters
    ----------
    global_orient, pose, transl
        (F, 2, 3), (F, 2, 45), (F, 2, 3): the fit's parameters per frame and hand.
    betas
        (2, 10) each hand's shape.
    fitted
        (F, 2) bool: where a hand was fitted.
    """

    def __init__(self, global_orient, pose, transl, betas, fitted) -> None:
        self._models = _built_in_models()
        self._orient = np.asarray(global_orient, dtype=np.float32)
        self._pose = np.asarray(pose, dtype=np.float32)
        self._transl = np.asarray(transl, dtype=np.float32)
        self._betas = np.asarray(betas, dtype=np.float32)
        frames = len(self._pose)
        finite = _finite(self._orient, self._pose, self._transl)
        self._fitted = np.asarray(fitted, dtype=bool) & finite
        self.faces = tuple(model.faces for model in self._models)
        self.shape = (frames, 2, self._models[0].num_verts, 3)
        self._chunks: OrderedDict[int, NDArray[np.float32]] = OrderedDict()

    @classmethod
    def from_result(cls, path: str | os.PathLike[str]) -> FittedHandMeshes:
        """From a fit or IK result file; ``KeyError``/``ValueError``/``OSError`` if unusable."""
        return cls.from_arrays(read_mesh_parameters(path))

    @classmethod
    def from_arrays(cls, arrays: dict[str, NDArray]) -> FittedHandMeshes:
        """From the arrays :func:`~pipeline.data.fit_results.read_mesh_parameters` gives;
        ``ValueError`` if their shapes are off."""
        frames = len(arrays["pose"])
        expected = {"global_orient": (frames, 2, 3), "pose": (frames, 2, 45),
                    "transl": (frames, 2, 3), "betas": (2, 10), "fitted": (frames, 2)}  # fmt: skip
        for key, shape in expected.items():
            if arrays[key].shape != shape:
                raise ValueError(f"'{key}' has shape {arrays[key].shape}, expected {shape}")
        return cls(**arrays)

    def tip_error_m(self, joints: NDArray, frames: int = 16) -> float:
        """The largest distance (m) between the model's fingertips and those of ``joints``
        (F, 2, 21, 3), over up to ``frames`` fitted frames of each hand spread over the motion:
        near 0 when the fit was made with this hand model, a centimetre or so when with another.

        The model's fingertips are mesh vertices, so its joints alone (one batch per hand, no
        skinning) tell whether the mesh wears ``joints``.
        """
        worst = 0.0
        with torch.no_grad(), one_torch_thread():
            for hand, model in enumerate(self._models):
                fitted = np.flatnonzero(self._fitted[:, hand])
                if not len(fitted):
                    continue
                rows = fitted[np.linspace(0, len(fitted) - 1, min(frames, len(fitted))).astype(int)]
                out = model(
                    self._orient[rows, hand],
                    self._pose[rows, hand],
                    self._betas[hand],
                    self._transl[rows, hand],
                )
                tips = out.joints21.numpy()[:, list(FINGERTIPS)]
                error = np.linalg.norm(tips - joints[rows, hand][:, list(FINGERTIPS)], axis=-1)
                worst = max(worst, float(np.nanmax(error)))
        return worst

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, frame: int) -> NDArray[np.float32]:
        if not 0 <= frame < len(self):
            raise IndexError(f"frame {frame} outside 0..{len(self) - 1}")
        chunk, offset = divmod(int(frame), CHUNK_FRAMES)
        if chunk in self._chunks:
            self._chunks.move_to_end(chunk)
        else:
            self._chunks[chunk] = self._pose_chunk(chunk)
            while len(self._chunks) > CACHED_CHUNKS:
                self._chunks.popitem(last=False)
        return self._chunks[chunk][offset]

    def _pose_chunk(self, chunk: int) -> NDArray[np.float32]:
        """(n, 2, V, 3) the vertices of the chunk's frames."""
        frames = slice(chunk * CHUNK_FRAMES, min((chunk + 1) * CHUNK_FRAMES, len(self)))
        count = frames.stop - frames.start
        verts = np.full((count, *self.shape[1:]), np.nan, dtype=np.float32)
        with torch.no_grad(), one_torch_thread():
            for hand, model in enumerate(self._models):
                fitted = np.flatnonzero(self._fitted[frames, hand])
                if not len(fitted):
                    continue
                rows = frames.start + fitted
                out = model(
                    self._orient[rows, hand],
                    self._pose[rows, hand],
                    self._betas[hand],
                    self._transl[rows, hand],
                    return_verts=True,
                )
                verts[fitted, hand] = out.verts.numpy()
        return verts


@functools.cache
def built_in_model(side: str) -> HandModel:
    """The built-in hand model of ``side``, made once per process (about 50 ms): posing only
    reads it. A caller that must not block for long makes each side apart first."""
    with one_torch_thread():
        return HandModel(side)


def _built_in_models() -> tuple[HandModel, HandModel]:
    return tuple(built_in_model(side) for side in SIDES)


def _finite(*arrays: NDArray) -> NDArray[np.bool_]:
    """(F, 2) where every parameter of ``arrays`` (F, 2, ...) is finite."""
    return np.logical_and.reduce([np.isfinite(a).all(axis=-1) for a in arrays])
