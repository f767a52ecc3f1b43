"""The `racon` command line."""

from __future__ import annotations

import json
import signal
from collections.abc import Iterable
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from racon.cli_retriever import app as retriever_cli
from racon.database import registry
from racon.database.build import build_database, config_from_files, load_config
from racon.database.clipdb import DatabaseError
from racon.database.summary import summarize
from racon.motion.errors import MotionFormatError

app = typer.Typer(
    help="RACon motion service: retrieval-augmented physics character control.",
    no_args_is_help=True,
)
db_app = typer.Typer(help="Clip databases: build, list, inspect.", no_args_is_help=True)
app.add_typer(db_app, name="db")
app.add_typer(retriever_cli)  # racon retriever ..., racon bench retrieval
console = Console(stderr=True)

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs" / "databases"


def _progress(items: Iterable, total: int, label: str):
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    ) as bar:
        task = bar.add_task(label, total=total)
        for item in items:
            yield item
            bar.advance(task)


def _fail(message: str) -> typer.Exit:
    console.print(f"[red]error:[/red] {message}")
    return typer.Exit(code=2)


@db_app.command("build")
def db_build(
    inputs: Annotated[
        list[Path] | None, typer.Argument(help="a config (.yaml) or motion files")
    ] = None,
    name: Annotated[str | None, typer.Option(help="database name (for motion files)")] = None,
    fmt: Annotated[
        str | None, typer.Option("--format", help="deepmimic, cmu_amp, bvh, amass")
    ] = None,
    skeleton: Annotated[str | None, typer.Option(help="BVH skeleton mapping name or file")] = None,
    licence: Annotated[str, typer.Option(help="licence key recorded in the manifest")] = "user",
    stride: Annotated[int, typer.Option(min=1, help="frames between clip starts")] = 5,
    mirror: Annotated[bool, typer.Option(help="add mirrored copies")] = True,
    out: Annotated[Path | None, typer.Option(help="folder to write databases into")] = None,
    defaults: Annotated[
        bool, typer.Option("--defaults", help="build every config in configs/databases")
    ] = False,
) -> None:
    """Build databases from configs or from motion files."""
    config_paths = []
    if defaults:
        config_paths += [
            (p, str(p.relative_to(CONFIG_DIR.parents[1])))
            for p in sorted(CONFIG_DIR.glob("*.yaml"))
        ]
    files = [p for p in inputs or [] if p.suffix not in (".yaml", ".yml")]
    config_paths += [(p, str(p)) for p in inputs or [] if p.suffix in (".yaml", ".yml")]
    try:
        configs = [(load_config(p), shown) for p, shown in config_paths]
    except DatabaseError as exc:  # an unreadable or invalid config: nothing is built
        raise _fail(str(exc)) from exc
    if files:
        if not name:
            raise _fail("building from motion files needs --name")
        missing = [str(f) for f in files if not f.exists()]
        if missing:
            raise _fail(f"no such file: {', '.join(missing)}")
        configs.append(
            (config_from_files(name, files, fmt, skeleton, licence, stride, mirror), None)
        )
    if not configs:
        raise _fail("give a config, motion files, or --defaults")
    for config, path in configs:
        try:
            db = build_database(config, progress=_progress, config_path=path)
        except FileNotFoundError as exc:
            if config.sources and all(s.root.startswith("shared:") for s in config.sources):
                console.print(f"[yellow]skipped[/yellow] {config.name}: {exc}")
                continue
            raise _fail(f"{config.name}: {exc}") from exc
        except (MotionFormatError, DatabaseError) as exc:
            raise _fail(str(exc)) from exc
        target_dir = out or (
            registry.cache_dir() / "databases" if _is_restricted(db) else registry.default_dir()
        )
        folder = db.save(target_dir / config.name)
        console.print(
            f"[green]built[/green] {config.name}: {db.num_clips} clips, "
            f"{db.manifest['duration_s']} s -> {folder}"
        )


