"""``main.py synthesize``: a score in, a synthesis result folder out (:mod:`.result`).

Methods: ``retrieval`` (:mod:`.retrieval`) and ``diffusion`` (:mod:`.prior`), each writing its
reference, which is also the result's motion; ``both`` writes both references, the result's
motion and ``method`` being retrieval's (the contract names one method per result; ``methods``
lists both).

Which motion store retrieval reads (:func:`resolve_store`):

- ``--data STORE``, a store folder (:mod:`.store`): opened and checked; when the folder it was
  built from is still where it was, a store older than that folder is refused as stale.
- ``--data DATASET``, a folder in the FürElise layout: its store is built once into the user's
  cache (``$XDG_CACHE_HOME/furelise-studio/stores/``, one per dataset path) and reused while the
  dataset's fingerprint is unchanged; built again, with a line saying so, when it changed.
- no ``--data``: the store shipped in ``resources/motion_store/`` when there is one.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.core.errors import InputError
from pipeline.core.progress import Progress, no_progress
from pipeline.data.dataset import METADATA_FILE
from pipeline.synthesis.checkpoint import Checkpoint
from pipeline.synthesis.handfit import bone_length_spread_mm
from pipeline.synthesis.prior import (
    DEFAULT_STEPS,
    DiffusionReference,
    diffusion_reference,
)
from pipeline.synthesis.result import Reference, check_target, frames_for, write_result
from pipeline.synthesis.retrieval import BLEND_FRAMES, Retrieval, retrieve
from pipeline.synthesis.score import Section, score_section
from pipeline.synthesis.search import WINDOW
from pipeline.synthesis.store import (
    MotionStore,
    build_store,
    dataset_fingerprint,
    is_store,
    open_store,
)

__all__ = [
    "DEFAULT_STORE",
    "METHODS",
    "SynthesisReport",
    "resolve_store",
    "synthesize",
]

METHODS = ("retrieval", "diffusion", "both")
DEFAULT_STORE = Path(__file__).resolve().parents[2] / "resources" / "motion_store"
"""The store used without ``--data``."""


@dataclass(frozen=True)
class SynthesisReport:
    """What :func:`synthesize` did: the folder, the section and each step's seconds."""

    folder: Path
    section: Section
    frames: int
    retrieval: Retrieval | None
    diffusion: DiffusionReference | None
    steps: tuple[tuple[str, float], ...]


def resolve_store(
    data: str | os.PathLike[str] | None,
    *,
    cache: str | os.PathLike[str] | None = None,
    progress: Progress | None = None,
    note=None,
) -> MotionStore:
    """The store for ``--data`` (see the module docstring); ``note(line)`` hears what happens.

    Raises
    ------
    InputError
        No store where one was named, a bad or stale store, or a bad dataset.
    """
    progress = progress or no_progress()
    note = note or (lambda line: None)
    if data is None:
        if not is_store(DEFAULT_STORE):
            raise InputError(
                None,
                "no motion store shipped in resources/motion_store: give --data with a store "
                "or a dataset folder (main.py motion-store DATA STORE builds one)",
            )
        return open_store(DEFAULT_STORE)
    data = Path(data)
    if is_store(data):
        store = open_store(data)
        source = Path(store.source)
        if (source / METADATA_FILE).is_file():
            now = dataset_fingerprint(source)
            if now != store.fingerprint:
                raise InputError(
                    data,
                    f"stale: built from {source} when its fingerprint was "
                    f"{store.fingerprint[:12]}, now {now[:12]} (build the store again)",
                )
        return store
    if not (data / METADATA_FILE).is_file():
        raise InputError(data, f"neither a motion store nor a dataset folder (no {METADATA_FILE})")
    cached = _cache_folder(data, cache)
    if is_store(cached):
        try:
            return open_store(cached, source=data)
        except InputError as error:
            note(f"building the store of {data} again ({error.problem.split(' (')[0]})")
    else:
        note(f"building the motion store of {data} once, into {cached}")
    return build_store(data, cached, progress=progress)


def _cache_folder(dataset: Path, cache: str | os.PathLike[str] | None) -> Path:
    if cache is None:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        cache = Path(base) / "furelise-studio" / "stores"
    key = hashlib.sha256(str(dataset.resolve()).encode()).hexdigest()[:16]
    return Path(cache) / f"{dataset.resolve().name}-{key}"


