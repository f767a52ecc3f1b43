"""Turning uploaded files into a clip database, refusing anything unsafe or malformed.

Accepted: motion files (BVH with a shipped skeleton mapping, AMASS or CMU-AMP npz, DeepMimic
JSON/txt), imported and cut into clips by ``racon.database.build``; or one zip archive of a
database folder written by ``racon db build`` (``manifest.json`` + ``arrays.npz``, at the
top or inside one folder). Nothing here writes outside the caller's scratch folder: file
names are plain names (no folders, no '..', no hidden files), zip members are checked
before anything is extracted, and npz arrays are read without pickles.
"""

from __future__ import annotations

import re
import shutil
import zipfile
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

from racon.database.build import BuildConfig, SourceSpec, build_database
from racon.database.clipdb import ARRAYS, MANIFEST, ClipDatabase, DatabaseError
from racon.database.sources import IMPORTERS, LICENCES
from racon.motion.errors import MotionFormatError
from racon.motion.retarget import available_mappings
from racon.retrieval.retriever import RetrievalError
from racon.retrieval.store import check_name

FILE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._\- ]{0,127}$")
MOTION_SUFFIXES = {".bvh", ".npz", ".json", ".txt"}
MAX_FILES = 1000


class UploadError(RetrievalError):
    """An upload that cannot become a database; ``status`` is the HTTP status it maps to."""

    status = 422
    slug = "invalid-upload"

    def __init__(self, message: str, status: int | None = None, slug: str | None = None):
        super().__init__(message)
        if status is not None:
            self.status = status
        if slug is not None:
            self.slug = slug


@dataclass(frozen=True)
class UploadOptions:
    name: str
    skeleton: str | None = None  # BVH mapping name (one of the shipped ones)
    format: str | None = None  # importer name; guessed from each file if absent
    licence: str = "user"
    stride: int = 5
    mirror: bool = True
    description: str = ""

    def check(self) -> None:
        try:
            check_name(self.name)
        except RetrievalError as exc:
            raise UploadError(str(exc), 422, "invalid-name") from exc
        skeletons = available_mappings()
        if self.skeleton is not None and self.skeleton not in skeletons:
            raise UploadError(
                f"unknown skeleton '{self.skeleton}' (known: {', '.join(skeletons)})",
                422,
                "unknown-skeleton",
            )
        if self.format is not None and self.format not in IMPORTERS:
            raise UploadError(
                f"unknown format '{self.format}' (known: {', '.join(IMPORTERS)})",
                422,
                "unknown-format",
            )
        if self.licence not in LICENCES:
            raise UploadError(
                f"unknown licence '{self.licence}' (known: {', '.join(LICENCES)})",
                422,
                "unknown-licence",
            )
        if not 1 <= self.stride <= 1000:
            raise UploadError(f"stride must be 1..1000, got {self.stride}", 422, "invalid-option")


def safe_file_name(name: str | None) -> str:
    """The upload's file name if it is a plain name; else an UploadError (400)."""
    if not name or "/" in name or "\\" in name or "\x00" in name:
        raise UploadError(
            f"file name {name!r} is not a plain file name (no folders)", 400, "unsafe-file-name"
        )
    if name in (".", "..") or ".." in name or not FILE_NAME.fullmatch(name):
        raise UploadError(
            f"file name {name!r} is not allowed: use letters, digits, '.', '_', '-', ' ' "
            "(not starting with '.')",
            400,
            "unsafe-file-name",
        )
    return name


def check_files(names: list[str]) -> str:
    """Validate the set of uploaded names; returns 'database' (one zip) or 'motions'."""
    if not names:
        raise UploadError("no file uploaded", 422, "no-files")
    if len(names) > MAX_FILES:
        raise UploadError(f"{len(names)} files; at most {MAX_FILES} per upload", 422, "too-many")
    for n in names:
        safe_file_name(n)
    if len({n.lower() for n in names}) != len(names):
        raise UploadError("two uploaded files have the same name", 400, "duplicate-file-name")
    suffixes = {Path(n).suffix.lower() for n in names}
    if ".zip" in suffixes:
        if len(names) != 1:
            raise UploadError("a zipped database must be uploaded alone", 422, "mixed-upload")
        return "database"
    unknown = sorted(suffixes - MOTION_SUFFIXES)
    if unknown:
        raise UploadError(
            f"unsupported file type(s) {', '.join(unknown)}: upload .bvh, .npz, .json/.txt "
            "motion files or one .zip of a database folder",
            415,
            "unsupported-file-type",
        )
    return "motions"


