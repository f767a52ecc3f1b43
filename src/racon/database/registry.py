"""Where databases live on this machine.

The search path is ``$RACON_DB_PATH`` (folders separated by ':'), else the committed
defaults in ``data/databases`` of the checkout, then the user's cache, where databases
built from data that may not be committed (Bandai, non-commercial) go.
"""

from __future__ import annotations

import os
from pathlib import Path

from racon.database.clipdb import MANIFEST, ClipDatabase, DatabaseError

# What the services serve unless told otherwise. cartwheel_landed first among the cartwheel
# sets: the shipped model's cartwheel controller was trained on it (docs/training.md,
# session 27); on the full cartwheel set that model falls in half the cartwheels.
SERVED_DATABASES = ("locomotion", "cartwheel_landed", "cartwheel", "zombie")


def repo_root() -> Path | None:
    """The checkout holding this package (src layout), if running from one."""
    root = Path(__file__).resolve().parents[3]
    return root if (root / "pyproject.toml").exists() else None


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base) / "racon"


def default_dir() -> Path:
    """Where committed default databases are (and where `racon db build` writes them)."""
    root = repo_root()
    return (root / "data" / "databases") if root else cache_dir() / "databases"


def search_path() -> list[Path]:
    env = os.environ.get("RACON_DB_PATH")
    if env:
        return [Path(p) for p in env.split(":") if p]
    return [default_dir(), cache_dir() / "databases"]


def find(name: str) -> Path:
    for folder in search_path():
        candidate = folder / name
        if (candidate / MANIFEST).exists():
            return candidate
    raise DatabaseError(f"no database named '{name}' in {', '.join(map(str, search_path()))}")


def list_databases() -> list[Path]:
    seen, out = set(), []
    for folder in search_path():
        if not folder.is_dir():
            continue
        for child in sorted(folder.iterdir()):
            if (child / MANIFEST).exists() and child.name not in seen:
                seen.add(child.name)
                out.append(child)
    return out


def load(name_or_path: str) -> ClipDatabase:
    path = Path(name_or_path)
    return ClipDatabase.load(path if (path / MANIFEST).exists() else find(name_or_path))
