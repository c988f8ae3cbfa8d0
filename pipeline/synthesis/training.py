"""``main.py train-prior``: training the diffusion prior (:mod:`.diffusion`) on motion stores.

The output folder holds ``checkpoint.pt`` (the last state, rewritten atomically every
``save_every`` steps and at the end, so a killed run resumes from it) and ``losses.csv`` (one
row per logged step: ``step, train_loss, val_loss, seconds``; the rows after the checkpoint's
step are dropped on resume, so the file always matches the checkpoint).

Data
----
The pieces of every store (:mod:`.store`) one after the other. A **validation split by piece**:
``val_share`` of the pieces (at least one when there are two or more), drawn with the seed, never
train. Training windows are 120 frames wholly inside one piece, drawn uniformly.

Loss
----
Eq. 2 on standardised features: mean squared error of the predicted clean window, plus the same
on its frame-to-frame differences (EDGE's velocity term, weight ``velocity_weight``), which keeps
samples from jittering.

Determinism
-----------
Every step draws its windows, levels, noise, condition drop-out and dropout masks from
generators seeded by ``(seed, step)``, so a run resumed from a checkpoint takes the same steps as
one never stopped, and two runs with one seed give the same checkpoint (on one machine, one
thread count).
"""

from __future__ import annotations

import csv
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.core.errors import InputError
from pipeline.core.progress import Progress, no_progress
from pipeline.synthesis.checkpoint import load_checkpoint, save_checkpoint
from pipeline.synthesis.diffusion import (
    WINDOW,
    Denoiser,
    PriorConfig,
    Schedule,
    joints_to_features,
)
from pipeline.synthesis.store import MotionStore

__all__ = ["CHECKPOINT_FILE", "LOSSES_FILE", "TrainOptions", "TrainReport", "train_prior"]

CHECKPOINT_FILE = "checkpoint.pt"
LOSSES_FILE = "losses.csv"
_LOSS_COLUMNS = ("step", "train_loss", "val_loss", "seconds")


@dataclass(frozen=True)
class TrainOptions:
    """How to train (recorded in the checkpoint; a resumed run keeps the checkpoint's)."""

    steps: int = 2000
    batch: int = 32
    learning_rate: float = 1e-3
    """Above the paper's 4e-4 (its Table S1, for batches of 512 over 100 epochs): CPU runs
    take few steps."""
    seed: int = 0
    val_share: float = 0.15
    velocity_weight: float = 1.0
    log_every: int = 25
    save_every: int = 50
    val_windows: int = 64


@dataclass(frozen=True)
class TrainReport:
    folder: Path
    step: int
    resumed_from: int
    train_loss: float
    val_loss: float | None
    seconds: float
    parameters: int


@dataclass(frozen=True)
class _Data:
    features: torch.Tensor  # (T, 126) unstandardised
    rolls: torch.Tensor  # (T, 88) eq.-3 roll
    train_starts: torch.Tensor  # (N,) window starts
    val_starts: torch.Tensor
    train_pieces: list[str]
    val_pieces: list[str]
    shape: torch.Tensor  # (2, 10) mean hand shapes
    minutes: float


def _collect(stores: list[MotionStore], seed: int, val_share: float) -> _Data:
    """Every store's pieces, split by piece into training and validation windows."""
    features, rolls, pieces, shapes = [], [], [], []
    offset = 0
    for store in stores:
        features.append(joints_to_features(np.asarray(store.joints)))
        rolls.append(torch.tensor(np.array(store.weighted, dtype=np.float32)))
        shapes.append(np.asarray(store.shape, dtype=np.float32))
        for k, piece in enumerate(store.pieces):
            label = f"{store.folder.name}:{piece.piece_id}"
            pieces.append((label, offset + int(store.piece_start[k]), piece.frames))
        offset += store.frames
    usable = [p for p in pieces if p[2] >= WINDOW]
    if not usable:
        raise InputError(None, f"no piece of the training data has {WINDOW} frames of motion")
    order = np.random.default_rng(seed).permutation(len(usable))
    n_val = 0 if len(usable) < 2 else max(1, round(val_share * len(usable)))
    val = {int(i) for i in order[:n_val]}

    def starts(chosen) -> torch.Tensor:
        ranges = [torch.arange(s, s + f - WINDOW + 1) for _, s, f in chosen]
        return torch.cat(ranges) if ranges else torch.zeros(0, dtype=torch.int64)

    train = [p for i, p in enumerate(usable) if i not in val]
    held = [p for i, p in enumerate(usable) if i in val]
    return _Data(
        features=torch.cat(features),
        rolls=torch.cat(rolls),
        train_starts=starts(train),
        val_starts=starts(held),
        train_pieces=[p[0] for p in train],
        val_pieces=[p[0] for p in held],
        shape=torch.from_numpy(np.concatenate(shapes).mean(axis=0)),
        minutes=sum(p[2] for p in usable) / 59.94 / 60,
    )


