"""`racon trainer serve | worker | status`: distributed training over gRPC.

Mounted on the main command line by one import at the end of ``racon.cli``. Heavy imports
(torch, MuJoCo, gRPC) happen inside the commands.
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import socket
import threading
from pathlib import Path
from typing import Annotated

import typer
from pydantic import ValidationError
from rich.console import Console

from racon.cli import app

console = Console(stderr=True)
trainer_app = typer.Typer(
    help="The trainer service: rollout workers, PPO updates, published policy versions.",
    no_args_is_help=True,
)
app.add_typer(trainer_app, name="trainer")

DEFAULT_TARGET = os.environ.get("RACON_TRAINER_TARGET", "127.0.0.1:50061")


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code=2)


def _given(**kwargs) -> dict:
    return {k: v for k, v in kwargs.items() if v is not None}


@trainer_app.command("serve")
def serve(
    config: Annotated[Path, typer.Argument(help="training config (YAML)")],
    overrides: Annotated[
        list[str] | None, typer.Option("--set", help="key.sub=value overrides")
    ] = None,
    host: Annotated[str | None, typer.Option(help="bind address")] = None,
    port: Annotated[int | None, typer.Option(help="gRPC port (0: any free port)")] = None,
    port_file: Annotated[Path | None, typer.Option(help="write the bound port here")] = None,
    run_dir: Annotated[Path | None, typer.Option(help="run folder (default: out_dir/name)")] = None,
    resume: Annotated[
        bool | None, typer.Option("--resume", help="continue from the last checkpoint")
    ] = None,
    redis: Annotated[str | None, typer.Option(help="Redis URL: publish policy versions")] = None,
    rollout_deadline_s: Annotated[
        float | None, typer.Option(help="seconds a worker has for one rollout")
    ] = None,
    idle_timeout_s: Annotated[
        float | None, typer.Option(help="seconds a silent idle worker is kept")
    ] = None,
    max_staleness: Annotated[
        int | None, typer.Option(help="versions a rollout may lag (0: on-policy)")
    ] = None,
    min_rollouts: Annotated[int | None, typer.Option(help="rollouts an update needs")] = None,
    metrics_port: Annotated[int | None, typer.Option(help="Prometheus /metrics port")] = None,
) -> None:
    """Own the learner and serve rollout workers until the config's iterations are reached."""
    from racon.distributed.learner import check_distributed
    from racon.distributed.server import TrainerProcess
    from racon.distributed.settings import TrainerSettings
    from racon.rl.train import load_train_config
    from racon.runtime.logs import setup_logging

    try:
        settings = TrainerSettings(
            **_given(
                host=host,
                port=port,
                port_file=port_file,
                run_dir=run_dir,
                resume=resume,
                redis_url=redis,
                rollout_deadline_s=rollout_deadline_s,
                idle_timeout_s=idle_timeout_s,
                max_staleness=max_staleness,
                min_rollouts=min_rollouts,
                metrics_port=metrics_port,
            )
        )
    except ValidationError as exc:
        raise _fail(f"invalid settings: {exc}") from exc
    try:
        cfg = load_train_config(config, overrides or [])
        check_distributed(cfg)
    except (OSError, ValueError, TypeError) as exc:
        raise _fail(str(exc)) from exc
    setup_logging(settings.log_level)
    bar = None
    if console.is_terminal:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
        )

        bar = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TextColumn("{task.fields[info]}"),
            console=console,
        )
        task = bar.add_task(f"training {cfg.name}", total=cfg.iterations, info="")

    def on_update(version: int, stats: dict) -> None:
        if bar is not None:
            info = (
                f"{stats['perf/e2e_samples_per_s']:.0f} samples/s  "
                f"{stats['perf/workers']:.0f} workers  goal {stats['reward/goal']:.2f}"
            )
            bar.update(task, completed=version, info=info)

    process = TrainerProcess(cfg, settings, on_update=on_update)
    try:
        if bar is not None:
            bar.start()
        asyncio.run(process.serve_forever())
    except (OSError, RuntimeError) as exc:
        raise _fail(str(exc)) from exc
    except KeyboardInterrupt:
        pass
    finally:
        if bar is not None:
            bar.stop()