def _is_restricted(db) -> bool:
    """Databases with non-commercial data never go into the repository's data folder."""
    return any(not lic.get("commercial_use", True) for lic in db.manifest["licences"].values())


@db_app.command("list")
def db_list() -> None:
    """List the databases on the search path."""
    table = Table("name", "clips", "duration (s)", "speed (m/s)", "licences", "path")
    for folder in registry.list_databases():
        try:
            s = summarize(registry.load(str(folder)))
        except DatabaseError as exc:
            table.add_row(folder.name, "-", "-", "-", "-", f"unreadable: {exc}")
            continue
        table.add_row(
            s["name"],
            str(s["clips"]),
            f"{s['duration_s']:.0f}",
            f"{s['speed_mps']['min']:.1f}-{s['speed_mps']['max']:.1f}",
            ", ".join(s["licences"]),
            str(folder),
        )
    Console().print(table)


@db_app.command("inspect")
def db_inspect(
    name: str,
    as_json: Annotated[bool, typer.Option("--json", help="machine-readable output")] = False,
) -> None:
    """Counts, duration, speed and turning histograms of one database."""
    try:
        s = summarize(registry.load(name))
    except DatabaseError as exc:
        raise _fail(str(exc)) from exc
    if as_json:
        typer.echo(json.dumps(s, indent=1))
        return
    out = Console()
    out.print(f"[bold]{s['name']}[/bold]: {s['description']}")
    out.print(
        f"{s['clips']} clips of {s['clip_frames']} frames (stride {s['stride']}) from "
        f"{s['motions']} motions, {s['duration_s']:.0f} s at {s['fps']:.0f} fps; "
        f"layout {s['feature_layout']} ({s['feature_width']} wide)"
    )
    derived = ", ".join(s["derived_by_project"]) or "none"
    out.print(f"licences: {', '.join(s['licences'])}; derived: {derived}")
    for label, key, unit in (
        ("speed", "speed_mps", "m/s"),
        ("turn per clip", "turn_deg_per_clip", "deg"),
    ):
        table = Table(f"{label} ({unit})", "clips", "")
        hist = s[key]["histogram"]
        top = max(h["clips"] for h in hist) or 1
        for h in hist:
            table.add_row(
                f"{h['from']:g} .. {h['to']:g}", str(h["clips"]), "#" * round(30 * h["clips"] / top)
            )
        out.print(table)


def _interrupt(signum, frame) -> None:
    raise KeyboardInterrupt


