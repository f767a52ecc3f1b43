"""Command line of the clients: ``racon view``, ``racon replay``, ``racon record``,
``racon gamepad`` and ``racon loadgen``.

Mounted on the main ``racon`` app by one import at the end of ``racon.cli``. Heavy imports
happen inside the commands. The Python clients live in ``clients/python`` (package
``racon_clients``, installed by ``make install-clients``); the gateway in
``racon.gateway``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from racon.cli import app
from racon.database import registry

console = Console(stderr=True)


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code=2)


def _clients():
    try:
        import racon_clients
    except ImportError as exc:
        raise _fail(
            "the Python clients are not installed: make install-clients "
            "(pip install -e clients/python)"
        ) from exc
    return racon_clients


def _gateway_settings(**given):
    from pydantic import ValidationError

    from racon.gateway.settings import GatewaySettings

    try:
        return GatewaySettings(**{k: v for k, v in given.items() if v is not None})
    except ValidationError as exc:
        raise _fail(f"bad gateway settings: {exc}") from exc


def _serve_gateway(settings, open_browser: bool) -> None:
    from racon.gateway.server import GatewayServer
    from racon.runtime.logs import setup_logging

    setup_logging(settings.log_level)
    index = Path(settings.web_dir) / "index.html"
    if not index.is_file():
        console.print(
            f"[yellow]the viewer is not built ({index} is missing): run make web[/yellow]"
        )

    def started(server) -> None:
        typer.echo(f"viewer: {server.url}", err=False)
        sys.stdout.flush()
        if open_browser:
            import webbrowser

            webbrowser.open(server.url)

    try:
        asyncio.run(GatewayServer(settings).serve_forever(started))
    except OSError as exc:
        raise _fail(str(exc)) from exc
    except KeyboardInterrupt:
        pass


def _start_services(controller_port: int, retriever_port: int, retriever_http_port: int,
                    databases: str, checkpoint: Path | None) -> subprocess.Popen:  # fmt: skip
    """``racon up`` as a child process, waited on until the controller is healthy."""
    from racon.api.controller_client import wait_healthy

    args = [
        "up",
        "--controller-port", str(controller_port),
        "--retriever-port", str(retriever_port),
        "--retriever-http-port", str(retriever_http_port),
        "--databases", databases,
    ]  # fmt: skip
    if checkpoint is not None:
        args += ["--checkpoint", str(checkpoint)]
    proc = subprocess.Popen([sys.executable, "-c", "from racon.cli import app; app()", *args])
    target = f"127.0.0.1:{controller_port}"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise _fail(f"racon up exited with {proc.returncode}")
        if asyncio.run(wait_healthy(target, timeout_s=2.0)):
            return proc
    proc.terminate()
    raise _fail(f"the controller at {target} did not become healthy")


def _stop(proc: subprocess.Popen | None) -> None:
    if proc is None or proc.poll() is not None:
        return
    proc.send_signal(signal.SIGTERM)
    with contextlib.suppress(subprocess.TimeoutExpired):
        proc.wait(timeout=30)
    if proc.poll() is None:
        proc.kill()


@app.command("view")
def view(
    controller: Annotated[
        str | None, typer.Option(help="controller host:port [RACON_GATEWAY_CONTROLLER_ADDRESS]")
    ] = None,
    retriever_url: Annotated[
        str | None, typer.Option(help="retriever REST URL, for run-time databases")
    ] = None,
    host: Annotated[str | None, typer.Option(help="bind address [RACON_GATEWAY_HOST]")] = None,
    port: Annotated[int | None, typer.Option(help="HTTP port (default 8090)")] = None,
    up: Annotated[
        bool, typer.Option("--up", help="start the retriever and controller first (racon up)")
    ] = False,
    databases: Annotated[str, typer.Option(help="with --up: databases to serve")] = ",".join(
        registry.SERVED_DATABASES
    ),
    checkpoint: Annotated[Path | None, typer.Option(help="with --up: a policy checkpoint")] = None,
    record: Annotated[Path | None, typer.Option(help="record every session's frames here")] = None,
    open_browser: Annotated[
        bool, typer.Option("--open", help="open the viewer in the default browser")
    ] = False,
) -> None:
    """Serve the web viewer and its WebSocket bridge to the controller; prints the URL."""
    proc = None
    controller_port, retriever_port, retriever_http = 50052, 50051, 8080
    if up:
        controller = controller or f"127.0.0.1:{controller_port}"
        retriever_url = retriever_url or f"http://127.0.0.1:{retriever_http}"
    settings = _gateway_settings(
        controller_address=controller,
        retriever_url=retriever_url,
        host=host,
        port=port,
        record=record,
    )
    try:
        if up:
            proc = _start_services(
                int(settings.controller_address.rsplit(":", 1)[1]),
                retriever_port,
                retriever_http,
                databases,
                checkpoint,
            )
        _serve_gateway(settings, open_browser)
    finally:
        _stop(proc)


@app.command("replay")
def replay(
    recording: Annotated[Path, typer.Argument(help="a frame recording (racon record)")],
    session: Annotated[str | None, typer.Option(help="which session of the file")] = None,
    speed: Annotated[float, typer.Option(help="pace: 1 = as recorded")] = 1.0,
    host: Annotated[str | None, typer.Option(help="bind address")] = None,
    port: Annotated[int | None, typer.Option(help="HTTP port (default 8090)")] = None,
    open_browser: Annotated[bool, typer.Option("--open", help="open the default browser")] = False,
) -> None:
    """Play a recorded session in the web viewer (no controller needed); prints the URL."""
    from racon.gateway.recording import RecordingError, read_recording

    if not recording.is_file():
        raise _fail(f"no such file: {recording}")
    try:
        summary = read_recording(recording, session).summary()
    except RecordingError as exc:
        raise _fail(str(exc)) from exc
    console.print(
        f"replaying {summary['frames']} frames ({summary['duration_s']:.1f} s, "
        f"{', '.join(summary['databases'])}) of session {summary['session_id']}"
    )
    settings = _gateway_settings(
        replay=recording, replay_session=session, replay_speed=speed, host=host, port=port
    )
    _serve_gateway(settings, open_browser)


@app.command("record")
def record(
    out: Annotated[Path, typer.Option(help="the recording (JSON lines)")] = Path(
        "runs/recordings/demo.jsonl"
    ),
    course: Annotated[str, typer.Option(help="'demo' or a YAML list of segments")] = "demo",
    address: Annotated[str, typer.Option(help="controller host:port")] = "127.0.0.1:50052",
    database: Annotated[str, typer.Option(help="database to start with")] = "locomotion",
    duration_s: Annotated[float | None, typer.Option(help="default: course end + 4 s")] = None,
) -> None:
    """Drive a scripted course and record every frame, for racon replay."""
    _clients()
    from racon_clients.scripted import parse_course, run_course

    from racon.cli_controller import _course

    try:
        segments = parse_course(_course(course))
    except ValueError as exc:
        raise _fail(str(exc)) from exc
    try:
        summary = asyncio.run(run_course(address, segments, duration_s, database, str(out)))
    except Exception as exc:  # gRPC errors: say what failed, not a traceback
        raise _fail(f"{type(exc).__name__}: {exc}") from exc
    typer.echo(json.dumps(summary, indent=1))
    console.print(f"recorded {summary['frames']} frames to {out}; watch: racon replay {out}")


@app.command("gamepad")
def gamepad(
    address: Annotated[str, typer.Option(help="controller host:port")] = "127.0.0.1:50052",
    database: Annotated[str, typer.Option(help="database to start with")] = "locomotion",
    device: Annotated[str, typer.Option(help="auto, gamepad or keyboard")] = "auto",
    duration_s: Annotated[float | None, typer.Option(help="stop after this long")] = None,
    dead_zone: Annotated[float, typer.Option(help="radial dead zone of the stick")] = 0.15,
    smoothing_s: Annotated[float, typer.Option(help="stick smoothing time constant")] = 0.12,
) -> None:
    """Steer a character with a gamepad (pygame) if one is plugged in, else the keyboard."""
    _clients()
    from racon_clients.devices import Gamepad, open_device
    from racon_clients.gamepad import PadConfig, play
    from rich.live import Live

    async def main() -> dict:
        loop = asyncio.get_running_loop()
        try:
            dev = open_device(loop, device)
        except (OSError, ValueError) as exc:
            raise _fail(str(exc)) from exc
        if isinstance(dev, Gamepad):
            dev.zone = dead_zone
        console.print(
            f"input: {dev.name} ({dev.kind}); "
            + (
                "left stick, A push, LB/RB database, Start quit"
                if dev.kind == "gamepad"
                else "WASD/arrows direction, +/- speed, space let go, p push, [ ] database, q quit"
            )
        )
        with Live(console=console, refresh_per_second=8) as live:

            def show(state) -> None:
                f = state.frame
                live.update(
                    f"{state.database:12s} speed {f.speed_mps:4.2f} m/s "
                    f"(goal {f.goal.speed_mps:4.2f})"
                    f"  stick {state.stick[0]:+.2f} {state.stick[1]:+.2f}  playing "
                    f"{f.reference.database} #{f.reference.clip_id}  frames {state.frames}"
                )

            try:
                return await play(
                    address, dev, database, duration_s, PadConfig(smoothing_s=smoothing_s), show
                )
            finally:
                dev.close()

    try:
        summary = asyncio.run(main())
    except ValueError as exc:
        raise _fail(str(exc)) from exc
    typer.echo(json.dumps(summary))


@app.command("loadgen")
def loadgen(
    address: Annotated[str, typer.Option(help="controller host:port")] = "127.0.0.1:50052",
    streams: Annotated[int, typer.Option(min=1, help="concurrent Drive streams")] = 10,
    seconds: Annotated[float, typer.Option(min=0.5, help="measured seconds")] = 10.0,
    warmup_s: Annotated[float, typer.Option(min=0.0, help="not measured, first")] = 1.0,
    databases: Annotated[
        str | None, typer.Option(help="comma-separated; default: all the controller serves")
    ] = None,
    out: Annotated[Path | None, typer.Option(help="also write the JSON report here")] = None,
) -> None:
    """N concurrent streams for a bounded time: frames, interval p50/p99, errors."""
    _clients()
    from racon_clients.loadgen import run_load

    names = [d.strip() for d in databases.split(",") if d.strip()] if databases else None
    try:
        report = asyncio.run(run_load(address, streams, seconds, names, warmup_s=warmup_s))
    except ValueError as exc:
        raise _fail(str(exc)) from exc
    except Exception as exc:
        raise _fail(f"{type(exc).__name__}: {exc}") from exc
    text = json.dumps(report, indent=1)
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    typer.echo(text)
