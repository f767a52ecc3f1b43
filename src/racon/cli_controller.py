"""Command line of the controller: ``racon controller serve``, ``racon up``, ``racon drive``,
``racon bench sim`` and ``racon bench serve``.

Mounted on the main ``racon`` app by one import at the end of ``racon.cli``; a ``bench``
group that already exists there gets these commands added instead of a second group.
Heavy imports (torch, MuJoCo, gRPC) happen inside the commands, so ``racon db`` stays fast.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import os
import signal
import sys
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from racon.cli import app
from racon.database import registry

console = Console(stderr=True)
REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "benchmarks" / "results"

controller_app = typer.Typer(
    help="The controller service: simulated characters over gRPC.", no_args_is_help=True
)


def _find_group(parent: typer.Typer, name: str) -> typer.Typer | None:
    """The sub-app mounted as ``name`` on ``parent``, also inside sub-apps merged unnamed."""
    for info in parent.registered_groups:
        if info.typer_instance is None:
            continue
        if info.name == name:
            return info.typer_instance
        if not isinstance(info.name, str):  # merged without a name: its groups are parent's
            found = _find_group(info.typer_instance, name)
            if found is not None:
                return found
    return None


def _group(parent: typer.Typer, name: str, help_text: str) -> typer.Typer:
    """The sub-app ``name`` of ``parent``, created if nobody registered it yet."""
    found = _find_group(parent, name)
    if found is not None:
        return found
    sub = typer.Typer(help=help_text, no_args_is_help=True)
    parent.add_typer(sub, name=name)
    return sub


def _has_command(parent: typer.Typer, group: str, command: str) -> bool:
    found = _find_group(parent, group)
    if found is None:
        return False
    names = {
        c.name or (c.callback.__name__ if c.callback else "") for c in found.registered_commands
    }
    return command in names


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code=2)


def _settings(**overrides):
    from pydantic import ValidationError

    from racon.serving.settings import ControllerSettings

    try:
        return ControllerSettings(**{k: v for k, v in overrides.items() if v is not None})
    except ValidationError as exc:
        raise _fail(f"bad controller settings: {exc}") from exc


# --- racon controller serve -----------------------------------------------------------------


@controller_app.command("serve")
def controller_serve(
    host: Annotated[str | None, typer.Option(help="bind address [RACON_CONTROLLER_HOST]")] = None,
    port: Annotated[int | None, typer.Option(help="gRPC port [RACON_CONTROLLER_PORT]")] = None,
    metrics_port: Annotated[int | None, typer.Option(help="Prometheus port")] = None,
    slots: Annotated[int | None, typer.Option(help="sessions served at once")] = None,
    databases: Annotated[str | None, typer.Option(help="comma-separated database names")] = None,
    checkpoint: Annotated[Path | None, typer.Option(help="policy checkpoint (safetensors)")] = None,
    retriever: Annotated[
        str | None, typer.Option(help="retriever host:port (default: in-process)")
    ] = None,
    redis: Annotated[
        str | None, typer.Option(help="Redis URL: the retriever's store, the policy registry")
    ] = None,
    policy_run: Annotated[
        str | None, typer.Option(help="serve the newest policy this run publishes to Redis")
    ] = None,
) -> None:
    """Serve characters: Drive streams at 30 Hz, health, reflection, /metrics."""
    from racon.api.controller_server import ControllerProcess
    from racon.runtime.logs import setup_logging

    s = _settings(
        host=host,
        port=port,
        metrics_port=metrics_port,
        slots=slots,
        databases=databases,
        checkpoint=checkpoint,
        retriever_address=retriever,
        redis_url=redis,
        policy_run=policy_run,
    )
    setup_logging(s.log_level)
    asyncio.run(ControllerProcess(s).serve_forever())


# --- racon up ---------------------------------------------------------------------------------


@app.command("up")
def up(
    checkpoint: Annotated[
        Path | None,
        typer.Option(help="policy checkpoint (default: the shipped model, models/racon/)"),
    ] = None,
    kinematic: Annotated[
        bool, typer.Option(help="serve no policy: play the retrieved references kinematically")
    ] = False,
    controller_port: Annotated[int, typer.Option(help="controller gRPC port")] = 50052,
    retriever_port: Annotated[int, typer.Option(help="retriever gRPC port")] = 50051,
    retriever_http_port: Annotated[int, typer.Option(help="retriever REST port")] = 8080,
    metrics_port: Annotated[int, typer.Option(help="controller /metrics port")] = 9102,
    databases: Annotated[str, typer.Option(help="databases to serve")] = ",".join(
        registry.SERVED_DATABASES
    ),
    slots: Annotated[int, typer.Option(help="controller character slots")] = 32,
    separate_retriever: Annotated[
        bool, typer.Option(help="run `racon retriever serve` as its own process when it exists")
    ] = True,
    timeout_s: Annotated[float, typer.Option(help="wait this long for health")] = 180.0,
    drive_course: Annotated[
        str | None,
        typer.Option("--drive", help="drive a character on this course once healthy, then stop"),
    ] = None,
    retrievers: Annotated[int, typer.Option(help="retriever replicas")] = 1,
    controllers: Annotated[int, typer.Option(help="controller replicas")] = 1,
    redis: Annotated[
        str | None,
        typer.Option(
            help="Redis URL shared by the retrievers and followed by the controllers "
            "(default: a shared folder store)"
        ),
    ] = None,
    port_step: Annotated[
        int, typer.Option(help="replica i listens on each base port + i * port-step")
    ] = 100,
    status_file: Annotated[
        Path | None, typer.Option(help="write the replicas' pids and addresses here (JSON)")
    ] = None,
) -> None:
    """Start the retrievers and the controllers as local processes and wait until healthy.

    With ``--drive COURSE`` (the README's main job) a character is driven on the course, its
    summary printed, and everything stopped. ``--retrievers N --controllers N --redis URL``
    starts replicas (ports: base + i * port-step); the controllers spread their queries over
    every retriever and follow the retrievers' store (RACON_RETRIEVER_REDIS_PREFIX or
    RACON_RETRIEVER_STORE_DIR, when set, apply to both), so a database registered on a
    retriever reaches them without a restart. Replicas that die are reported, not restarted.
    """
    from racon.cli_deploy import ReplicaError, ReplicaPlan, ReplicaSet
    from racon.rl.checkpoint import shipped_checkpoint

    if kinematic and checkpoint is not None:
        raise _fail("--kinematic and --checkpoint exclude each other")
    if checkpoint is None and not kinematic:
        checkpoint = shipped_checkpoint()
    redis = redis or os.environ.get("RACON_REDIS_URL") or None
    try:
        plan = ReplicaPlan(
            retrievers=retrievers,
            controllers=controllers,
            redis_url=redis,
            # The retrievers' store settings from the environment, given to the controllers too.
            redis_prefix=os.environ.get("RACON_RETRIEVER_REDIS_PREFIX") or None,
            store_dir=os.environ.get("RACON_RETRIEVER_STORE_DIR") or None,
            databases=databases,
            slots=slots,
            checkpoint=checkpoint,
            separate_retriever=separate_retriever and _has_command(app, "retriever", "serve"),
            retriever_port=retriever_port,
            retriever_http_port=retriever_http_port,
            controller_port=controller_port,
            metrics_port=metrics_port,
            port_step=port_step,
        )
    except ReplicaError as exc:
        raise _fail(str(exc)) from exc
    replicas = ReplicaSet(plan)

    def healthy(r) -> None:
        if r.role == "retriever":
            console.print(f"[green]{r.name}[/green] healthy at grpc://{r.grpc} (REST {r.http})")
        else:
            console.print(
                f"[green]{r.name}[/green] healthy at grpc://{r.grpc}, metrics {r.http}, "
                f"retriever {plan.retriever_target or 'in-process (inside the controller)'}"
            )

    def exited(r) -> None:
        console.print(f"[red]{r.name} exited with {r.proc.returncode}[/red]")

    stop = {"now": False}

    def _stop(*_):  # SIGTERM: like Ctrl-C, wherever it arrives (starting, driving, serving)
        if not stop["now"]:
            stop["now"] = True
            raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGTERM, _stop)
        try:
            replicas.start(timeout_s, on_healthy=healthy)
        except ReplicaError as exc:
            raise _fail(str(exc)) from exc
        if status_file is not None:
            replicas.write_status(status_file)
        target = replicas.controllers[0].grpc
        if drive_course is not None:
            segments = _course(drive_course)
            summary = asyncio.run(
                _drive(
                    target, "locomotion", segments, float(segments[-1]["at_s"]) + 4.0, drive_course
                )
            )
            typer.echo("\n" + json.dumps(summary))
            return
        others = "   ".join(c.grpc for c in replicas.controllers[1:])
        console.print(
            f"drive a character:  racon drive --address {target}"
            + (f"   (other controllers: {others})" if others else "")
            + "   (Ctrl-C here stops everything)"
        )
        replicas.supervise(lambda: stop["now"], on_exit=exited)
        for r in replicas.exited():
            exited(r)
    except KeyboardInterrupt:
        pass
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):  # let the replicas stop in order
            signal.signal(sig, signal.SIG_IGN)
        replicas.stop()
        if status_file is not None:
            with contextlib.suppress(OSError):
                replicas.write_status(status_file)


@app.command("health")
def health(
    target: Annotated[str, typer.Argument(help="host:port of a racon gRPC server")],
    service: Annotated[str, typer.Option(help="grpc.health.v1 service name")] = "",
    worker: Annotated[
        bool, typer.Option(help="target is a trainer: is a worker of this host listed?")
    ] = False,
    timeout_s: Annotated[float, typer.Option(help="deadline of the check")] = 3.0,
) -> None:
    """Exit 0 when the server reports SERVING (health checks of containers and scripts)."""
    from racon.cli_deploy import probe, worker_registered

    ok = (
        worker_registered(target, timeout_s=timeout_s)
        if worker
        else probe(target, service, timeout_s)
    )
    typer.echo("SERVING" if ok else "NOT_SERVING")
    raise typer.Exit(code=0 if ok else 1)


# --- racon drive ------------------------------------------------------------------------------

KEY_DIRECTIONS = {
    "w": 0.0,
    "a": math.pi / 2,
    "s": math.pi,
    "d": -math.pi / 2,
    "\x1b[A": 0.0,
    "\x1b[D": math.pi / 2,
    "\x1b[B": math.pi,
    "\x1b[C": -math.pi / 2,
}
HELP_KEYS = (
    "arrows/WASD: heading (camera looks along +X)  +/-: speed  space: stop  "
    "1-9: database  p: push  q: quit"
)


def _view(state: dict):
    from rich.table import Table

    t = Table(title=f"racon drive  {state['address']}", show_header=False, expand=False)
    f = state.get("frame")
    rows = [("mode", state.get("mode", "-")), ("policy", state.get("policy", "-"))]
    if f is not None:
        rows += [
            ("speed", f"{f.speed_mps:5.2f} m/s   (goal {f.goal.speed_mps:4.2f})"),
            (
                "heading",
                f"{math.degrees(f.heading_rad):6.1f} deg "
                f"(goal {math.degrees(f.goal.direction_rad):6.1f})",
            ),
            (
                "database",
                f"goal {f.goal.database}   "
                f"playing {f.reference.database} clip {f.reference.clip_id}",
            ),
            ("position", "x {:6.2f}  y {:6.2f}  z {:4.2f} m".format(*f.root_position_m)),
            (
                "retrievals",
                f"{state['retrievals']}  ({state['retrievals'] / max(f.sim_time_s, 1e-9):.1f}/s)",
            ),
            (
                "time",
                f"{f.sim_time_s:6.1f} s   frames {state['frames']}  dropped {f.frames_dropped}",
            ),
            ("respawns", str(state["respawns"])),
        ]
    if state.get("error"):
        rows.append(("last error", state["error"]))
    rows.append(("keys", HELP_KEYS if state.get("keyboard") else f"course {state.get('course')}"))
    for k, v in rows:
        t.add_row(k, v)
    return t


def _course(name: str) -> list[dict]:
    """Segments {at_s, direction_deg, speed_mps, database?}: a built-in name or a YAML file."""
    import yaml

    builtin = {
        "demo": [
            {"at_s": 0, "direction_deg": 0, "speed_mps": 1.0, "database": "locomotion"},
            {"at_s": 3, "direction_deg": 90, "speed_mps": 1.5},
            {"at_s": 6, "direction_deg": 270, "speed_mps": 2.5},
            {"at_s": 9, "direction_deg": 270, "speed_mps": 0.0},
            {"at_s": 11, "direction_deg": 0, "speed_mps": 1.0, "database": "zombie"},
            {"at_s": 15, "direction_deg": 180, "speed_mps": 1.0, "database": "cartwheel_landed"},
            {"at_s": 19, "direction_deg": 180, "speed_mps": 1.0, "database": "locomotion"},
        ],
    }
    if name in builtin:
        return builtin[name]
    path = Path(name)
    if not path.exists():
        raise _fail(f"no course '{name}' (built in: {', '.join(builtin)}; or a YAML file)")
    return list(yaml.safe_load(path.read_text()))


async def _drive(
    address: str,
    database: str,
    course: list[dict] | None,
    duration_s: float | None,
    course_name: str | None,
) -> dict:
    import grpc
    from rich.live import Live

    from racon.api.controller_client import ControllerClient, goal_request
    from racon.api.controller_convert import MODE_NAMES

    state = {
        "address": address,
        "frames": 0,
        "retrievals": 0,
        "respawns": 0,
        "keyboard": course is None,
        "course": course_name,
    }
    queue: asyncio.Queue = asyncio.Queue()
    loop = asyncio.get_running_loop()
    quit_event = asyncio.Event()
    async with ControllerClient(address) as client:
        status = await client.status()
        dbs = list(status.databases)
        if course is None and database not in dbs:
            raise _fail(f"database '{database}' is not served (served: {', '.join(dbs)})")
        gid = {"n": 0}

        def send(**kw):
            gid["n"] += 1
            queue.put_nowait(goal_request(goal_id=gid["n"], **kw))

        restore = None
        if course is None:
            send(database=database, direction_rad=0.0, speed_mps=0.0)
            keys = {"dir": 0.0, "speed": 1.0}
            restore = _keyboard(loop, lambda key: _on_key(key, keys, dbs, send, quit_event))
        else:
            first = course[0]
            send(
                database=first.get("database", database),
                direction_rad=math.radians(first["direction_deg"]),
                speed_mps=first["speed_mps"],
            )

        async def requests():
            while True:
                yield await queue.get()

        call = client.drive(requests())
        start = time.monotonic()
        step = 1
        try:
            with Live(
                _view(state), console=Console(), refresh_per_second=10, transient=False
            ) as live:
                async for resp in call:
                    if resp.HasField("error"):
                        state["error"] = resp.error.message
                        continue
                    f = resp.frame
                    state["frame"] = f
                    state["frames"] += 1
                    state["retrievals"] += int(f.retrieved)
                    state["respawns"] += int(f.respawned)
                    state["mode"] = MODE_NAMES.get(f.mode, "?")
                    state["policy"] = f"{f.policy_version} (generation {f.policy_generation})"
                    elapsed = time.monotonic() - start
                    if (
                        course is not None
                        and step < len(course)
                        and elapsed >= course[step]["at_s"]
                    ):
                        seg = course[step]
                        send(
                            database=seg.get("database", ""),
                            direction_rad=math.radians(seg["direction_deg"]),
                            speed_mps=seg["speed_mps"],
                        )
                        step += 1
                    if state["frames"] % 3 == 0:
                        live.update(_view(state))
                    if quit_event.is_set() or (duration_s is not None and elapsed >= duration_s):
                        break
        except grpc.aio.AioRpcError as exc:
            raise _fail(f"{exc.code().name}: {exc.details()}") from None
        finally:
            call.cancel()
            if restore:
                restore()
    f = state.get("frame")
    return {
        "frames": state["frames"],
        "retrievals": state["retrievals"],
        "respawns": state["respawns"],
        "mode": state.get("mode"),
        "final_position_m": list(f.root_position_m) if f else None,
        "final_database": f.reference.database if f else None,
    }


def _on_key(key: str, keys: dict, dbs: list[str], send, quit_event: asyncio.Event) -> None:
    if key in ("q", "\x03"):
        quit_event.set()
    elif key in KEY_DIRECTIONS:
        keys["dir"] = KEY_DIRECTIONS[key]
        send(direction_rad=keys["dir"], speed_mps=keys["speed"])
    elif key in ("+", "="):
        keys["speed"] = min(keys["speed"] + 0.5, 4.0)
        send(direction_rad=keys["dir"], speed_mps=keys["speed"])
    elif key == "-":
        keys["speed"] = max(keys["speed"] - 0.5, 0.0)
        send(direction_rad=keys["dir"], speed_mps=keys["speed"])
    elif key == " ":
        send(direction_rad=keys["dir"], speed_mps=0.0)
    elif key == "p":
        side = keys["dir"] + math.pi / 2
        send(impulse_mps=(1.5 * math.cos(side), 1.5 * math.sin(side), 0.0))
    elif key.isdigit() and 1 <= int(key) <= len(dbs):
        send(database=dbs[int(key) - 1])


def _keyboard(loop, on_key):
    """Read keys from the terminal without echo (cbreak); returns a function that restores it."""
    import termios
    import tty

    fd = sys.stdin.fileno()
    if not os.isatty(fd):
        raise _fail("keyboard driving needs a terminal; use --course for a scripted course")
    saved = termios.tcgetattr(fd)
    tty.setcbreak(fd)

    def readable():
        data = os.read(fd, 16).decode(errors="ignore")
        i = 0
        while i < len(data):
            if data[i] == "\x1b" and data[i : i + 3] in KEY_DIRECTIONS:
                on_key(data[i : i + 3])
                i += 3
            else:
                on_key(data[i].lower())
                i += 1

    loop.add_reader(fd, readable)

    def restore():
        loop.remove_reader(fd)
        termios.tcsetattr(fd, termios.TCSADRAIN, saved)

    return restore


@app.command("drive")
def drive(
    address: Annotated[str, typer.Option(help="controller host:port")] = "127.0.0.1:50052",
    database: Annotated[str, typer.Option(help="database to start with")] = "locomotion",
    course: Annotated[
        str | None,
        typer.Option(help="a scripted goal course instead of the keyboard: 'demo' or a YAML file"),
    ] = None,
    duration_s: Annotated[float | None, typer.Option(help="stop after this many seconds")] = None,
) -> None:
    """Steer a character from the keyboard (or a scripted course) and watch it live."""
    segments = _course(course) if course else None
    if segments is not None and duration_s is None:
        duration_s = float(segments[-1]["at_s"]) + 4.0
    summary = asyncio.run(_drive(address, database, segments, duration_s, course))
    typer.echo("\n" + json.dumps(summary))


# --- racon bench sim / serve ------------------------------------------------------------------


def _bench_sim(
    slots: Annotated[int, typer.Option(help="characters")] = 256,
    rounds: Annotated[int, typer.Option(help="alternating rounds")] = 6,
    steps: Annotated[int, typer.Option(help="control steps per round")] = 60,
    # Two, as training steps its environments (TrainConfig.torch_threads): ahead of one in
    # six pairs of runs of 2026-12-22, by 3.5 points of the ratio (docs/controller.md).
    torch_threads: Annotated[int, typer.Option(min=1, help="policy inference threads")] = 2,
    out: Annotated[Path, typer.Option(help="JSON summary")] = RESULTS / "sim_throughput.json",
) -> None:
    """Simulation with policy inference as a ratio to raw MuJoCo stepping (same run)."""
    from racon.serving.bench import bench_sim, write

    result = bench_sim(slots=slots, rounds=rounds, steps=steps, torch_threads=torch_threads)
    write(result, out)
    typer.echo(json.dumps(result, indent=1))


def _bench_serve(
    streams: Annotated[int, typer.Option(help="concurrent Drive streams")] = 100,
    seconds: Annotated[float, typer.Option(help="measured seconds")] = 20.0,
    checkpoint: Annotated[Path | None, typer.Option(help="serve in physics mode with it")] = None,
    step_lead: Annotated[
        bool, typer.Option(help="the controller starts steps early (its STEP_LEAD setting)")
    ] = True,
    sim_process: Annotated[
        bool,
        typer.Option(
            "--sim-process/--in-process",
            help="the characters step in a process of their own (SIM_PROCESS, the default)",
        ),
    ] = True,
    out: Annotated[Path, typer.Option(help="JSON summary")] = RESULTS / "serve.json",
) -> None:
    """N streams at 30 Hz: on-time share next to a bare 30 Hz loop; goal-to-frame latency."""
    from racon.serving.bench import bench_serve, write

    result = bench_serve(
        streams=streams,
        seconds=seconds,
        checkpoint=str(checkpoint) if checkpoint else None,
        step_lead=step_lead,
        sim_process=sim_process,
    )
    write(result, out)
    typer.echo(json.dumps(result, indent=1))


def mount(parent: typer.Typer) -> None:
    parent.add_typer(controller_app, name="controller")
    bench = _group(parent, "bench", "Benchmarks: JSON summaries in benchmarks/results.")
    bench.command("sim")(_bench_sim)
    bench.command("serve")(_bench_serve)


mount(app)
