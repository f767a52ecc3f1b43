"""The motion encoder behind FID and MModality, trained by the project on real motion only.

Image FID embeds with an Inception network; motion papers embed with an encoder trained on
their own data (Guo et al. 2020). Ours maps a 1 s window of discriminator states (every
second frame) to a 64-wide embedding, learnt with two supervised heads on the committed
real databases: which database (style) the window comes from, and the window's mean
heading-frame velocity and yaw rate (control). The embedding is the layer before the
heads, so distances in it reflect both what the character does and in which style.

Weights and their provenance (databases, seed, validation figures) are stored together in
one safetensors file; loading refuses a file that does not match this code's layout.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from safetensors import SafetensorError, safe_open
from safetensors.torch import load_file, save_file
from torch import nn

from racon.database.clipdb import ClipDatabase
from racon.database.registry import repo_root
from racon.env.observations import DISC_STATE_DIM, discriminator_state
from racon.eval.motion_stats import WINDOW_FRAMES, motion_windows
from racon.rl.networks import Normalizer, mlp

SUBSAMPLE = 2  # every second frame of a window: 15 frames of 53 features
EMBED_DIM = 64
FORMAT = "racon-motion-encoder/1"
# The committed encoder, found from the checkout (like the databases), not the working folder.
DEFAULT_PATH = (repo_root() or Path()) / "models/motion_encoder/encoder.safetensors"


class EncoderError(ValueError):
    """A file that is not a motion encoder of this layout."""


class MotionEncoder(nn.Module):
    def __init__(self, classes: int, hidden: int = 256) -> None:
        super().__init__()
        width = (WINDOW_FRAMES // SUBSAMPLE) * DISC_STATE_DIM
        self.norm = Normalizer(width)
        self.body = nn.Sequential(mlp([width, hidden, EMBED_DIM]), nn.ReLU())
        self.classify = nn.Linear(EMBED_DIM, classes)
        self.control = nn.Linear(EMBED_DIM, 3)

    def forward(self, flat: torch.Tensor) -> torch.Tensor:
        return self.body(self.norm(flat))


def flatten(win: np.ndarray) -> torch.Tensor:
    """(M, WINDOW_FRAMES, 53) windows to the encoder's (M, 795) input."""
    sub = win[:, ::SUBSAMPLE]
    return torch.from_numpy(np.ascontiguousarray(sub.reshape(len(sub), -1), dtype=np.float32))


def control_targets(win: np.ndarray) -> np.ndarray:
    """(M, 3) mean heading-frame velocity (x, y) and mean yaw rate of each window."""
    return np.concatenate([win[:, :, 4:6].mean(axis=1), win[:, :, 9:10].mean(axis=1)], axis=1)


def database_states(db: ClipDatabase) -> np.ndarray:
    """(F, 53) discriminator states of every frame of a database."""
    return discriminator_state(
        db.qpos.astype(np.float64), db.qvel.astype(np.float64), db.body_pos.astype(np.float64)
    )


def real_windows(db: ClipDatabase, stride: int) -> np.ndarray:
    return motion_windows(database_states(db), db.motion_start, db.motion_length, stride)


@torch.no_grad()
def embed(encoder: MotionEncoder, win: np.ndarray, batch: int = 4096) -> np.ndarray:
    """(M, EMBED_DIM) embeddings of (M, WINDOW_FRAMES, 53) windows."""
    encoder.eval()
    if len(win) == 0:
        return np.zeros((0, EMBED_DIM))
    parts = [encoder(flatten(win[i : i + batch])).numpy() for i in range(0, len(win), batch)]
    return np.concatenate(parts).astype(np.float64)


@dataclass
class TrainedEncoder:
    encoder: MotionEncoder
    databases: list[str]
    info: dict  # seed, epochs, window counts, validation accuracy and control error


def train_encoder(
    dbs: dict[str, ClipDatabase], epochs: int = 30, seed: int = 0, progress=None
) -> TrainedEncoder:
    """Train on every database's motions. Whole motions are held out for validation (every
    tenth, or the last of a database with fewer than ten), so the figures in ``info`` are
    measured on takes the encoder never saw, for every database."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    names = list(dbs)
    split: dict[str, list] = {"train": [], "val": []}
    for label, name in enumerate(names):
        db = dbs[name]
        states = database_states(db)
        every = min(10, len(db.motion_start))
        for m, (start, length) in enumerate(zip(db.motion_start, db.motion_length, strict=True)):
            win = motion_windows(states, np.array([start]), np.array([length]), stride=2)
            split["val" if m % every == every - 1 else "train"].append(
                (win, np.full(len(win), label))
            )
    data = {}
    for part, items in split.items():
        win = np.concatenate([w for w, _ in items])
        labels = np.concatenate([lab for _, lab in items])
        data[part] = (
            flatten(win),
            torch.from_numpy(labels),
            torch.from_numpy(control_targets(win)).float(),
        )
    x, y, c = data["train"]
    encoder = MotionEncoder(len(names))
    encoder.norm.update(x)
    # Balance the styles: the locomotion set is ten times the others.
    counts = torch.bincount(y, minlength=len(names)).float()
    class_weight = counts.sum() / (len(names) * counts.clamp(min=1))
    opt = torch.optim.Adam(encoder.parameters(), lr=1e-3)
    for epoch in range(epochs):
        encoder.train()
        order = torch.from_numpy(rng.permutation(len(x)))
        for i in range(0, len(x), 256):
            b = order[i : i + 256]
            z = encoder(x[b])
            loss = nn.functional.cross_entropy(encoder.classify(z), y[b], weight=class_weight)
            loss = loss + nn.functional.mse_loss(encoder.control(z), c[b])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        if progress is not None:
            progress(epoch + 1, epochs)
    encoder.eval()
    with torch.no_grad():
        xv, yv, cv = data["val"]
        z = encoder(xv)
        pred = encoder.classify(z).argmax(dim=1)
        per_class = {
            n: float((pred[yv == k] == k).float().mean()) if (yv == k).any() else float("nan")
            for k, n in enumerate(names)
        }
        control_err = (encoder.control(z) - cv).abs().mean(dim=0).tolist()
    info = {
        "seed": seed,
        "epochs": epochs,
        "train_windows": len(x),
        "val_windows": len(xv),
        "val_accuracy_by_database": per_class,
        "val_control_mae": {
            "vx_mps": control_err[0],
            "vy_mps": control_err[1],
            "yaw_rate": control_err[2],
        },
    }
    return TrainedEncoder(encoder, names, info)


def save_encoder(trained: TrainedEncoder, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tensors = {k: v.detach().contiguous() for k, v in trained.encoder.state_dict().items()}
    meta = {
        "format": FORMAT,
        "databases": json.dumps(trained.databases),
        "info": json.dumps(trained.info),
    }
    tmp = path.with_suffix(".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(path)


def load_encoder(path: Path = DEFAULT_PATH) -> TrainedEncoder:
    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        tensors = load_file(str(path))
    except (OSError, SafetensorError) as exc:
        raise EncoderError(f"{path}: not a readable safetensors file ({exc})") from exc
    if meta.get("format") != FORMAT:
        raise EncoderError(f"{path}: not a motion encoder ({meta.get('format')!r})")
    names = json.loads(meta["databases"])
    encoder = MotionEncoder(len(names))
    try:
        encoder.load_state_dict(tensors)
    except RuntimeError as exc:
        raise EncoderError(f"{path}: the weights do not match this encoder ({exc})") from exc
    encoder.eval()
    return TrainedEncoder(encoder, names, json.loads(meta["info"]))
