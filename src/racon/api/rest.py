"""The retriever's REST API (FastAPI): register, list, inspect and delete databases.

Errors are RFC 9457 ``application/problem+json`` bodies. Registration validates and imports
everything before the store is touched, so a refused upload leaves the registry as it was.
Admin routes (POST, DELETE) need ``Authorization: Bearer <token>`` when a token is set.
"""

from __future__ import annotations

import asyncio
import secrets
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from fastapi import Depends, FastAPI, File, Form, Request, UploadFile
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from racon import __version__
from racon.retrieval.retriever import LocalRetriever, RetrievalError, UnknownDatabase
from racon.retrieval.store import (
    NAME_PATTERN,
    DatabaseExists,
    DatabaseStore,
    InvalidName,
    StoreError,
)
from racon.retrieval.sync import StoreFollower
from racon.retrieval.uploads import UploadError, UploadOptions, database_from_upload

PROBLEM = "application/problem+json"
PROBLEM_BASE = "urn:racon:problem:"  # + a slug listed in docs/retriever.md


Name = Annotated[str, PathParam(description="database name", max_length=64)]


@dataclass
class RestContext:
    retriever: LocalRetriever
    store: DatabaseStore
    follower: StoreFollower
    admin_token: str | None = None
    max_upload_bytes: int = 256 * 1024 * 1024
    max_unpacked_bytes: int = 1024 * 1024 * 1024
    ready: bool = False
    metrics_registry: Any = None  # a prometheus_client CollectorRegistry, served at /metrics


class Problem(BaseModel):
    """RFC 9457 problem details."""

    type: str = Field(description="URI naming the kind of problem")
    title: str
    status: int
    detail: str
    instance: str | None = None


class DatabaseInfo(BaseModel):
    name: str
    version: int = Field(description="grows by one (at least) on every re-registration")
    clips: int
    layout: str = Field(description="feature layout of the keys, e.g. locomotion-v1")
    feature_width: int
    registered_at: float = Field(description="unix time, s")
    index_build_s: float = Field(description="time this replica took to build the index, s")
    summary: dict[str, Any] = Field(description="as `racon db inspect --json`")


class DatabaseList(BaseModel):
    databases: list[DatabaseInfo]


class Registered(BaseModel):
    database: DatabaseInfo
    replaced_version: int | None = Field(description="the version this one replaced, if any")
    timings_s: dict[str, float] = Field(description="receive, import, store, index: seconds")


class Deleted(BaseModel):
    name: str
    version: int = Field(description="the version that was served")


PROBLEMS = {
    code: {"model": Problem, "content": {PROBLEM: {}}, "description": text}
    for code, text in {
        400: "unsafe file names or archives",
        401: "missing or wrong admin token",
        404: "no such database",
        409: "the name exists and replace was not asked for",
        413: "upload larger than the limit",
        415: "unsupported file type",
        422: "invalid options or malformed files",
        503: "the registry (Redis) cannot be reached; retry after Retry-After seconds",
    }.items()
}


def _registry_errors() -> tuple[type[Exception], ...]:
    """Exceptions that mean the store cannot be reached right now (a 503, not a 500)."""
    try:
        import redis
    except ImportError:
        return (StoreError,)
    return (StoreError, redis.RedisError)


def problem(status: int, slug: str, title: str, detail: str, request: Request | None = None):
    body = Problem(
        type=PROBLEM_BASE + slug,
        title=title,
        status=status,
        detail=detail,
        instance=str(request.url.path) if request is not None else None,
    )
    headers = {"WWW-Authenticate": "Bearer"} if status == 401 else None
    if status == 503:
        headers = {"Retry-After": "1"}
    return JSONResponse(body.model_dump(), status_code=status, media_type=PROBLEM, headers=headers)


class ProblemError(Exception):
    def __init__(self, status: int, slug: str, title: str, detail: str):
        super().__init__(detail)
        self.status, self.slug, self.title, self.detail = status, slug, title, detail


