"""The fit and IK stages' result files (``results/fit.npz``, ``results/ik.npz``): checked reads.

Both hold the hand model's parameters per frame and hand and the joints they give (shapes in
:func:`check_fit_arrays`); IK adds which frames it corrected and the fingertip targets. The fit
stage writes them (:mod:`pipeline.reconstruction.fitting`), IK reads and writes them
(:mod:`pipeline.reconstruction.midi_ik`), the application and the evaluation read them.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from pipeline.core.errors import InputError
from pipeline.core.npz_io import read_npz
from pipeline.core.skeleton import FINGERTIPS

FIT_KEYS = ("joints", "global_orient", "pose", "transl", "betas")
"""The arrays every fit (and IK) result holds; ``dofs`` may come with them."""

TIPS_PER_HAND = len(FINGERTIPS)

MESH_PARAMETER_KEYS = ("global_orient", "pose", "transl", "betas", "fitted")
"""What posing a fit's meshes reads (:func:`read_mesh_parameters`)."""


def _fit_shapes(frames: int) -> dict[str, tuple[int, ...]]:
    return {
        "joints": (frames, 2, 21, 3),
        "global_orient": (frames, 2, 3),
        "pose": (frames, 2, 45),
        "transl": (frames, 2, 3),
        "betas": (2, 10),
        "dofs": (frames, 2, 27),
    }


def check_fit_arrays(
    fit: Mapping[str, ArrayLike], path: str | os.PathLike[str] | None = None
) -> dict[str, NDArray[np.float32]]:
    """The fit arrays as float32, their shapes checked.

    Parameters
    ----------
    fit
        ``joints``, ``global_orient``, ``pose``, ``transl``, ``betas`` and optionally ``dofs``
        (shapes in the module docstring); other keys are ignored.
    path
        The file they came from, named in the error.

    Returns
    -------
    dict
        The known arrays, float32 (``dofs`` only when given).

    Raises
    ------
    InputError
        A key is missing or an array has the wrong shape.
    """
    missing = [key for key in FIT_KEYS if key not in fit]
    if missing:
        raise InputError(path, f"fit result lacks {', '.join(missing)}")
    joints = np.asarray(fit["joints"])
    if joints.ndim != 4:
        raise InputError(path, f"'joints' must have shape (F, 2, 21, 3), got {joints.shape}")
    shapes = _fit_shapes(joints.shape[0])
    arrays = {}
    for key, shape in shapes.items():
        if key not in fit:
            continue
        array = np.asarray(fit[key])
        if array.shape != shape:
            raise InputError(path, f"{key!r} must have shape {shape}, got {array.shape}")
        if not np.issubdtype(array.dtype, np.number):
            raise InputError(path, f"{key!r} is not numeric ({array.dtype})")
        arrays[key] = array.astype(np.float32)
    if not np.all(np.isfinite(arrays["betas"])):
        raise InputError(path, "'betas' contains NaN or infinite values")
    return arrays


def _load_npz(path: str | os.PathLike[str], stage: str) -> dict[str, NDArray]:
    return read_npz(path, missing_hint=f"run the {stage} stage first")


def read_fit(path: str | os.PathLike[str]) -> dict[str, NDArray]:
    """Read ``results/fit.npz``: the arrays of :func:`check_fit_arrays`, and any others as stored.

    Arrays beyond the known ones (such as the fit stage's own flags) are passed through IK
    into ``ik.npz`` unchanged.

    Raises
    ------
    InputError
        The file is missing, not an ``.npz`` archive, or its arrays are wrong.
    """
    arrays = _load_npz(path, "fit")
    return {**arrays, **check_fit_arrays(arrays, path)}


def read_ik(path: str | os.PathLike[str]) -> dict[str, NDArray]:
    """Read ``results/ik.npz``: the fit arrays plus ``corrected`` (F,) bool, ``targets``.

    Raises
    ------
    InputError
        As :func:`read_fit`, or ``corrected`` / ``targets`` missing or of the wrong shape.
    """
    arrays = _load_npz(path, "ik")
    result: dict[str, NDArray] = {**arrays, **check_fit_arrays(arrays, path)}
    frames = result["joints"].shape[0]
    for key, shape in (("corrected", (frames,)), ("targets", (frames, 2, TIPS_PER_HAND, 3))):
        if key not in arrays:
            raise InputError(path, f"IK result lacks {key!r}")
        if arrays[key].shape != shape:
            raise InputError(path, f"{key!r} must have shape {shape}, got {arrays[key].shape}")
    result["corrected"] = arrays["corrected"].astype(bool)
    result["targets"] = arrays["targets"].astype(np.float32)
    return result


def read_mesh_parameters(path: str | os.PathLike[str]) -> dict[str, NDArray]:
    """The hand model's parameters of a fit or IK result file (:data:`MESH_PARAMETER_KEYS`),
    as stored; ``KeyError``/``ValueError``/``OSError`` if unusable."""
    with np.load(path, allow_pickle=False) as data:
        return {key: np.asarray(data[key]) for key in MESH_PARAMETER_KEYS}
