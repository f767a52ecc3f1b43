"""What crosses the wire between trainer and workers: rollouts as npz, policies as safetensors.

A rollout is the dict ``racon.rl.rollout.collect_rollout`` returns: (T, N, ...) arrays under
``STEP_KEYS``, the lengths of the episodes that ended, and the termination counts. On the wire
it is an uncompressed npz (numpy's zip of ``.npy`` files): the arrays are floats that compress
poorly, and compression would cost CPU on both sides. The trainer decodes what any worker
sends, so ``decode_rollout`` trusts nothing: ``allow_pickle=False``, a size limit checked
before anything is unpacked, exactly the expected arrays, their dtypes and shapes (horizon,
the worker's environment count, the networks' widths) and finite values. A failure is a
``BadRollout`` naming the array and the problem.

A policy is the controller and retrieval policies' state dicts (normaliser buffers included)
as safetensors bytes with the metadata of a checkpoint (``config``, ``feature_layout``,
``iteration``, ``samples``, ``policy_version``), so the same bytes can be written to a file
and loaded by anything that loads ``Trainer.save`` checkpoints (``racon.serving.policy``).
"""

from __future__ import annotations

import io
import json
import zipfile
from dataclasses import dataclass

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load as st_load
from safetensors.torch import save as st_save

from racon.database.features import LOCOMOTION_V1
from racon.distributed.errors import BadPolicy, BadRollout
from racon.env.observations import DISC_STATE_DIM
from racon.rl.rollout import REASONS, REF_TERMS, STEP_KEYS

BOOL_KEYS = ("fell", "done", "retrieved", "retr_acted")
# Training databases' indices, 0 <= i < RolloutSpec.databases.
INDEX_KEYS = ("fake_db", "acting_db", "retr_db")
TERM_KEYS = ("goal", "goal_retrieved", *REF_TERMS)  # reward terms, float64 as the env makes them
META_KEYS = ("episode_lengths", *(f"reasons_{k}" for k in REASONS))
POLICY_MODULES = ("ctrl", "retr")


@dataclass(frozen=True)
class RolloutSpec:
    """The widths a rollout's arrays must have (from the learner's networks)."""

    horizon: int
    obs_r: int
    act_r: int
    obs_c: int
    act_c: int
    fake: tuple[int, int] = (3, DISC_STATE_DIM)
    databases: int = 1  # the training databases (fake_db indexes them)

    def trailing(self, key: str) -> tuple[int, ...]:
        """Shape of one (step, environment) entry of array ``key``."""
        return {
            "obs_r": (self.obs_r,),
            "fin_r": (self.obs_r,),
            "act_r": (self.act_r,),
            "obs_c": (self.obs_c,),
            "fin_c": (self.obs_c,),
            "act_c": (self.act_c,),
            "fake": self.fake,
        }.get(key, ())

    def max_payload_bytes(self, num_envs: int) -> int:
        """Upper bound of a valid rollout's npz size: every value as 8 bytes, the episode
        lengths, and the archive's own headers."""
        per_entry = sum(int(np.prod(self.trailing(k))) for k in STEP_KEYS) + 1
        return 8 * per_entry * self.horizon * num_envs + 64 * 1024


def rollout_samples(roll: dict) -> int:
    t, n = roll["done"].shape
    return int(t * n)


# --- rollouts ---------------------------------------------------------------------------


def encode_rollout(roll: dict) -> bytes:
    """npz bytes of a rollout (the arrays of ``STEP_KEYS`` and the episode statistics)."""
    arrays = {k: np.ascontiguousarray(roll[k]) for k in STEP_KEYS}
    arrays["episode_lengths"] = np.asarray(roll["episode_lengths"], dtype=np.int64)
    for k in REASONS:
        arrays[f"reasons_{k}"] = np.int64(roll["reasons"][k])
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def _check_kind(key: str, arr: np.ndarray) -> None:
    if key in BOOL_KEYS:
        ok = arr.dtype.kind == "b"
        want = "bool"
    elif key in META_KEYS or key in INDEX_KEYS:
        ok = arr.dtype.kind in "iu"
        want = "an integer type"
    else:
        ok = arr.dtype.kind == "f"
        want = "a float type"
    if not ok:
        raise BadRollout(f"array '{key}' has dtype {arr.dtype}, expected {want}")