class UploadLimit:
    """ASGI middleware: bodies over ``limit`` bytes get 413, by Content-Length or by count."""

    class TooLarge(Exception):
        pass

    def __init__(self, app, limit: int):
        self.app = app
        self.limit = limit

    async def _reply_413(self, scope, send, detail: str) -> None:
        response = problem(413, "upload-too-large", "Upload too large", detail)
        await response(scope, None, send)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] not in ("POST", "PUT", "PATCH"):
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or ())
        length = headers.get(b"content-length")
        detail = f"the upload limit is {self.limit} bytes (RACON_RETRIEVER_MAX_UPLOAD_BYTES)"
        if length is not None and length.isdigit() and int(length) > self.limit:
            return await self._reply_413(scope, send, detail)
        received = 0
        exceeded = False
        replied = False

        async def counting_receive():
            nonlocal received, exceeded
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    exceeded = True
                    raise UploadLimit.TooLarge
            return message

        async def guarded_send(message):
            # The app may turn the interrupted body into its own error (FastAPI answers 400
            # to any failure while parsing a form): once over the limit, the answer is 413.
            nonlocal replied
            if not exceeded:
                await send(message)
            elif not replied and message["type"] == "http.response.start":
                replied = True
                await self._reply_413(scope, send, detail)

        try:
            await self.app(scope, counting_receive, guarded_send)
        except UploadLimit.TooLarge:
            if not replied:
                replied = True
                await self._reply_413(scope, send, detail)