@app.command("train")
def train(
    config: Annotated[Path | None, typer.Argument(help="training config (YAML)")] = None,
    overrides: Annotated[
        list[str] | None, typer.Option("--set", help="key.sub=value overrides")
    ] = None,
    resume: Annotated[bool, typer.Option(help="continue from the run's last checkpoint")] = False,
    resume_from: Annotated[
        Path | None, typer.Option(help="continue from this checkpoint (e.g. a committed one)")
    ] = None,
    run_dir: Annotated[Path | None, typer.Option(help="run folder (default: out_dir/name)")] = None,
) -> None:
    """Train both policies and the discriminator (PPO, end to end) in this process."""
    from racon.rl.train import MetricsLog, Trainer, load_train_config

    try:
        cfg = load_train_config(config, overrides or [])
    except (OSError, ValueError, TypeError) as exc:
        raise _fail(f"bad training config: {exc}") from exc
    trainer = Trainer(cfg, run_dir)
    last = trainer.run_dir / "last.safetensors"
    if resume_from is not None:
        if not resume_from.is_file():
            raise _fail(f"no checkpoint at {resume_from}")
        last = resume_from
    if (resume or resume_from is not None) and last.exists():
        trainer.load(last)
        console.print(f"resumed from {last} at iteration {trainer.iteration}")
    log = MetricsLog(trainer.run_dir)
    # A run started in the background ignores SIGINT; SIGTERM saves like Ctrl-C does.
    signal.signal(signal.SIGTERM, _interrupt)
    remaining = range(trainer.iteration, cfg.iterations)
    every = cfg.snapshot_every_s
    next_snapshot = (trainer.wall_s // every + 1) * every if every else None
    with Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("{task.fields[info]}"),
        console=console,
    ) as bar:
        task = bar.add_task(
            f"training {cfg.name}", total=cfg.iterations, completed=trainer.iteration, info=""
        )
        try:
            for _ in remaining:
                stats = trainer.iterate()
                log.write(trainer.iteration, trainer.samples, trainer.wall_s, stats)
                info = (
                    f"{stats['perf/samples_per_s']:.0f} samples/s  "
                    f"ep {stats['episode/length_s']:.1f}s  "
                    f"goal {stats['reward/goal']:.2f}  disc {stats['disc_accuracy']:.2f}"
                )
                bar.update(task, advance=1, info=info)
                if trainer.iteration % cfg.checkpoint_every == 0:
                    trainer.save()
                if next_snapshot is not None and trainer.wall_s >= next_snapshot:
                    trainer.snapshot()
                    next_snapshot = (trainer.wall_s // every + 1) * every
                if cfg.max_wall_s is not None and trainer.wall_s >= cfg.max_wall_s:
                    console.print(f"training time budget of {cfg.max_wall_s:g} s reached")
                    break
        except KeyboardInterrupt:
            # Ctrl-C or SIGTERM saves before stopping; an update cut short mid-way is kept
            # as it stands (the counters say the last finished iteration).
            console.print("interrupted: saving the current weights")
        trainer.save()
    console.print(f"done: {trainer.samples} samples in {trainer.wall_s:.0f} s -> {trainer.run_dir}")


@app.command("graft")
def graft_cmd(
    base: Annotated[Path, typer.Argument(help="checkpoint whose policies are kept")],
    donor: Annotated[Path, typer.Argument(help="checkpoint whose controller becomes the expert")],
    database: Annotated[
        str, typer.Option(help="database whose references the donor's controller plays")
    ],
    out: Annotated[Path, typer.Option(help="where to write the grafted checkpoint")],
    donor_from_base: Annotated[
        bool,
        typer.Option(
            help="the donor was trained on from the base, so its training time already holds "
            "the base's (else the graft counts both runs' time)"
        ),
    ] = False,
) -> None:
    """Write BASE with DONOR's controller as the expert for one database's references."""
    from racon.rl.graft import graft

    if out.resolve() in (base.resolve(), donor.resolve()):
        raise _fail(f"--out {out} would overwrite an input checkpoint; name a new file")
    parts = [_read_checkpoint(path) for path in (base, donor)]
    try:
        tensors, meta = graft(parts[0], parts[1], database, donor_from_base)
    except (KeyError, ValueError, json.JSONDecodeError) as exc:
        raise _fail(f"cannot graft {donor} onto {base}: {exc}") from exc
    _write_checkpoint(out, tensors, meta)
    console.print(
        f"wrote {out}: {base.name} with {donor.name}'s controller for {database} "
        f"({float(meta['wall_s']):.0f} s of training counted)"
    )


@app.command("retune")
def retune_cmd(
    checkpoint: Annotated[Path, typer.Argument(help="a checkpoint written by racon train")],
    query_speed_gain: Annotated[
        list[str],
        typer.Option(
            help="DATABASE=GAIN: that database's queries ask for the goal speed plus GAIN "
            "times the character's shortfall from it (repeat for more databases; the others "
            "ask for the goal, as the paper's do)"
        ),
    ],
    out: Annotated[Path, typer.Option(help="where to write the retuned checkpoint")],
) -> None:
    """Write CHECKPOINT with other serving settings; its weights and training counters stay."""
    from racon.rl.retune import retune

    if out.resolve() == checkpoint.resolve():
        raise _fail(f"--out {out} would overwrite the input checkpoint; name a new file")
    gains = {}
    for item in query_speed_gain:
        name, sep, value = item.partition("=")
        try:
            gains[name] = float(value)
        except ValueError:
            sep = ""
        if not sep or not name:
            raise _fail(f"--query-speed-gain {item!r}: expected DATABASE=GAIN, e.g. locomotion=1")
    tensors, meta = _read_checkpoint(checkpoint)
    try:
        meta = retune(meta, {"query_speed_gain_by_database": gains})
    except (ValueError, json.JSONDecodeError) as exc:
        raise _fail(f"cannot retune {checkpoint}: {exc}") from exc
    _write_checkpoint(out, tensors, meta)
    console.print(f"wrote {out}: {checkpoint.name} with query speed gains {gains}")


def _read_checkpoint(path: Path) -> tuple[dict, dict[str, str]]:
    """A checkpoint's tensors and safetensors metadata; a clear error if unreadable."""
    from safetensors import SafetensorError, safe_open
    from safetensors.torch import load_file

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = f.metadata() or {}
        return load_file(str(path)), meta
    except (SafetensorError, OSError) as exc:
        raise _fail(f"{path}: not a readable checkpoint ({exc})") from exc


def _write_checkpoint(out: Path, tensors: dict, meta: dict[str, str]) -> None:
    from safetensors.torch import save_file

    out.parent.mkdir(parents=True, exist_ok=True)
    # Written beside and moved into place, so a failed write leaves no half file at OUT.
    tmp = out.with_name(out.name + ".tmp")
    save_file(tensors, str(tmp), metadata=meta)
    tmp.replace(out)


@app.command("eval")
def evaluate_cmd(
    checkpoint: Annotated[Path, typer.Argument(help="a checkpoint written by racon train")],
    course: Annotated[
        str, typer.Option(help="goal course: speed_steps, reversals, speed_hold or database_switch")
    ] = "speed_steps",
    episodes: Annotated[int, typer.Option(min=1)] = 50,
    seconds: Annotated[float, typer.Option(min=1.0)] = 20.0,
    database: Annotated[
        list[str] | None,
        typer.Option(
            help="database(s) to drive with, in course order "
            "(default: locomotion; database_switch: locomotion, cartwheel)"
        ),
    ] = None,
    encoder: Annotated[
        Path | None, typer.Option(help="motion encoder for FID and MModality")
    ] = None,
    seed: Annotated[int, typer.Option()] = 0,
    plug_in: Annotated[
        list[str] | None,
        typer.Option(
            "--plug-in",
            help="run through the services instead: start a retriever and a controller "
            "without this database, register it with POST /databases, drive the course "
            "over gRPC (repeatable; every other course database is preloaded)",
        ),
    ] = None,
    retrieve_flag: Annotated[
        str,
        typer.Option(
            help="sample: draw the retrieve flag with the policy's probability, as in "
            "training and serving; mode: retrieve where p > 0.5 (evaluations before "
            "session 13; in process only)"
        ),
    ] = "sample",
    start: Annotated[
        str,
        typer.Option(
            help="frame: every episode starts on a random frame turned to a random heading "
            "(reference state initialisation, as in training); clip: on a random clip's "
            "first frame facing the first goal; matched: as the controller service starts a "
            "session, facing the first goal on a clip whose first frame moves as it asks "
            "(clip and frame in process only; --plug-in always starts matched)"
        ),
    ] = "frame",
    out: Annotated[Path | None, typer.Option(help="write the JSON result here")] = None,
) -> None:
    """Run a trained policy on a scripted goal course: TRate, Len, MVE, FID and MModality
    as JSON (FID also per segment of a database-switch course)."""
    from racon.eval import encoder as motion_encoder
    from racon.eval.courses import database_switch, reversals, speed_hold, speed_steps
    from racon.eval.run import STARTS, evaluate, score
    from racon.rl.checkpoint import FLAG_RULES, load_policy

    courses = {
        "speed_steps": speed_steps,
        "reversals": reversals,
        "speed_hold": speed_hold,
        "database_switch": database_switch,
    }
    if course not in courses:
        raise _fail(f"unknown course '{course}' (known: {', '.join(courses)})")
    if retrieve_flag not in FLAG_RULES:
        raise _fail(f"unknown --retrieve-flag '{retrieve_flag}' (known: {', '.join(FLAG_RULES)})")
    if plug_in and retrieve_flag != "sample":
        raise _fail("--plug-in runs through the controller service, which draws the flag")
    if start not in STARTS:
        raise _fail(f"unknown --start '{start}' (known: {', '.join(STARTS)})")
    if plug_in:
        start = "matched"  # a session through the service starts on a matched clip
    names = tuple(
        database or (["locomotion", "cartwheel"] if course == "database_switch" else ["locomotion"])
    )
    if course == "database_switch" and len(names) < 2:
        raise _fail("the database_switch course needs two databases (--database A --database B)")
    plugged = tuple(plug_in or ())
    if set(plugged) - set(names):
        raise _fail(f"--plug-in names a database the course does not use: {', '.join(plugged)}")
    if names[0] in plugged:
        raise _fail(f"the course starts on '{names[0]}': it must be preloaded, not plugged in")
    try:
        for name in names:
            registry.find(name)
    except DatabaseError as exc:
        raise _fail(str(exc)) from exc
    if encoder is None and motion_encoder.DEFAULT_PATH.is_file():
        encoder = motion_encoder.DEFAULT_PATH
    try:
        policy = load_policy(checkpoint)
        if encoder is not None:
            motion_encoder.load_encoder(encoder)
    except (OSError, ValueError) as exc:
        raise _fail(str(exc)) from exc
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console
    ) as bar:
        task = bar.add_task(f"{course}: simulated steps", total=round(seconds * 30))
        goals = courses[course](episodes, seconds=seconds, seed=seed)
        progress = lambda done, _: bar.update(task, completed=done)  # noqa: E731
        if plugged:
            from racon.eval.remote import RemoteEvalError
            from racon.eval.services import run_plugged

            try:
                rec, served, done = run_plugged(checkpoint, goals, names, plugged, progress)
            except (RemoteEvalError, OSError, RuntimeError) as exc:
                raise _fail(str(exc)) from exc
            dbs = {n: registry.load(n) for n in names}
            result = score(rec, served, dbs, seed=seed, encoder_path=encoder)
            result["through_services"] = {"plugged_in": [p.as_dict() for p in done]}
        else:
            result = evaluate(
                policy,
                goals,
                names,
                seed=seed,
                encoder_path=encoder,
                progress=progress,
                flag=retrieve_flag,
                start=start,
            )
    result.update(
        {
            "checkpoint": str(checkpoint),
            "policy_version": policy.version,
            "trained": policy.trained,
            "course": course,
            "databases": list(names),
            "seed": seed,
            "retrieve_flag": retrieve_flag,
            "start": start,
        }
    )
    text = json.dumps(result, indent=1)
    if out:
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text + "\n")
    typer.echo(text)