def database_from_zip(archive: Path, scratch: Path, max_unpacked_bytes: int) -> ClipDatabase:
    """The database inside a zip of a ``racon db build`` folder, checked before extraction."""
    try:
        zf = zipfile.ZipFile(archive)
    except (zipfile.BadZipFile, OSError) as exc:
        raise UploadError(f"{archive.name}: not a readable zip archive ({exc})") from exc
    with zf:
        infos = zf.infolist()
        total = 0
        for info in infos:
            member = PurePosixPath(info.filename)
            if member.is_absolute() or ".." in member.parts or "\\" in info.filename:
                raise UploadError(
                    f"{archive.name}: member '{info.filename}' would be written outside the "
                    "archive's folder",
                    400,
                    "unsafe-archive",
                )
            total += info.file_size
        if total > max_unpacked_bytes:
            raise UploadError(
                f"{archive.name}: unpacks to {total} bytes, more than {max_unpacked_bytes}",
                413,
                "unpacked-too-large",
            )
        manifests = [i for i in infos if PurePosixPath(i.filename).name == MANIFEST]
        if len(manifests) != 1:
            raise UploadError(
                f"{archive.name}: expected one {MANIFEST} (a zipped `racon db build` folder), "
                f"found {len(manifests)}"
            )
        folder = PurePosixPath(manifests[0].filename).parent
        if len(folder.parts) > 1:
            raise UploadError(f"{archive.name}: {MANIFEST} must be at the top or in one folder")
        wanted = {str(folder / MANIFEST), str(folder / ARRAYS)}
        members = {str(PurePosixPath(i.filename)): i for i in infos if not i.is_dir()}
        missing = sorted(w for w in wanted if w not in members)
        if missing:
            raise UploadError(f"{archive.name}: missing {', '.join(missing)}")
        target = scratch / "database"
        target.mkdir(parents=True)
        for w in wanted:
            with zf.open(members[w]) as src, (target / PurePosixPath(w).name).open("wb") as dst:
                try:
                    shutil.copyfileobj(src, dst)
                except (zipfile.BadZipFile, OSError, EOFError) as exc:
                    raise UploadError(f"{archive.name}: member '{w}' is damaged ({exc})") from exc
    try:
        return ClipDatabase.load(target)
    except DatabaseError as exc:
        raise UploadError(f"{archive.name}: {exc}") from exc


def database_from_motions(files: list[Path], options: UploadOptions) -> ClipDatabase:
    """Import motion files (already saved in one scratch folder) into a new database."""
    specs = [
        SourceSpec(
            root=str(f.parent),
            include=[f.name],
            format=options.format,
            skeleton=options.skeleton,
            licence=options.licence,
        )
        for f in files
    ]
    config = BuildConfig(
        name=options.name,
        description=options.description,
        stride=options.stride,
        mirror=options.mirror,
        sources=specs,
    )
    try:
        db = build_database(config)
    except (MotionFormatError, DatabaseError) as exc:
        raise UploadError(str(exc).replace(str(files[0].parent) + "/", "")) from exc
    except ValueError as exc:  # unknown format from the file name, and the like
        raise UploadError(str(exc).replace(str(files[0].parent) + "/", "")) from exc
    # Sources name the scratch folder; keep only the uploaded file names.
    for source in db.manifest["sources"]:
        source["file"] = "upload:" + Path(source["file"]).name
    db.manifest["build"]["sources"] = [
        {**s, "root": "upload"} for s in db.manifest["build"]["sources"]
    ]
    return db


def database_from_upload(
    files: list[Path], options: UploadOptions, scratch: Path, max_unpacked_bytes: int
) -> ClipDatabase:
    """``files`` saved under their checked names in ``scratch``; returns a validated database."""
    options.check()
    kind = check_files([f.name for f in files])
    if kind == "database":
        db = database_from_zip(files[0], scratch, max_unpacked_bytes)
        if options.description:
            db.manifest["description"] = options.description
        return db
    return database_from_motions(files, options)