def synthesize(
    score: str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    store: MotionStore | None = None,
    checkpoint: Checkpoint | None = None,
    method: str = "retrieval",
    start_s: float = 0.0,
    seconds: float | None = None,
    seed: int = 0,
    diffusion_steps: int = DEFAULT_STEPS,
    progress: Progress | None = None,
) -> SynthesisReport:
    """Make motion for a section of ``score`` and write the result folder ``out``.

    ``store`` serves retrieval, ``checkpoint`` diffusion (both for ``"both"``). ``seed`` seeds
    the diffusion's noise; retrieval is deterministic and does not use it.

    Raises
    ------
    InputError
        A bad score or section (:func:`.score.score_section`), an unknown method, or an ``out``
        that is not a new, empty or result folder.
    """
    progress = progress or no_progress()
    if method not in METHODS:
        raise InputError(None, f"unknown method {method!r} (this program has {', '.join(METHODS)})")
    wanted = ("retrieval", "diffusion") if method == "both" else (method,)
    if "retrieval" in wanted and store is None:
        raise ValueError("retrieval needs a motion store")
    if "diffusion" in wanted and checkpoint is None:
        raise ValueError("diffusion needs a checkpoint")
    check_target(out)  # before the work, not after it
    began = time.perf_counter()
    section = score_section(score, start_s=start_s, seconds=seconds)
    frames = frames_for(section.seconds)
    read_s = time.perf_counter() - began
    references: dict[str, Reference] = {}
    steps: list[tuple[str, float]] = [("read score", read_s)]
    step_records = [{"name": "read score", "parameters": {"score": str(score)}, "seconds": read_s}]
    manifest: dict = {}
    share = 0.9 / len(wanted)
    found = generated = None
    if "retrieval" in wanted:
        found = retrieve(store, section.notes, frames, progress=progress.part(0.0, share))
        references["retrieval"] = Reference(
            joints=found.joints, mano=found.mano, extra=_source_extra(store, found)
        )
        seconds_taken = found.search_s + found.merge_s
        steps.append(("retrieval", seconds_taken))
        step_records.append(_retrieval_step(store, seconds_taken))
        manifest["retrieval"] = _retrieval_summary(store, found)
    if "diffusion" in wanted:
        generated = diffusion_reference(
            checkpoint,
            section.notes,
            frames,
            seed=seed,
            steps=diffusion_steps,
            progress=progress.part(0.9 - share, 0.9),
        )
        references["diffusion"] = Reference(
            joints=generated.fit.joints,
            mano=generated.fit.mano,
            extra={"method": "diffusion", "raw_joints": generated.raw_joints},
        )
        steps += [("diffusion", generated.sample_s), ("hand fit", generated.fit_s)]
        step_records += _diffusion_steps(checkpoint, generated, seed)
        manifest["diffusion"] = _diffusion_summary(checkpoint, generated)
    progress(0.9, "writing the result")
    motion = wanted[0]
    write_result(
        out,
        method=motion,
        notes=section.notes,
        sustain=section.sustain,
        references=references,
        motion=motion,
        manifest={
            "start_s": section.start_s,
            "seconds": section.seconds,
            "seed": seed,
            "source_score": str(score),
            "methods": list(wanted),
            "steps": step_records,
            **manifest,
        },
    )
    progress(1.0, "written")
    return SynthesisReport(Path(out), section, frames, found, generated, tuple(steps))


def _retrieval_step(store: MotionStore, seconds: float) -> dict:
    return {
        "name": "retrieval",
        "parameters": {
            "window": WINDOW,
            "stride": 1,
            "blend_frames": BLEND_FRAMES,
            "store": str(store.folder),
            "store_fingerprint": store.fingerprint,
        },
        "seconds": seconds,
    }


def _diffusion_steps(checkpoint: Checkpoint, generated: DiffusionReference, seed: int) -> list:
    return [
        {
            "name": "diffusion",
            "parameters": {
                "checkpoint": str(checkpoint.path),
                "checkpoint_step": checkpoint.step,
                "ddim_steps": generated.steps,
                "guidance": generated.guidance,
                "windows": generated.windows,
                "seed": seed,
                "device": generated.device,
            },
            "seconds": generated.sample_s,
        },
        {
            "name": "hand fit",
            "parameters": {"shape": "the checkpoint's, fixed", "model": "built-in hand model"},
            "seconds": generated.fit_s,
        },
    ]


def _diffusion_summary(checkpoint: Checkpoint, generated: DiffusionReference) -> dict:
    return {
        "checkpoint": {
            "path": str(checkpoint.path),
            "step": checkpoint.step,
            "config": checkpoint.model.config.as_dict(),
            "trained_on": checkpoint.training.get("data"),
            "minutes_of_motion": checkpoint.training.get("minutes_of_motion"),
        },
        "windows": generated.windows,
        "ddim_steps": generated.steps,
        "guidance": generated.guidance,
        "sample_seconds": round(generated.sample_s, 3),
        "fit_seconds": round(generated.fit_s, 3),
        "fit_residual_mm": round(generated.fit.residual_mm, 2),
        "bone_length_spread_mm": {
            "sampled": round(bone_length_spread_mm(generated.raw_joints), 3),
            "fitted": round(bone_length_spread_mm(generated.fit.joints), 3),
        },
    }


def _source_extra(store: MotionStore, found: Retrieval) -> dict:
    """Per frame, where it came from (``motion.pkl``'s ``furelise_studio`` entries)."""
    return {
        "method": "retrieval",
        "source_pieces": [piece.piece_id for piece in store.pieces],
        "source_piece": found.source_piece.astype(np.int32),
        "source_frame": found.source_frame.astype(np.int32),
        "source_weight": found.source_weight,
        "store_fingerprint": store.fingerprint,
    }


def _retrieval_summary(store: MotionStore, found: Retrieval) -> dict:
    result = found.result
    return {
        "store": {
            "folder": str(store.folder),
            "fingerprint": store.fingerprint,
            "hours": round(store.hours, 4),
            "pieces": len(store.pieces),
        },
        "windows": len(result.match),
        "mean_distance": round(float(result.distance.mean()), 3),
        "windows_scanned": int(result.scanned.sum()),
        "search_seconds": round(found.search_s, 4),
        "clips": [clip.as_json(store, result) for clip in found.clips],
    }