@trainer_app.command("worker")
def worker(
    trainer: Annotated[str | None, typer.Option(help="the trainer's gRPC address")] = None,
    num_envs: Annotated[int | None, typer.Option(help="environments (0: the config's)")] = None,
    retriever: Annotated[
        str | None, typer.Option(help="retriever service gRPC address (unset: in process)")
    ] = None,
    name: Annotated[str | None, typer.Option(help="name shown in status")] = None,
    torch_threads: Annotated[int | None, typer.Option(help="inference threads")] = None,
    env_threads: Annotated[int | None, typer.Option(help="MuJoCo threads")] = None,
) -> None:
    """Collect rollouts for a trainer until it finishes (settings: RACON_WORKER_*)."""
    from racon.distributed.client import TrainerClient
    from racon.distributed.errors import BadRequest, TrainerFull
    from racon.distributed.settings import WorkerSettings
    from racon.distributed.worker import RolloutWorker, TrainerLost, remote_retriever
    from racon.retrieval.retriever import local_retriever
    from racon.runtime.logs import setup_logging

    try:
        s = WorkerSettings(
            **_given(
                trainer=trainer,
                num_envs=num_envs,
                retriever=retriever,
                name=name,
                torch_threads=torch_threads,
                env_threads=env_threads,
            )
        )
    except ValidationError as exc:
        raise _fail(f"invalid settings: {exc}") from exc
    setup_logging(s.log_level)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    client = TrainerClient(
        s.trainer, timeout_s=s.call_deadline_s, submit_timeout_s=s.submit_deadline_s
    )
    w = RolloutWorker(
        client,
        name=s.name or f"{socket.gethostname()}:{os.getpid()}",
        num_envs=s.num_envs,
        make_retriever=remote_retriever(s.retriever) if s.retriever else local_retriever,
        torch_threads=s.torch_threads,
        env_threads=s.env_threads,
        wait_s=s.wait_s,
        connect_timeout_s=s.connect_timeout_s,
        stop=stop,
    )
    try:
        report = w.run()
    except TrainerLost as exc:
        console.print(f"[red]error:[/red] {exc}")
        raise typer.Exit(code=1) from exc
    except (TrainerFull, BadRequest) as exc:
        raise _fail(f"the trainer refused this worker: {exc}") from exc
    finally:
        client.close()
    console.print(
        f"worker done: {report.rollouts} rollouts ({report.accepted} accepted, "
        f"{report.discarded} discarded, {report.rejected} refused), {report.samples} samples, "
        f"{report.registrations} registration(s)"
    )


@trainer_app.command("status")
def status(
    trainer: Annotated[str, typer.Option(help="the trainer's gRPC address")] = DEFAULT_TARGET,
    as_json: Annotated[bool, typer.Option("--json", help="print the status as JSON")] = False,
    timeout_s: Annotated[float, typer.Option(help="deadline of the call")] = 5.0,
) -> None:
    """Iteration, samples, samples/s, the last metrics and the workers of a running trainer."""
    from racon.distributed.client import TrainerClient
    from racon.distributed.errors import TrainerUnavailable

    try:
        with TrainerClient(trainer, timeout_s=timeout_s) as client:
            st = client.status()
    except TrainerUnavailable as exc:
        raise _fail(str(exc)) from exc
    if as_json:
        typer.echo(json.dumps(st, indent=1))
        return
    from rich.console import Console as Out
    from rich.table import Table

    out = Out()
    out.print(
        f"[bold]{st['run_name']}[/bold]  {st['state']}  iteration {st['iteration']}/"
        f"{st['target_iterations']}  policy v{st['policy_version']}  "
        f"samples {st['samples']:,}  {st['samples_per_s']:.0f} samples/s "
        f"(mean {st['mean_samples_per_s']:.0f})  max staleness {st['max_staleness']}"
    )
    out.print(
        f"rollouts: {st['rollouts_accepted_total']} accepted, "
        f"{st['rollouts_discarded_total']} discarded, {st['rollouts_rejected_total']} refused; "
        f"workers: {st['workers_joined_total']} joined, {st['workers_dropped_total']} dropped"
    )
    if st["checkpoint_path"] or st["redis_key"]:
        out.print(f"checkpoint {st['checkpoint_path'] or '-'}  redis {st['redis_key'] or '-'}")
    table = Table("worker", "name", "state", "envs", "version", "accepted", "samples", "seen")
    for w in st["workers"]:
        table.add_row(
            w["worker_id"],
            w["name"],
            w["state"]
            + (f" ({w['deadline_in_s']:.0f} s left)" if w["state"] == "collecting" else ""),
            str(w["num_envs"]),
            f"v{w['policy_version']}" if w["policy_version"] >= 0 else "-",
            str(w["rollouts_accepted"]),
            f"{w['samples']:,}",
            f"{w['last_seen_s_ago']:.1f} s ago",
        )
    out.print(table)
    metrics = st["metrics"]
    shown = ("reward/goal", "reward/prior", "ctrl/reward", "retr/reward", "episode/length_s",
             "disc_accuracy", "ctrl/kl")  # fmt: skip
    keys = [k for k in shown if k in metrics]
    if keys:
        out.print("last update: " + "  ".join(f"{k} {metrics[k]:.3f}" for k in keys))
    for line in st["events"][-5:]:
        out.print(f"  {line}")