def decode_rollout(data: bytes, spec: RolloutSpec, num_envs: int, max_bytes: int) -> dict:
    """The rollout in ``data`` (npz bytes), checked against ``spec`` and ``num_envs``.

    Raises ``BadRollout`` for anything that is not exactly such a rollout.
    """
    if len(data) > max_bytes:
        raise BadRollout(f"payload of {len(data)} bytes is larger than {max_bytes}")
    try:
        with zipfile.ZipFile(io.BytesIO(data)) as z:
            infos = z.infolist()
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise BadRollout(f"not an npz archive ({exc})") from None
    names = [i.filename for i in infos]
    expected = {f"{k}.npy" for k in (*STEP_KEYS, *META_KEYS)}
    if len(names) != len(set(names)):
        raise BadRollout("the archive holds an array name twice")
    missing, extra = expected - set(names), set(names) - expected
    if missing or extra:
        raise BadRollout(
            f"arrays missing: {sorted(n[:-4] for n in missing)}, unexpected: {sorted(extra)}"
        )
    unpacked = sum(i.file_size for i in infos)
    if unpacked > max_bytes:
        raise BadRollout(f"arrays unpack to {unpacked} bytes, more than {max_bytes}")
    horizon = spec.horizon
    out: dict = {}
    try:
        with np.load(io.BytesIO(data), allow_pickle=False) as npz:
            for key in (*STEP_KEYS, *META_KEYS):
                out[key] = npz[key]
    except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as exc:
        raise BadRollout(f"cannot read the arrays ({exc})") from None
    for key in (*STEP_KEYS, *META_KEYS):
        arr = out[key]
        _check_kind(key, arr)
        if key in STEP_KEYS:
            want = (horizon, num_envs, *spec.trailing(key))
            if arr.shape != want:
                raise BadRollout(f"array '{key}' has shape {arr.shape}, expected {want}")
            if arr.dtype.kind == "f" and not np.isfinite(arr).all():
                raise BadRollout(f"array '{key}' holds NaN or infinite values")
            if key in INDEX_KEYS and arr.size and (arr.min() < 0 or arr.max() >= spec.databases):
                raise BadRollout(f"array '{key}' holds indices outside 0..{spec.databases - 1}")
    lengths = out.pop("episode_lengths")
    if lengths.ndim != 1 or lengths.size > horizon * num_envs or (lengths < 0).any():
        raise BadRollout("episode_lengths is not a list of non-negative step counts")
    reasons = {k: out.pop(f"reasons_{k}") for k in REASONS}
    if any(v.shape != () or v < 0 for v in reasons.values()):
        raise BadRollout(
            f"{', '.join(f'reasons_{k}' for k in REASONS)} must be non-negative scalars"
        )
    for key in STEP_KEYS:
        if key in TERM_KEYS:
            out[key] = out[key].astype(np.float64, copy=False)
        elif key in INDEX_KEYS:
            out[key] = out[key].astype(np.int64, copy=False)
        elif key not in BOOL_KEYS:
            out[key] = out[key].astype(np.float32, copy=False)
    out["episode_lengths"] = [int(x) for x in lengths]
    out["reasons"] = {k: int(v) for k, v in reasons.items()}
    return out


# --- policies ---------------------------------------------------------------------------


def encode_policy(
    ctrl: torch.nn.Module,
    retr: torch.nn.Module,
    config: dict,
    version: int,
    iteration: int,
    samples: int,
) -> bytes:
    """safetensors bytes of both policies with checkpoint metadata."""
    tensors = {
        f"{name}.{k}": v.detach().contiguous().clone()
        for name, mod in zip(POLICY_MODULES, (ctrl, retr), strict=True)
        for k, v in mod.state_dict().items()
    }
    meta = {
        "config": json.dumps(config),
        "feature_layout": json.dumps(LOCOMOTION_V1.to_json()),
        "iteration": str(iteration),
        "samples": str(samples),
        "policy_version": str(version),
    }
    return st_save(tensors, metadata=meta)


def load_policy_bytes(data: bytes, ctrl: torch.nn.Module, retr: torch.nn.Module) -> None:
    """Load ``encode_policy`` bytes into the two modules (strictly), or raise BadPolicy."""
    try:
        tensors = st_load(data)
    except (SafetensorError, ValueError, RuntimeError) as exc:
        raise BadPolicy(f"not safetensors bytes ({exc})") from None
    for name, mod in zip(POLICY_MODULES, (ctrl, retr), strict=True):
        state = {k[len(name) + 1 :]: v for k, v in tensors.items() if k.startswith(name + ".")}
        try:
            mod.load_state_dict(state, strict=True)
        except RuntimeError as exc:
            raise BadPolicy(f"'{name}' weights do not fit ({exc})") from None
