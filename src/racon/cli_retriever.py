"""`racon retriever ...` (serve, list, register, delete) and `racon bench retrieval`.

Mounted on the main command line by ``app.add_typer(cli_retriever.app)`` in racon/cli.py
(no name: its groups ``retriever`` and ``bench`` join the top level).
"""

from __future__ import annotations

import asyncio
import json
import os
import runpy
import sys
from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError
from rich.console import Console

console = Console(stderr=True)
app = typer.Typer(no_args_is_help=True)
retriever_app = typer.Typer(
    help="The retriever service: HNSW motion retrieval.", no_args_is_help=True
)
bench_app = typer.Typer(help="Benchmarks that print a JSON summary.", no_args_is_help=True)
app.add_typer(retriever_app, name="retriever")
app.add_typer(bench_app, name="bench")

DEFAULT_HTTP = os.environ.get("RACON_RETRIEVER_URL", "http://127.0.0.1:8080")
DEFAULT_GRPC = os.environ.get("RACON_RETRIEVER_TARGET", "127.0.0.1:50051")


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code=2)


@retriever_app.command("serve")
def serve(
    host: Annotated[str | None, typer.Option(help="bind address")] = None,
    grpc_port: Annotated[int | None, typer.Option(help="gRPC port")] = None,
    http_port: Annotated[int | None, typer.Option(help="REST port")] = None,
    redis: Annotated[str | None, typer.Option(help="Redis URL (shared registry)")] = None,
    store: Annotated[Path | None, typer.Option(help="embedded store folder (no Redis)")] = None,
    preload: Annotated[
        str | None, typer.Option(help="databases to store at start if missing, comma-separated")
    ] = None,
    admin_token: Annotated[
        str | None, typer.Option(help="token for POST/DELETE (better: RACON_RETRIEVER_ADMIN_TOKEN)")
    ] = None,
) -> None:
    """Serve gRPC queries and REST registration from one process (settings: RACON_RETRIEVER_*)."""
    from racon.runtime.logs import setup_logging
    from racon.runtime.retriever_server import RetrieverProcess
    from racon.runtime.settings import RetrieverSettings

    given = {
        "host": host,
        "grpc_port": grpc_port,
        "http_port": http_port,
        "redis_url": redis,
        "store_dir": store,
        "preload": preload,
        "admin_token": admin_token,
    }
    try:
        settings = RetrieverSettings(**{k: v for k, v in given.items() if v is not None})
    except ValidationError as exc:
        raise _fail(f"invalid settings: {exc}") from exc
    setup_logging(settings.log_level)
    try:
        asyncio.run(RetrieverProcess(settings).serve_forever())
    except OSError as exc:
        raise _fail(str(exc)) from exc
    except KeyboardInterrupt:
        pass


@retriever_app.command("list")
def list_databases(
    target: Annotated[str, typer.Option(help="gRPC address")] = DEFAULT_GRPC,
) -> None:
    """The databases a running retriever serves (over gRPC)."""
    from racon.api.client import GrpcRetriever, RetrieverUnavailable

    try:
        with GrpcRetriever(target, timeout_s=5) as client:
            infos = client.databases()
    except RetrieverUnavailable as exc:
        raise _fail(str(exc)) from exc
    for info in infos:
        typer.echo(f"{info['name']}\tv{info['version']}\t{info['clips']} clips\t{info['layout']}")


@retriever_app.command("register")
def register(
    name: Annotated[str, typer.Argument(help="database name")],
    files: Annotated[list[Path], typer.Argument(help="motion files or one zipped database")],
    url: Annotated[str, typer.Option(help="REST address")] = DEFAULT_HTTP,
    skeleton: Annotated[str | None, typer.Option(help="BVH skeleton mapping")] = None,
    licence: Annotated[str, typer.Option(help="licence key")] = "user",
    replace: Annotated[bool, typer.Option(help="make a new version")] = False,
    token: Annotated[str | None, typer.Option(envvar="RACON_RETRIEVER_ADMIN_TOKEN")] = None,
) -> None:
    """Upload files to a running retriever (POST /databases); a database folder is zipped."""
    from racon.api.rest_client import RestClient, zip_database

    uploads = []
    for f in files:
        if f.is_dir():
            uploads.append((f"{f.name}.zip", zip_database(f)))
        elif f.is_file():
            uploads.append((f.name, f.read_bytes()))
        else:
            raise _fail(f"no such file: {f}")
    reply = RestClient(url, token=token).register(
        name, uploads, skeleton=skeleton, licence=licence, replace=replace
    )
    typer.echo(json.dumps(reply.body, indent=1))
    if reply.status >= 300:
        raise typer.Exit(code=1)


@retriever_app.command("delete")
def delete(
    name: str,
    url: Annotated[str, typer.Option(help="REST address")] = DEFAULT_HTTP,
    token: Annotated[str | None, typer.Option(envvar="RACON_RETRIEVER_ADMIN_TOKEN")] = None,
) -> None:
    """Remove a database from the registry (DELETE /databases/NAME)."""
    from racon.api.rest_client import RestClient

    reply = RestClient(url, token=token).delete(name)
    typer.echo(json.dumps(reply.body, indent=1))
    if reply.status >= 300:
        raise typer.Exit(code=1)


@bench_app.command(
    "retrieval", context_settings={"allow_extra_args": True, "ignore_unknown_options": True}
)
def bench_retrieval(ctx: typer.Context) -> None:
    """Recall, latency, throughput, registration time, build time and memory of retrieval
    (benchmarks/retrieval.py; `racon bench retrieval -- --help` for its options)."""
    from racon.database.registry import repo_root

    root = repo_root()
    script = root / "benchmarks" / "retrieval.py" if root else None
    if script is None or not script.exists():
        raise _fail("benchmarks/retrieval.py is not here (run from a checkout)")
    sys.argv = [str(script), *ctx.args]
    runpy.run_path(str(script), run_name="__main__")