@app.command("encoder")
def encoder_cmd(
    out: Annotated[
        Path | None,
        typer.Option(help="where to write the weights (default: the committed encoder's file)"),
    ] = None,
    database: Annotated[list[str] | None, typer.Option(help="real databases to learn from")] = None,
    epochs: Annotated[int, typer.Option(min=1)] = 30,
    seed: Annotated[int, typer.Option()] = 0,
) -> None:
    """Train the motion encoder that FID and MModality embed windows with (real data only)."""
    import torch

    from racon.eval.encoder import DEFAULT_PATH, save_encoder, train_encoder

    names = database or ["locomotion", "cartwheel", "zombie"]
    try:
        dbs = {n: registry.load(n) for n in names}
    except (OSError, DatabaseError) as exc:
        raise _fail(str(exc)) from exc
    torch.set_num_threads(1)  # a small MLP: one thread is as fast and leaves a core free
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console
    ) as bar:
        task = bar.add_task("training the motion encoder", total=epochs)
        trained = train_encoder(
            dbs, epochs=epochs, seed=seed, progress=lambda done, _: bar.update(task, completed=done)
        )
    out = out or DEFAULT_PATH
    save_encoder(trained, out)
    typer.echo(json.dumps({"out": str(out), "databases": names, **trained.info}, indent=1))