def _windows(data: _Data, starts: torch.Tensor, model: Denoiser):
    index = starts[:, None] + torch.arange(WINDOW)
    return model.standardise(data.features[index]), data.rolls[index]


def _loss(
    model: Denoiser,
    schedule: Schedule,
    x0: torch.Tensor,
    roll: torch.Tensor,
    generator: torch.Generator,
    options: TrainOptions,
    drop: float,
) -> torch.Tensor:
    """Eq. 2 plus the velocity term for (B, 120, 126) clean windows and (B, 120, 88) rolls."""
    b = len(x0)
    level = torch.randint(0, schedule.levels, (b,), generator=generator)
    noise = torch.randn(x0.shape, generator=generator)
    keep = torch.rand(b, generator=generator) >= drop
    predicted = model(schedule.noised(x0, level, noise), level, roll, keep)
    error = torch.mean((predicted - x0) ** 2)
    velocity = torch.mean((predicted.diff(dim=1) - x0.diff(dim=1)) ** 2)
    return error + options.velocity_weight * velocity


def _step_generator(seed: int, step: int, stream: int) -> torch.Generator:
    return torch.Generator().manual_seed((seed * 1_000_003 + step) * 4 + stream)


def _validation_loss(model, schedule, data: _Data, options: TrainOptions) -> float | None:
    if len(data.val_starts) == 0:
        return None
    generator = _step_generator(options.seed, -1, 0)  # the same windows and noise every time
    pick = torch.randint(0, len(data.val_starts), (options.val_windows,), generator=generator)
    x0, roll = _windows(data, data.val_starts[pick], model)
    model.eval()
    with torch.no_grad():
        loss = _loss(model, schedule, x0, roll, generator, options, drop=0.0)
    model.train()
    return float(loss)


