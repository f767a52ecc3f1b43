"""Building clip databases from motion files, from a YAML config or a list of files."""

from __future__ import annotations

import datetime as dt
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np
import yaml
from pydantic import BaseModel, Field, ValidationError, field_validator

from racon import __version__
from racon.database.clipdb import FORMAT, FORMAT_VERSION, ClipDatabase, DatabaseError
from racon.database.features import LOCOMOTION_V1, clip_keys
from racon.database.sources import IMPORTERS, LICENCES, guess_format, resolve_root
from racon.motion import quat
from racon.motion.mirror import MIRROR_SUFFIX, mirror_motion
from racon.motion.motion import DEFAULT_FPS, Motion
from racon.motion.pipeline import pose_to_motions

CLIP_FRAMES = 15  # 0.5 s at 30 fps, the paper's clip length
MIN_KEY_STD = 1e-3  # floor for normalisation of features that barely vary


class SourceSpec(BaseModel):
    """One group of input files."""

    root: str = Field(description="folder: a path, 'shared:SUBDIR' or 'pybullet:SUBDIR'")
    include: list[str] = Field(description="glob patterns relative to root (zip members too)")
    format: str | None = Field(None, description="importer; guessed from the suffix if absent")
    skeleton: str | None = Field(None, description="BVH skeleton mapping; detected if absent")
    licence: str = Field("user", description="key into racon.database.sources.LICENCES")


class BuildConfig(BaseModel):
    """How a database is built; stored in its manifest."""

    name: str = Field(pattern=r"^[a-z0-9][a-z0-9_\-]{0,63}$")
    description: str = ""
    stride: int = Field(5, ge=1, description="frames between clip starts")
    clip_frames: int = Field(CLIP_FRAMES, ge=2)
    fps: float = DEFAULT_FPS
    mirror: bool = Field(True, description="add left/right mirrored copies (derived data)")
    max_end_tilt_deg: float | None = Field(
        None,
        gt=0,
        le=180,
        description="leave out motions whose last frame's pelvis tilts further than this from "
        "upright (none: keep all)",
    )
    no_clip_starts_s: dict[str, float] = Field(
        {},
        description="motion name -> seconds from its start in which no clip starts (its "
        "mirrored copy too); the frames stay, so a reference already playing goes on",
    )
    sources: list[SourceSpec]

    @field_validator("no_clip_starts_s")
    @classmethod
    def _positive_leads(cls, leads: dict[str, float]) -> dict[str, float]:
        bad = sorted(name for name, seconds in leads.items() if not seconds > 0)
        if bad:
            raise ValueError(f"no_clip_starts_s must be positive seconds (not for {bad})")
        return leads


def load_config(path: str | Path) -> BuildConfig:
    try:
        return BuildConfig.model_validate(yaml.safe_load(Path(path).read_text()))
    except (OSError, yaml.YAMLError, ValidationError) as exc:
        raise DatabaseError(f"{path}: invalid database config: {exc}") from exc


def expand_source(spec: SourceSpec) -> list[Path]:
    """The files a source names, sorted; zip archives are unpacked to a cache first."""
    root = resolve_root(spec.root)
    if root.suffix == ".zip":
        root = unpack_zip(root)
    files: set[Path] = set()
    for pattern in spec.include:
        matched = sorted(root.glob(pattern))
        if not matched:
            raise DatabaseError(f"source {spec.root}: pattern '{pattern}' matches no file")
        files.update(matched)
    return sorted(files)


def unpack_zip(archive: Path) -> Path:
    """Unpack once into the user cache (never into the repository) and reuse it."""
    import zipfile

    from racon.database.registry import cache_dir

    target = cache_dir() / "unpacked" / archive.stem
    marker = target / ".complete"
    if not marker.exists():
        target.mkdir(parents=True, exist_ok=True)
        with zipfile.ZipFile(archive) as z:
            z.extractall(target)
        marker.write_text(str(archive))
    return target


def import_file(path: Path, spec: SourceSpec, fps: float) -> list[Motion]:
    fmt = spec.format or guess_format(path)
    if fmt not in IMPORTERS:
        raise DatabaseError(f"{path}: unknown format '{fmt}' (known: {', '.join(IMPORTERS)})")
    kwargs = {"skeleton": spec.skeleton} if fmt == "bvh" and spec.skeleton else {}
    pose = IMPORTERS[fmt](path, **kwargs)
    return pose_to_motions(pose, fps=fps)


def build_database(
    config: BuildConfig,
    progress: Callable[[Iterable, int, str], Iterable] | None = None,
    config_path: str | None = None,
) -> ClipDatabase:
    """Import every source file, cut clips, compute keys. Nothing is written here."""
    jobs = [(spec, f) for spec in config.sources for f in expand_source(spec)]
    track = progress or (lambda it, total, label: it)
    motions: list[Motion] = []
    sources = []
    for spec, path in track(jobs, len(jobs), f"importing {config.name}"):
        imported = import_file(path, spec, config.fps)
        upright = [ends_upright(m, config.max_end_tilt_deg) for m in imported]
        kept = [m for m, keep in zip(imported, upright, strict=True) if keep]
        motions.extend(kept)
        source = {
            "file": _portable(path, spec),
            "format": spec.format or guess_format(path),
            "licence": spec.licence,
            "motions": len(kept),
        }
        if len(kept) < len(imported):
            left_out = [m.name for m, keep in zip(imported, upright, strict=True) if not keep]
            source["left_out_ending_tilted"] = left_out
        sources.append(source)
    if config.mirror:
        motions += [mirror_motion(m) for m in track(list(motions), len(motions), "mirroring")]
    return assemble(config, motions, sources, config_path)


