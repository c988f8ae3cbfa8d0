"""Diffusion prior checkpoints: written atomically, read with ``torch.load(weights_only=True)``.

A checkpoint is one torch file holding plain data and tensors only:

- ``format`` (``"furelise-diffusion-prior"``), ``version`` (1);
- ``config``: :class:`~.diffusion.PriorConfig` as a dict;
- ``model``: the denoiser's ``state_dict`` (with the feature statistics and hand shapes);
- ``step``: optimisation steps done; ``seed``; ``training``: how it was trained (data, pieces
  of each split, batch, learning rate, seconds) as plain data;
- ``optimizer``: the optimiser's ``state_dict`` (to resume; :func:`save_checkpoint` with
  ``optimizer=None`` leaves it out, as the shipped one does).

:func:`load_checkpoint` refuses in one line (:class:`InputError`) a file that is not a readable
torch file (missing, truncated), one of another format, version or model, and one whose weights
do not fit the model its config describes.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from pipeline.core.atomic import atomic_write_bytes
from pipeline.core.errors import InputError
from pipeline.synthesis.diffusion import Denoiser, PriorConfig

__all__ = [
    "DEFAULT_CHECKPOINT",
    "FORMAT",
    "VERSION",
    "Checkpoint",
    "load_checkpoint",
    "save_checkpoint",
]

FORMAT = "furelise-diffusion-prior"
VERSION = 1
DEFAULT_CHECKPOINT = Path(__file__).resolve().parents[2] / "resources" / "diffusion_prior.pt"
"""The checkpoint used without ``--checkpoint``."""


@dataclass(eq=False)
class Checkpoint:
    """A checkpoint read back: the model (CPU, eval mode) and what was saved beside it."""

    path: Path
    model: Denoiser
    step: int
    seed: int
    training: dict[str, Any]
    optimizer: dict[str, Any] | None


def save_checkpoint(
    path: str | os.PathLike[str],
    model: Denoiser,
    *,
    step: int,
    seed: int,
    training: dict[str, Any],
    optimizer: torch.optim.Optimizer | None = None,
) -> None:
    """Write a checkpoint in one step (a kill leaves the previous one whole)."""
    document = {
        "format": FORMAT,
        "version": VERSION,
        "config": model.config.as_dict(),
        "model": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "step": int(step),
        "seed": int(seed),
        "training": training,
    }
    if optimizer is not None:
        document["optimizer"] = optimizer.state_dict()
    buffer = io.BytesIO()
    torch.save(document, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: str | os.PathLike[str]) -> Checkpoint:
    """Read a checkpoint (weights only) into a CPU model in eval mode.

    Raises
    ------
    InputError
        Missing, unreadable or truncated; another format, version or model; weights that do not
        fit.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint file")
    try:
        document = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # torch raises many kinds for a damaged file
        reason = " ".join(str(error).split())[:80]
        raise InputError(
            path, f"not a readable checkpoint (truncated or not a torch file: {reason})"
        ) from None
    if not isinstance(document, dict) or document.get("format") != FORMAT:
        found = document.get("format") if isinstance(document, dict) else type(document).__name__
        raise InputError(path, f"a checkpoint of another model (format {found!r}, not {FORMAT!r})")
    if document.get("version") != VERSION:
        raise InputError(
            path, f"checkpoint version {document.get('version')!r}, this program reads {VERSION}"
        )
    try:
        config = PriorConfig.from_dict(dict(document["config"]))
        model = Denoiser(config)
        model.load_state_dict(document["model"], strict=True)
        step, seed = int(document["step"]), int(document["seed"])
    except (KeyError, TypeError, ValueError, RuntimeError) as error:
        reason = " ".join(str(error).split())
        if len(reason) > 120:
            reason = reason[:117] + "..."
        raise InputError(path, f"does not fit the diffusion prior ({reason})") from None
    model.eval()
    return Checkpoint(
        path=path,
        model=model,
        step=step,
        seed=seed,
        training=dict(document.get("training", {})),
        optimizer=document.get("optimizer"),
    )