def train_prior(
    stores: list[MotionStore],
    out: str | os.PathLike[str],
    *,
    options: TrainOptions | None = None,
    config: PriorConfig | None = None,
    minutes: float | None = None,
    progress: Progress | None = None,
    note=None,
) -> TrainReport:
    """Train (or resume training) the diffusion prior into the folder ``out``.

    Parameters
    ----------
    stores
        The training data.
    out
        The folder: new, or one holding a ``checkpoint.pt`` to resume from.
    options, config
        For a new run; a resumed run keeps its checkpoint's (``steps`` may be raised).
    minutes
        Stop (saving) after this wall-clock time even before ``options.steps``.
    progress
        Reports with the loss and the time left.
    note
        ``note(line)`` hears about resuming.
    """
    progress = progress or no_progress()
    note = note or (lambda line: None)
    options = options or TrainOptions()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder")
    out.mkdir(parents=True, exist_ok=True)
    path = out / CHECKPOINT_FILE
    torch.manual_seed(options.seed)
    data = _collect(stores, options.seed, options.val_share)
    schedule = Schedule((config or PriorConfig()).levels)
    if path.exists():
        saved = load_checkpoint(path)
        model, step = saved.model, saved.step
        if saved.training.get("fingerprints") != [s.fingerprint for s in stores]:
            raise InputError(path, "was trained on other data: give the same DATA to resume")
        recorded = saved.training.get("options", {})
        options = TrainOptions(**{**recorded, "steps": options.steps})
        optimizer = torch.optim.AdamW(model.parameters(), lr=options.learning_rate)
        if saved.optimizer is not None:
            optimizer.load_state_dict(saved.optimizer)
        note(f"resuming {path} from step {step}")
        schedule = Schedule(model.config.levels)
    else:
        model, step = _new_model(config, data), 0
        optimizer = torch.optim.AdamW(model.parameters(), lr=options.learning_rate)
    resumed_from = step
    _trim_losses(out / LOSSES_FILE, step)
    training = {
        "options": options.__dict__,
        "data": [str(s.folder) for s in stores],
        "fingerprints": [s.fingerprint for s in stores],
        "minutes_of_motion": round(data.minutes, 2),
        "train_pieces": data.train_pieces,
        "val_pieces": data.val_pieces,
    }
    model.train()
    began = time.perf_counter()
    elapsed_before = float(_last_seconds(out / LOSSES_FILE))
    train_loss, val_loss = math.nan, None
    running: list[float] = []
    while step < options.steps:
        generator = _step_generator(options.seed, step, 1)
        torch.manual_seed(options.seed * 1_000_003 + step)  # dropout masks
        pick = torch.randint(0, len(data.train_starts), (options.batch,), generator=generator)
        x0, roll = _windows(data, data.train_starts[pick], model)
        loss = _loss(model, schedule, x0, roll, generator, options, model.config.condition_drop)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        optimizer.step()
        step += 1
        running.append(loss.item())
        seconds = elapsed_before + time.perf_counter() - began
        out_of_time = minutes is not None and time.perf_counter() - began > minutes * 60
        last = step >= options.steps or out_of_time
        if step % options.log_every == 0 or last:
            train_loss = float(np.mean(running))
            running = []
            val_loss = _validation_loss(model, schedule, data, options)
            _append_loss(out / LOSSES_FILE, step, train_loss, val_loss, seconds)
        if step % options.save_every == 0 or last:
            training["seconds"] = round(seconds, 1)
            save_checkpoint(
                path, model, step=step, seed=options.seed, training=training, optimizer=optimizer
            )
        rate = (time.perf_counter() - began) / max(step - resumed_from, 1)
        left = rate * (options.steps - step)
        if minutes is not None:
            left = min(left, max(minutes * 60 - (time.perf_counter() - began), 0.0))
        progress(
            step / options.steps,
            f"step {step}/{options.steps}, loss {running[-1] if running else train_loss:.4f}, "
            f"ETA {_clock(left)}",
        )
        if out_of_time:
            break
    return TrainReport(
        folder=out,
        step=step,
        resumed_from=resumed_from,
        train_loss=train_loss,
        val_loss=val_loss,
        seconds=elapsed_before + time.perf_counter() - began,
        parameters=sum(p.numel() for p in model.parameters()),
    )


def _new_model(config: PriorConfig | None, data: _Data) -> Denoiser:
    """A fresh denoiser with the training split's feature statistics and mean hand shape."""
    model = Denoiser(config)
    train = torch.cat([torch.arange(s, s + WINDOW) for s in data.train_starts[::WINDOW]])
    features = data.features[train]
    model.feature_mean.copy_(features.mean(dim=0))
    # A floor keeps a joint that hardly moves from being blown up by noise.
    model.feature_std.copy_(features.std(dim=0).clamp(min=1e-3))
    model.shape.copy_(data.shape)
    return model


def _clock(seconds: float) -> str:
    seconds = round(float(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _append_loss(path: Path, step: int, train: float, val: float | None, seconds: float) -> None:
    new = not path.exists()
    with path.open("a", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        if new:
            writer.writerow(_LOSS_COLUMNS)
        writer.writerow(
            [step, f"{train:.6f}", "" if val is None else f"{val:.6f}", f"{seconds:.1f}"]
        )


def _read_losses(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    with path.open(newline="", encoding="utf-8") as handle:
        return [row for row in csv.DictReader(handle) if row.get("step", "").isdigit()]


def _trim_losses(path: Path, step: int) -> None:
    """Drop the rows logged after the checkpoint's step (a kill between log and save)."""
    rows = [row for row in _read_losses(path) if int(row["step"]) <= step]
    if not path.exists():
        return
    with path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.DictWriter(handle, fieldnames=_LOSS_COLUMNS)
        writer.writeheader()
        writer.writerows({k: row[k] for k in _LOSS_COLUMNS} for row in rows)


def _last_seconds(path: Path) -> float:
    rows = _read_losses(path)
    return float(rows[-1]["seconds"]) if rows else 0.0