def derived_by_project(config: BuildConfig) -> list[str]:
    """What the project made or chose beyond the sources' motions, for the manifest."""
    derived = ["left/right mirrored copies"] if config.mirror else []
    derived += [
        f"no clip starts in the first {seconds:g} s of {name}"
        for name, seconds in sorted(config.no_clip_starts_s.items())
    ]
    return derived


def ends_upright(motion: Motion, max_tilt_deg: float | None) -> bool:
    """Whether the motion's last pelvis tilt from upright is within ``max_tilt_deg``.

    A reference that runs out mid-roll (a cartwheel whose hand-stand was cut as a capture
    glitch) leaves the character upside down with nothing to follow but a retrieval from
    there; leaving such motions out keeps every reference ending on its feet."""
    if max_tilt_deg is None:
        return True
    return float(quat.tilt_from_upright_deg(motion.root_quat[-1])) <= max_tilt_deg


def _portable(path: Path, spec: SourceSpec) -> str:
    """The file as written in the config (scheme + relative path), not this machine's path."""
    root = resolve_root(spec.root)
    if root.suffix == ".zip":
        root = unpack_zip(root)
    try:
        return f"{spec.root}/{path.relative_to(root)}"
    except ValueError:
        return str(path)


def assemble(
    config: BuildConfig, motions: list[Motion], sources: list[dict], config_path: str | None = None
) -> ClipDatabase:
    """Concatenate motions, cut clips every ``stride`` frames, compute keys and statistics."""
    usable = [m for m in motions if m.num_frames >= config.clip_frames]
    if not usable:
        raise DatabaseError(f"database '{config.name}': no motion is long enough for one clip")
    # Leads are set on the imported motions; a mirrored copy follows its original's.
    originals = {m.name for m in usable if not m.name.endswith(MIRROR_SUFFIX)}
    unknown = sorted(set(config.no_clip_starts_s) - originals)
    if unknown:
        raise DatabaseError(
            f"database '{config.name}': no_clip_starts_s names no imported motion {unknown}"
        )
    lengths = np.array([m.num_frames for m in usable])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    qpos = np.concatenate([m.qpos for m in usable]).astype(np.float32)
    clip_start, clip_motion, keys = [], [], []
    for i, m in enumerate(usable):
        local = np.arange(0, m.num_frames - config.clip_frames + 1, config.stride)
        lead_s = config.no_clip_starts_s.get(m.name.removesuffix(MIRROR_SUFFIX), 0.0)
        local = local[local >= round(lead_s * config.fps)]
        if not local.size:  # a lead as long as the motion: its frames stay, keyless
            continue
        keys.append(
            clip_keys(
                m.qpos.astype(np.float64),
                m.qvel.astype(np.float64),
                m.body_pos.astype(np.float64),
                local,
                config.clip_frames,
                config.fps,
            )
        )
        clip_start.append(local + starts[i])
        clip_motion.append(np.full(local.size, i))
    if not keys:
        raise DatabaseError(f"database '{config.name}': no_clip_starts_s leaves no clip")
    key_arr = np.concatenate(keys).astype(np.float32)
    licences = sorted({s["licence"] for s in sources})
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "name": config.name,
        "description": config.description,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "built_by": f"racon {__version__}",
        "build": {**config.model_dump(), "config_file": config_path},
        "fps": config.fps,
        "clip_frames": config.clip_frames,
        "stride": config.stride,
        "num_clips": int(key_arr.shape[0]),
        "num_motions": len(usable),
        "num_frames": int(qpos.shape[0]),
        "duration_s": round(qpos.shape[0] / config.fps, 2),
        "feature_layout": LOCOMOTION_V1.to_json(),
        "key_mean": key_arr.mean(axis=0).round(5).tolist(),
        "key_std": np.maximum(key_arr.std(axis=0), MIN_KEY_STD).round(5).tolist(),
        "licences": {k: LICENCES[k] for k in licences},
        "derived_by_project": derived_by_project(config),
        "sources": sources,
        "motions": [
            {"name": m.name, "frames": m.num_frames, "provenance": m.provenance} for m in usable
        ],
    }
    db = ClipDatabase(
        manifest=manifest,
        qpos=qpos,
        motion_start=starts.astype(np.int64),
        motion_length=lengths.astype(np.int64),
        clip_start=np.concatenate(clip_start).astype(np.int64),
        clip_motion=np.concatenate(clip_motion).astype(np.int32),
        keys=key_arr,
        key_mean=np.asarray(manifest["key_mean"], dtype=np.float32),
        key_std=np.asarray(manifest["key_std"], dtype=np.float32),
    )
    db.validate()
    return db


def config_from_files(
    name: str,
    files: list[Path],
    fmt: str | None,
    skeleton: str | None,
    licence: str,
    stride: int,
    mirror: bool,
) -> BuildConfig:
    """A one-source config for ``racon db build FILE... --name NAME``."""
    specs = [
        SourceSpec(
            root=str(f.parent), include=[f.name], format=fmt, skeleton=skeleton, licence=licence
        )
        for f in files
    ]
    return BuildConfig(name=name, stride=stride, mirror=mirror, sources=specs)