@app.command("report")
def report_cmd(
    results: Annotated[Path, typer.Option(help="results folder")] = Path("results"),
    out: Annotated[Path, typer.Option(help="the page to write")] = Path("docs/results.md"),
) -> None:
    """docs/results.md and its plots from the committed result files (racon eval's JSON)."""
    from racon.eval.report import build

    if not (results / "methods.yaml").is_file():
        raise _fail(f"no {results / 'methods.yaml'}: nothing to report")
    try:
        page = build(results, out, Path.cwd())
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise _fail(f"cannot build the report: {exc}") from exc
    typer.echo(f"wrote {page}")


@app.command("film")
def film_cmd(
    checkpoint: Annotated[Path, typer.Argument(help="a checkpoint written by racon train")],
    database: Annotated[
        list[str] | None, typer.Option(help="databases in the order the course switches them")
    ] = None,
    seconds: Annotated[float, typer.Option(min=3.0)] = 18.0,
    episodes: Annotated[int, typer.Option(min=1, help="episodes run; the longest is filmed")] = 8,
    seed: Annotated[int, typer.Option()] = 0,
    out: Annotated[Path, typer.Option(help="PNG to write")] = Path("docs/img/film_switch.png"),
) -> None:
    """A film strip: the simulated character beside its retrieved reference while the
    database switches (offscreen MuJoCo rendering; set MUJOCO_GL=egl without a display)."""
    from racon.eval.courses import database_switch
    from racon.eval.film import moments, render_strip
    from racon.eval.run import run_course
    from racon.rl.checkpoint import load_policy

    names = tuple(database or ["locomotion", "cartwheel", "zombie"])
    try:
        for name in names:
            registry.find(name)
        policy = load_policy(checkpoint)
    except (OSError, ValueError, DatabaseError) as exc:
        raise _fail(str(exc)) from exc
    course = database_switch(episodes, seconds=seconds, seed=seed, order=tuple(range(len(names))))
    with Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), console=console
    ) as bar:
        task = bar.add_task("simulated steps", total=course.speed.shape[0])
        rec, _ = run_course(
            policy, course, names, seed, lambda done, _: bar.update(task, completed=done)
        )
    e = int(rec.lengths.argmax())
    steps = moments(course.database[:, e], rec.alive[:, e])
    labels = [f"{names[course.database[t, e]]}  {t / 30:.1f} s" for t in steps]
    try:
        render_strip(rec.qpos[:, e], rec.ref_qpos[:, e], steps, labels, out)
    except Exception as exc:  # no OpenGL context: say how to get one
        raise _fail(f"offscreen rendering failed ({exc}); try MUJOCO_GL=egl") from exc
    fell = "survived" if rec.fell_at[e] < 0 else f"fell at {rec.fell_at[e] / 30:.1f} s"
    typer.echo(f"wrote {out} (episode {e}: {fell})")


# Sub-command modules register themselves on ``app`` when imported; they import ``app``
# from here, so they come last.
from racon import (  # noqa: E402
    cli_clients,  # noqa: F401  (racon view, replay, record, gamepad, loadgen)
    cli_controller,  # noqa: F401  (racon controller, up, drive, bench sim|serve)
    cli_trainer,  # noqa: F401  (racon trainer serve|worker|status)
)