def create_app(ctx: RestContext) -> FastAPI:
    app = FastAPI(
        title="RACon retriever",
        version=__version__,
        description="Clip databases for motion retrieval: register at run time, list, delete.",
    )
    app.add_middleware(UploadLimit, limit=ctx.max_upload_bytes)

    @app.exception_handler(ProblemError)
    async def _problem(request: Request, exc: ProblemError):
        return problem(exc.status, exc.slug, exc.title, exc.detail, request)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException):
        slug = {404: "not-found", 405: "method-not-allowed"}.get(exc.status_code, "http-error")
        return problem(exc.status_code, slug, str(exc.detail), str(exc.detail), request)

    async def _registry_down(request: Request, exc: Exception):
        # Queries go on from memory; writes wait for the registry to come back.
        detail = f"the database registry cannot be reached: {type(exc).__name__}: {exc}"
        return problem(503, "registry-unavailable", "Registry unavailable", detail, request)

    for cls in _registry_errors():
        app.add_exception_handler(cls, _registry_down)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError):
        parts = [
            f"{'.'.join(str(p) for p in e.get('loc', ()))}: {e.get('msg')}" for e in exc.errors()
        ]
        return problem(422, "invalid-request", "Invalid request", "; ".join(parts), request)

    def require_admin(request: Request) -> None:
        if ctx.admin_token is None:
            return
        auth = request.headers.get("authorization", "")
        scheme, _, token = auth.partition(" ")
        if scheme.lower() != "bearer" or not secrets.compare_digest(
            token.strip().encode(), ctx.admin_token.encode()
        ):
            raise ProblemError(
                401, "unauthorized", "Unauthorized", "this route needs the admin bearer token"
            )

    def info_or_404(name: str) -> DatabaseInfo:
        try:
            return DatabaseInfo(**ctx.retriever.entry(name).info())
        except UnknownDatabase as exc:
            raise ProblemError(404, "unknown-database", "Unknown database", str(exc)) from exc

    @app.get("/databases", response_model=DatabaseList)
    async def list_databases() -> DatabaseList:
        """The databases this replica serves."""
        return DatabaseList(databases=[DatabaseInfo(**i) for i in ctx.retriever.databases()])

    @app.get("/databases/{name}", response_model=DatabaseInfo, responses={404: PROBLEMS[404]})
    async def get_database(name: Name) -> DatabaseInfo:
        return info_or_404(name)

    @app.post(
        "/databases",
        status_code=201,
        response_model=Registered,
        dependencies=[Depends(require_admin)],
        responses={c: PROBLEMS[c] for c in (400, 401, 409, 413, 415, 422, 503)},
    )
    async def register_database(
        name: Annotated[str, Form(description="database name: a-z, 0-9, '-', '_'")],
        files: Annotated[
            list[UploadFile],
            File(description="motion files (.bvh, .npz, .json/.txt) or one zipped database"),
        ],
        skeleton: Annotated[str | None, Form(description="BVH skeleton mapping")] = None,
        format: Annotated[str | None, Form(description="importer for every file")] = None,
        licence: Annotated[str, Form(description="licence key for the manifest")] = "user",
        stride: Annotated[int, Form(ge=1, le=1000, description="frames between clips")] = 5,
        mirror: Annotated[bool, Form(description="add left/right mirrored copies")] = True,
        replace: Annotated[bool, Form(description="make a new version of an existing name")] = (
            False
        ),
        description: Annotated[str, Form(max_length=1000)] = "",
    ) -> Registered:
        """Register a database from an upload: validated, imported, stored, indexed, served.

        Returns when this replica serves it; other replicas follow within seconds."""
        t0 = time.perf_counter()
        options = UploadOptions(
            name=name,
            skeleton=skeleton or None,
            format=format or None,
            licence=licence,
            stride=stride,
            mirror=mirror,
            description=description,
        )
        try:
            options.check()
            if not replace and name in ctx.store.list():
                raise DatabaseExists(
                    f"database '{name}' exists; send replace=true to register a new version"
                )
            scratch = Path(tempfile.mkdtemp(prefix="racon-upload-"))
            try:
                paths = await asyncio.to_thread(_save_uploads, files, scratch / "files")
                t_recv = time.perf_counter()
                db = await asyncio.to_thread(
                    database_from_upload, paths, options, scratch, ctx.max_unpacked_bytes
                )
            finally:
                shutil.rmtree(scratch, ignore_errors=True)
            t_import = time.perf_counter()
            previous = ctx.store.list().get(name)
            stored = await asyncio.to_thread(ctx.store.put, name, db, replace)
            t_store = time.perf_counter()
            entry = await asyncio.to_thread(ctx.follower.install, name, db, stored)
            t_index = time.perf_counter()
        except UploadError as exc:
            raise ProblemError(exc.status, exc.slug, "Upload refused", str(exc)) from exc
        except DatabaseExists as exc:
            raise ProblemError(409, "database-exists", "Database exists", str(exc)) from exc
        except InvalidName as exc:
            raise ProblemError(422, "invalid-name", "Invalid name", str(exc)) from exc
        except RetrievalError as exc:
            raise ProblemError(422, "invalid-upload", "Upload refused", str(exc)) from exc
        return Registered(
            database=DatabaseInfo(**entry.info()),
            replaced_version=previous.version if previous else None,
            timings_s={
                "receive": round(t_recv - t0, 4),
                "import": round(t_import - t_recv, 4),
                "store": round(t_store - t_import, 4),
                "index": round(t_index - t_store, 4),
                "total": round(t_index - t0, 4),
            },
        )

    @app.delete(
        "/databases/{name}",
        response_model=Deleted,
        dependencies=[Depends(require_admin)],
        responses={c: PROBLEMS[c] for c in (401, 404, 503)},
    )
    async def delete_database(name: Name) -> Deleted:
        """Remove a database from the registry; every replica stops serving it."""
        if not NAME_PATTERN.fullmatch(name):
            raise ProblemError(404, "unknown-database", "Unknown database", f"no '{name}'")
        try:
            info = await asyncio.to_thread(ctx.store.delete, name)
        except UnknownDatabase as exc:
            raise ProblemError(404, "unknown-database", "Unknown database", str(exc)) from exc
        ctx.follower.remove(name)
        return Deleted(name=name, version=info.version)

    @app.get("/healthz", include_in_schema=False)
    async def healthz() -> dict:
        return {"status": "ok"}

    @app.get("/metrics", include_in_schema=False)
    async def metrics():
        from prometheus_client import CONTENT_TYPE_LATEST, generate_latest

        if ctx.metrics_registry is None:
            return problem(404, "not-found", "No metrics", "metrics are not enabled")
        return Response(generate_latest(ctx.metrics_registry), media_type=CONTENT_TYPE_LATEST)

    @app.get("/readyz", include_in_schema=False)
    async def readyz():
        if not ctx.ready:
            return problem(503, "not-ready", "Not ready", "the first store sync is running")
        return {"status": "ready", "databases": ctx.retriever.names()}

    return app


def _save_uploads(files: list[UploadFile], folder: Path) -> list[Path]:
    """Copy each upload to ``folder`` under its checked plain name."""
    from racon.retrieval.uploads import check_files

    check_files([f.filename or "" for f in files])
    folder.mkdir(parents=True)
    paths = []
    for f in files:
        path = folder / (f.filename or "")
        with path.open("xb") as out:
            f.file.seek(0)
            shutil.copyfileobj(f.file, out, 1024 * 1024)
        paths.append(path)
    return paths
