"""The deployment files, checked offline (there is no Docker engine or cluster here).

- docker-compose.yml against the compose specification's JSON schema (the copy that the
  check-jsonschema package ships), and against the code: every RACON_* variable is a setting
  the service's command reads and its value parses, every port and address is the one the
  service listens on, every command is a real `racon` command, every service has a health
  check and starts after what it needs is healthy;
- services/*/Dockerfile: multi-stage, base images pinned by tag and digest, a non-root user,
  a health check, the CPU build of torch 2.13.0, ENV/EXPOSE/CMD matching the code, COPY
  sources present and not excluded by the build's ignore file (Docker's matching rules);
  the viewer's bundle built by its node stage is the folder the gateway serves;
- the shipped model: the controller image holds models/racon/last.safetensors and compose
  and Kubernetes serve that file by default;
- deploy/k8s/*.yaml against the Kubernetes JSON schemas (kubernetes-validate, strict: no
  unknown fields), and the same checks against the code as for compose;
- the viewer's health checks (Dockerfile, compose, Kubernetes) run against a real gateway;
- the controllers follow the retrievers' store (the same Redis URL and prefix, or folder) in
  compose, Kubernetes and `racon up`, and can follow the trainer's published policies;
- the replica plan of `racon up --retrievers N --controllers N` and the health probe.
"""

from __future__ import annotations

import json
import os
import re
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jsonschema
import pytest
import yaml
from pydantic import BaseModel, ValidationError

from racon.api.v1 import controller_pb2, retriever_pb2, trainer_pb2
from racon.cli_deploy import (
    DEFAULT_REDIS_PREFIX,
    ReplicaError,
    ReplicaPlan,
    ReplicaSet,
    probe,
)
from racon.distributed.settings import TrainerSettings, WorkerSettings
from racon.gateway.settings import GatewaySettings
from racon.runtime.grpc_options import balanced_target
from racon.runtime.settings import RetrieverSettings
from racon.serving.settings import ControllerSettings

REPO = Path(__file__).resolve().parents[1]
COMPOSE = REPO / "docker-compose.yml"
K8S = REPO / "deploy" / "k8s"
VIEWER_DOCKERFILE = REPO / "services" / "viewer" / "Dockerfile"
CONTROLLER_DOCKERFILE = REPO / "services" / "controller" / "Dockerfile"
DIGEST = re.compile(r"^[\w./-]+:[\w.-]+@sha256:[0-9a-f]{64}$")
TORCH_CPU = "pip install --index-url https://download.pytorch.org/whl/cpu torch==2.13.0"
# The trained model the project ships (committed by whoever trains it), and a work-in-progress
# run beside it that must stay out of the image.
SHIPPED_MODEL = "models/racon/last.safetensors"
UNSHIPPED_MODEL = "models/racon_experiment/last.safetensors"
GATEWAY_HEALTH = "/healthz"  # GET: 200 once the gateway listens (src/racon/gateway/app.py)
HTTP_URL = re.compile(r"http://([\w.-]+):(\d+|\$\{\w+\})(/[\w/]*)")


def _service(pb, name: str) -> str:
    return pb.DESCRIPTOR.services_by_name[name].full_name


class Role(NamedTuple):
    """What a racon command is, as its deployment files must describe it."""

    settings: type[BaseModel]
    ports: tuple[str, ...]  # the ports it listens on, by setting name
    grpc_health: str | None  # the grpc.health.v1 service it reports (None: none)
    http_health: str | None = None  # or the path it answers GET on
    databases: bool = True  # it reads clip databases (RACON_DB_PATH)


ROLES = {
    ("retriever", "serve"): Role(
        RetrieverSettings, ("grpc_port", "http_port"), _service(retriever_pb2, "RetrieverService")
    ),
    ("controller", "serve"): Role(
        ControllerSettings, ("port", "metrics_port"), _service(controller_pb2, "ControllerService")
    ),
    ("trainer", "serve"): Role(
        TrainerSettings, ("port", "metrics_port"), _service(trainer_pb2, "TrainerService")
    ),
    ("trainer", "worker"): Role(WorkerSettings, (), None),
    ("view",): Role(GatewaySettings, ("port",), None, GATEWAY_HEALTH, databases=False),
}
HEALTH_PORT_FIELD = {
    RetrieverSettings: "grpc_port",
    ControllerSettings: "port",
    TrainerSettings: "port",
    GatewaySettings: "port",
}
OTHER_ENV = {"RACON_DB_PATH"}  # read by racon.database.registry.search_path


def _role(command: list[str]) -> Role:
    assert command[0] == "racon", command
    key = tuple(command[1:3])
    assert key in ROLES, f"not a racon service command: {command}"
    return ROLES[key]


def _env_names(cls: type[BaseModel]) -> dict[str, str]:
    """Environment variable -> field name, as pydantic-settings reads them."""
    prefix = cls.model_config.get("env_prefix", "")
    out = {}
    for name, info in cls.model_fields.items():
        out[f"{prefix}{name}".upper()] = name
        alias = info.validation_alias
        for choice in getattr(alias, "choices", ()) or ():
            if isinstance(choice, str) and choice.isupper():
                out[choice] = name
    return out


def _parse_settings(cls, env: dict[str, str], monkeypatch):
    """The settings the service would build from exactly ``env``."""
    for key in list(os.environ):
        if key.startswith("RACON_"):
            monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    try:
        return cls()
    finally:
        for key in env:
            monkeypatch.delenv(key, raising=False)


def _check_env(cls, env: dict[str, str], monkeypatch, where: str):
    names = _env_names(cls)
    unknown = [k for k in env if k.startswith("RACON_") and k not in names and k not in OTHER_ENV]
    assert not unknown, f"{where}: {unknown} are not settings of {cls.__name__}"
    try:
        return _parse_settings(cls, env, monkeypatch)
    except ValidationError as exc:
        raise AssertionError(f"{where}: the settings do not parse: {exc}") from None


def _click_command(args: list[str]):
    """The click command that `racon ARGS` runs, with ARGS parsed by it."""
    import typer.main

    from racon.cli import app

    cmd = typer.main.get_command(app)
    rest = list(args)
    while rest and hasattr(cmd, "commands") and rest[0] in cmd.commands:
        cmd = cmd.commands[rest.pop(0)]
    assert not hasattr(cmd, "commands"), f"`racon {' '.join(args)}` is not a command"
    ctx = cmd.make_context("racon", rest, resilient_parsing=False)
    return cmd, ctx.params


_VAR = re.compile(r"\$\{(\w+)(?::?-([^}]*))?\}")


def _interpolate(value: str, variables: dict[str, str] | None = None) -> str:
    """Compose's ${VAR:-default}: the defaults, or the values of ``variables`` where set."""
    given = variables or {}
    return _VAR.sub(lambda m: given.get(m.group(1)) or m.group(2) or "", value)


def _host_port(address: str) -> tuple[str, int]:
    address = address.removeprefix("dns:///")
    if "://" in address:
        address = address.split("://", 1)[1].split("/", 1)[0]
    host, _, port = address.rpartition(":")
    return host, int(port)


# --- compose ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


@pytest.fixture(scope="module")
def compose_schema() -> dict:
    from check_jsonschema.builtin_schemas import get_builtin_schema

    return get_builtin_schema("vendor.compose-spec")


def _racon_services(compose) -> dict[str, dict]:
    return {n: s for n, s in compose["services"].items() if s.get("command", [""])[0] == "racon"}


def test_compose_file_follows_the_compose_specification(compose, compose_schema):
    validator = jsonschema.Draft202012Validator(
        compose_schema, format_checker=jsonschema.FormatChecker()
    )
    errors = [f"{e.json_path}: {e.message}" for e in validator.iter_errors(compose)]
    assert errors == []
    # The schema does catch mistakes: a misspelt key is refused.
    broken = yaml.safe_load(COMPOSE.read_text())
    broken["services"]["controller"]["healthcheck"]["intervall"] = "5s"
    assert list(validator.iter_errors(broken))


def test_every_compose_service_has_a_health_check_and_waits_for_healthy_dependencies(compose):
    services = compose["services"]
    assert {"redis", "retriever", "controller", "trainer", "worker", "viewer"} <= set(services)
    for name, svc in services.items():
        check = svc.get("healthcheck")
        assert check and check["test"][0] in ("CMD", "CMD-SHELL"), name
        assert not check.get("disable"), name
        for dep, cond in (svc.get("depends_on") or {}).items():
            assert dep in services, (name, dep)
            assert cond == {"condition": "service_healthy"}, (name, dep, cond)
    assert services["retriever"]["depends_on"].keys() == {"redis"}
    assert services["controller"]["depends_on"].keys() == {"retriever"}
    assert services["worker"]["depends_on"].keys() == {"trainer"}
    assert services["viewer"]["depends_on"].keys() == {"controller"}
    # The trainer and its workers only with `--profile train`; the rest by default.
    assert services["trainer"]["profiles"] == ["train"] == services["worker"]["profiles"]
    defaults = ("redis", "retriever", "controller", "viewer")
    assert all("profiles" not in services[n] for n in defaults)
    # Scalable: no fixed container names; the controller publishes a range of host ports.
    assert all("container_name" not in s for s in services.values())
    assert "-" in services["controller"]["ports"][0].split(":")[0]


def test_compose_redis_is_pinned_and_persistent(compose):
    redis = compose["services"]["redis"]
    assert DIGEST.match(redis["image"]), redis["image"]
    cmd = redis["command"]
    assert cmd[cmd.index("--appendonly") + 1] == "yes"
    assert cmd[cmd.index("--appendfsync") + 1] == "always"
    assert any(v.split(":")[1] == "/data" for v in redis["volumes"])


def test_compose_environment_ports_and_commands_are_the_ones_the_services_read(
    compose, monkeypatch
):
    services = compose["services"]
    racon = _racon_services(compose)
    assert set(racon) == {"retriever", "controller", "trainer", "worker", "viewer"}
    for name, svc in racon.items():
        role = _role(svc["command"])
        _click_command(svc["command"][1:])  # a real command whose arguments parse
        env = {k: _interpolate(str(v)) for k, v in svc["environment"].items()}
        s = _check_env(role.settings, env, monkeypatch, f"compose {name}")
        listening = {getattr(s, f) for f in role.ports if getattr(s, f) is not None}
        published = {int(p.split(":")[-1]) for p in svc.get("ports", [])}
        exposed = {int(p) for p in svc.get("expose", [])}
        assert published | exposed == listening, (name, published | exposed, listening)
        # The health check asks this service's own port for its own health.
        test = svc["healthcheck"]["test"][1:]
        if role.http_health is not None:  # GET on its health path (run for real below)
            assert test[:2] == ["python", "-c"], test
            assert HTTP_URL.search(test[2]).groups() == (
                "127.0.0.1", str(getattr(s, HEALTH_PORT_FIELD[role.settings])), role.http_health
            )  # fmt: skip
        elif role.grpc_health is None:  # a worker: the trainer lists it
            assert test[:4] == ["python", "-m", "racon.cli_deploy", "health"], test
            assert test[5:] == ["--worker"]
            assert _host_port(test[4]) == _host_port(s.trainer)
        else:
            assert test[:4] == ["python", "-m", "racon.cli_deploy", "health"], test
            port = getattr(s, HEALTH_PORT_FIELD[role.settings])
            assert _host_port(test[4]) == ("127.0.0.1", port)
            assert test[test.index("--service") + 1] == role.grpc_health
        # Built from the service's Dockerfile, whose CMD is the same command.
        build = svc["build"]
        assert build["context"] == "."
        docker = _dockerfile(REPO / build["dockerfile"])
        if name != "worker":
            assert docker.cmd == svc["command"], (name, docker.cmd)
        # Redis URLs name the compose Redis and its port.
        for url in (getattr(s, "redis_url", None),):
            if url:
                assert _host_port(url) == ("redis", 6379)
                assert "--port" not in services["redis"]["command"]

    def settings_of(name, variables=None):
        env = {k: _interpolate(str(v), variables) for k, v in services[name]["environment"].items()}
        return _parse_settings(_role(services[name]["command"]).settings, env, monkeypatch)

    retriever, controller = settings_of("retriever"), settings_of("controller")
    trainer, worker = settings_of("trainer"), settings_of("worker")
    assert controller.retriever_address == f"dns:///retriever:{retriever.grpc_port}"
    assert balanced_target(controller.retriever_address) == controller.retriever_address
    assert worker.trainer == f"trainer:{trainer.port}"
    # By default the controller serves the shipped model, which its image holds.
    image = _dockerfile(REPO / services["controller"]["build"]["dockerfile"])
    assert image.context_path(controller.checkpoint) == SHIPPED_MODEL, controller.checkpoint
    # RACON_CHECKPOINT=... (docs/deploy.md) serves what the trainer writes instead: a file
    # in the volume the trainer's run folder is in, mounted into the controller too.
    trained = trainer.run_dir / "last.safetensors"
    assert f"RACON_CHECKPOINT={trained}" in (REPO / "docs" / "deploy.md").read_text()
    assert settings_of("controller", {"RACON_CHECKPOINT": str(trained)}).checkpoint == trained
    ctl_mounts = dict(v.rsplit(":", 2)[:2] if v.count(":") > 1 else v.split(":")
                      for v in map(_interpolate, services["controller"]["volumes"]))  # fmt: skip
    trn_mounts = dict(v.split(":")[:2] for v in map(_interpolate, services["trainer"]["volumes"]))
    mount = {target: source for source, target in trn_mounts.items()}
    ctl = {target: source for source, target in ctl_mounts.items()}
    runs = str(trainer.run_dir.parent)
    assert mount[runs] == ctl[runs] == "checkpoints" and "checkpoints" in compose["volumes"]
    # The viewer's gateway reaches the controllers and a retriever's REST API by their names.
    viewer = settings_of("viewer")
    assert _host_port(viewer.controller_address) == ("controller", controller.port)
    assert viewer.retriever_url == f"http://retriever:{retriever.http_port}"
    # The training config the trainer is given exists (copied into the image from configs/).
    from racon.rl.train import load_train_config

    cfg_path = services["trainer"]["command"][3]
    assert cfg_path.startswith("/opt/racon-data/configs/")
    load_train_config(REPO / "configs" / cfg_path.removeprefix("/opt/racon-data/configs/"))
    # Every search-path folder exists in the image (COPY) or is a mounted volume.
    for name, svc in racon.items():
        if not _role(svc["command"]).databases:
            assert "RACON_DB_PATH" not in svc["environment"], name
            continue
        db_path = _interpolate(svc["environment"]["RACON_DB_PATH"]).split(":")
        targets = {v.split(":")[1] for v in map(_interpolate, svc["volumes"])}
        docker = _dockerfile(REPO / svc["build"]["dockerfile"])
        assert db_path[0] in docker.copy_targets, (name, db_path)
        assert all(p in targets or p in docker.copy_targets for p in db_path), (name, db_path)


STORE_ENV = ("RACON_CONTROLLER_REDIS_URL", "RACON_CONTROLLER_REDIS_PREFIX")
POLICY_RUN_ENV = "RACON_CONTROLLER_POLICY_RUN"


def _trainer_run(command: list[str]) -> str:
    """The run name the trainer publishes its policy versions under: its config's name."""
    from racon.rl.train import load_train_config

    config = command[command.index("serve") + 1].removeprefix("/opt/racon-data/configs/")
    return load_train_config(REPO / "configs" / config).name


def _check_controller_follows(retriever, controller, trainer, following, run: str, where: str):
    """The controller's store is the retriever's; with POLICY_RUN it follows the trainer's."""
    assert retriever.redis_url, f"{where}: the retriever has no Redis"
    assert controller.redis_url == retriever.redis_url, (where, controller.redis_url)
    assert controller.redis_prefix == retriever.redis_prefix, (where, controller.redis_prefix)
    assert controller.store_dir is None and retriever.store_dir is None, where  # Redis is it
    # Policy versions: none by default (the checkpoint file serves); the trainer's run name
    # makes the controller serve what the trainer publishes, from the same Redis keys.
    assert controller.policy_run is None, where
    assert following.policy_run == run, where
    assert following.redis_url == trainer.redis_url, where
    assert following.policy_prefix == trainer.policy_prefix, where


def test_compose_controller_follows_the_retrievers_store_and_can_follow_the_trainer(
    compose, monkeypatch
):
    services = compose["services"]
    names = _env_names(ControllerSettings)
    env = services["controller"]["environment"]
    for var in (*STORE_ENV, POLICY_RUN_ENV):
        assert var in env and var in names, var

    def settings_of(name, variables=None):
        env = {k: _interpolate(str(v), variables) for k, v in services[name]["environment"].items()}
        return _check_env(_role(services[name]["command"]).settings, env, monkeypatch, name)

    run = _trainer_run(services["trainer"]["command"])
    _check_controller_follows(
        settings_of("retriever"), settings_of("controller"), settings_of("trainer"),
        settings_of("controller", {"RACON_POLICY_RUN": run}), run, "compose",
    )  # fmt: skip
    # The controller reaches that Redis only once the retriever (after Redis) is healthy.
    assert "redis" in services["retriever"]["depends_on"]
    # docs/deploy.md says how to follow the trainer.
    assert f"RACON_POLICY_RUN={run}" in (REPO / "docs" / "deploy.md").read_text()


# --- Dockerfiles ------------------------------------------------------------------------------


class Dockerfile:
    """The instructions of a Dockerfile (continuations joined, comments dropped)."""

    def __init__(self, path: Path):
        self.path = path
        lines, buf = [], ""
        for raw in path.read_text().splitlines():
            line = raw.strip()
            if not buf and (not line or line.startswith("#")):
                continue
            if line.startswith("#"):
                continue
            if line.endswith("\\"):
                buf += line[:-1] + " "
                continue
            lines.append(buf + line)
            buf = ""
        self.instructions = [(ln.split(None, 1)[0].upper(), ln.split(None, 1)[1]) for ln in lines]
        self.args = {}
        for op, rest in self.instructions:
            if op == "ARG" and "=" in rest:
                key, value = rest.split("=", 1)
                self.args.setdefault(key, value)
            if op == "FROM":
                break
        stages, current = [], None
        for op, rest in self.instructions:
            if op == "FROM":
                current = {"from": rest, "ops": []}
                stages.append(current)
            elif current is not None:
                current["ops"].append((op, rest))
        self.stages = stages

    @property
    def final(self) -> list[tuple[str, str]]:
        return self.stages[-1]["ops"]

    def stage(self, name: str) -> dict:
        (found,) = [s for s in self.stages if s["from"].split()[-1] == name]
        return found

    def base_images(self) -> list[str]:
        out = []
        for stage in self.stages:
            image = stage["from"].split()[0]
            out.append(re.sub(r"\$\{(\w+)\}", lambda m: self.args[m.group(1)], image))
        return out

    def ops(self, name: str, stage=None) -> list[str]:
        ops = self.final if stage is None else stage["ops"]
        return [rest for op, rest in ops if op == name]

    @property
    def env(self) -> dict[str, str]:
        out = {}
        for rest in self.ops("ENV"):
            for item in shlex.split(rest):
                key, _, value = item.partition("=")
                out[key] = value
        return out

    @property
    def cmd(self) -> list[str]:
        return json.loads(self.ops("CMD")[-1])

    @property
    def copy_targets(self) -> set[str]:
        out = set()
        for rest in self.ops("COPY"):
            parts = [p for p in rest.split() if not p.startswith("--")]
            out.add(parts[-1])
        return out

    def copy_sources(self) -> list[str]:
        out = []
        for stage in self.stages:
            for rest in self.ops("COPY", stage):
                if "--from=" in rest:
                    continue
                out += [p for p in rest.split() if not p.startswith("--")][:-1]
        return out

    def context_path(self, path) -> str | None:
        """The build-context path that the runtime stage's COPY puts at ``path``, if any."""
        path = str(path)
        for rest in self.ops("COPY"):
            if "--from=" in rest:
                continue
            *sources, target = [p for p in rest.split() if not p.startswith("--")]
            target = target.rstrip("/")
            if len(sources) == 1 and (path == target or path.startswith(target + "/")):
                return sources[0].rstrip("/") + path[len(target) :]
        return None

    def ignore_rules(self) -> list[tuple[bool, re.Pattern]]:
        """The build's ignore file: ``<Dockerfile>.dockerignore`` beside it if there is one
        (BuildKit then skips the root .dockerignore), as (exception, pattern) in order."""
        own = self.path.with_name(self.path.name + ".dockerignore")
        lines = (own if own.exists() else REPO / ".dockerignore").read_text().splitlines()
        rules = []
        for line in (ln.strip() for ln in lines):
            if not line or line.startswith("#"):
                continue
            exception = line.startswith("!")
            rules.append((exception, _docker_glob(line.removeprefix("!").strip("/"))))
        return rules


def _docker_glob(pattern: str) -> re.Pattern:
    """A .dockerignore pattern as Docker matches it: Go's filepath.Match from the context
    root (``*`` stays inside one path element) and ``**`` for any number of folders."""
    out, i = "", 0
    while i < len(pattern):
        if pattern.startswith("**/", i):
            out, i = out + "(?:.*/)?", i + 3
        elif pattern.startswith("**", i):
            out, i = out + ".*", i + 2
        else:
            out += {"*": "[^/]*", "?": "[^/]"}.get(pattern[i], re.escape(pattern[i]))
            i += 1
    return re.compile(out + r"\Z")


def _dockerfile(path: Path) -> Dockerfile:
    return Dockerfile(path)


def _dockerignored(path: str, dockerfile: Dockerfile) -> bool:
    """Whether the build context of ``dockerfile`` leaves ``path`` out: the last pattern
    that matches the path or a folder above it decides (Docker's MatchesOrParentMatches)."""
    parts = Path(path).parts
    candidates = ["/".join(parts[: i + 1]) for i in range(len(parts))]
    ignored = False
    for exception, pattern in dockerfile.ignore_rules():
        if ignored != exception:  # it could not change the verdict so far
            continue
        if any(pattern.match(c) for c in candidates):
            ignored = not exception
    return ignored


DOCKERFILES = sorted((REPO / "services").glob("*/Dockerfile"))


def test_there_is_a_dockerfile_per_service():
    assert [p.parent.name for p in DOCKERFILES] == ["controller", "retriever", "trainer", "viewer"]


def test_ignore_files_are_read_as_docker_reads_them():
    # Anchored at the context root, `*` within one path element, `**/` across folders.
    top = _docker_glob("*.pt")
    assert top.match("last.pt") and not top.match("runs/last.pt")
    anywhere = _docker_glob("**/*.pyc")
    assert anywhere.match("cli.pyc") and anywhere.match("src/racon/cli.pyc")
    root = Dockerfile(REPO / "services" / "retriever" / "Dockerfile")
    assert not (root.path.parent / "Dockerfile.dockerignore").exists()  # the root file
    assert _dockerignored("clients/web/src/main.ts", root)  # `clients` covers what is below
    assert _dockerignored("src/racon/__pycache__/cli.cpython-311.pyc", root)
    assert _dockerignored("models/racon/README.md", root)  # no model in the retriever's image
    # The controller's own file: everything out, then exceptions; the last match decides.
    ctl = Dockerfile(CONTROLLER_DOCKERFILE)
    assert not _dockerignored(SHIPPED_MODEL, ctl)
    for gone in (UNSHIPPED_MODEL, "models/racon/last.optim.pt", "docs/deploy.md"):
        assert _dockerignored(gone, ctl), gone
    assert not _dockerignored("src/racon/cli.py", ctl)


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.parent.name)
def test_dockerfile_is_multi_stage_pinned_non_root_and_health_checked(path, monkeypatch):
    d = Dockerfile(path)
    assert len(d.stages) >= 2, "multi-stage"
    for image in d.base_images():
        assert DIGEST.match(image), f"{image}: pin a tag and a digest"
        assert not image.split("@")[0].endswith(":latest")
    assert d.stages[-1]["from"].split()[-1] == "runtime"
    # Only the built virtual environment goes into the runtime stage, no compiler.
    runtime_runs = " ".join(d.ops("RUN"))
    assert "build-essential" not in runtime_runs and "pip install" not in runtime_runs
    assert any("--from=build" in c for c in d.ops("COPY"))
    user = d.ops("USER")
    assert user and user[-1].split(":")[0] not in ("0", "root"), "a non-root user"
    checks = d.ops("HEALTHCHECK")
    assert len(checks) == 1 and " CMD " in f" {checks[0]} "
    assert d.ops("STOPSIGNAL") == ["SIGTERM"]
    # ENV, EXPOSE, HEALTHCHECK and CMD agree with the code.
    role = _role(d.cmd)
    _click_command(d.cmd[1:])
    s = _check_env(role.settings, {k: v for k, v in d.env.items() if k.startswith("RACON_")},
                   monkeypatch, str(path))  # fmt: skip
    exposed = {int(p) for rest in d.ops("EXPOSE") for p in rest.split()}
    assert exposed == {getattr(s, f) for f in role.ports if getattr(s, f) is not None}
    if "host" in role.settings.model_fields:  # reachable from outside the container
        assert s.host == "0.0.0.0", s.host
    check = checks[0].split(" CMD ", 1)[1]
    port_var = re.search(r"127\.0\.0\.1:\$\{(\w+)\}", check).group(1)
    assert int(d.env[port_var]) == getattr(s, HEALTH_PORT_FIELD[role.settings])
    if role.http_health is not None:  # GET on its health path (run for real below)
        assert HTTP_URL.search(check).group(3) == role.http_health
    else:
        assert "python -m racon.cli_deploy health" in check
        assert f"--service {role.grpc_health}" in check
    # The search path is the committed databases (copied in) and a folder for more.
    if role.databases:
        db_path = d.env["RACON_DB_PATH"].split(":")
        assert db_path[0] in d.copy_targets
        assert not _dockerignored("data/databases/locomotion/manifest.json", d)
    # What is copied exists and is not excluded from the build context.
    for src in d.copy_sources():
        assert (REPO / src).exists(), src
        assert not _dockerignored(src, d), f"{src} is left out of the build context"
    assert not _dockerignored("src/racon/cli.py", d)
    for gone in (".venv/bin/python", "runs/x/last.safetensors", ".git/HEAD",
                 "src/racon/__pycache__/cli.cpython-311.pyc"):  # fmt: skip
        assert _dockerignored(gone, d), gone


def test_the_viewer_image_serves_the_bundle_its_node_stage_builds(compose, monkeypatch):
    d = Dockerfile(VIEWER_DOCKERFILE)
    web = d.stage("web")
    assert web["from"].startswith("${NODE_IMAGE}") and DIGEST.match(d.args["NODE_IMAGE"])
    # As `make web`: the committed lockfile installed exactly, then the build script.
    assert d.ops("RUN", web) == ["npm ci --no-audit --no-fund", "npm run build"]
    (workdir,) = d.ops("WORKDIR", web)
    copied = {}
    for rest in d.ops("COPY", web):
        *sources, target = rest.split()
        for src in sources:
            copied[src] = str(Path(workdir, target, Path(src).name if target.endswith("/") else ""))
    # Everything the build reads (package files, build script, tsconfig, sources), in place.
    web_src = REPO / "clients" / "web"
    needed = ["package.json", "package-lock.json", "build.mjs", "tsconfig.json", "src"]
    for name in needed:
        src = f"clients/web/{name}"
        assert copied.get(src) == str(Path(workdir, name)), (src, copied)
    scripts = json.loads((web_src / "package.json").read_text())["scripts"]
    assert scripts["build"] == "node build.mjs"
    out = re.search(r'const out = "([\w-]+)";', (web_src / "build.mjs").read_text()).group(1)
    # The runtime stage copies that output to the folder the gateway serves.
    (dist,) = [r.split()[1:] for r in d.ops("COPY") if r.startswith("--from=web ")]
    assert dist[0] == f"{workdir}/{out}"
    env = {k: v for k, v in d.env.items() if k.startswith("RACON_")}
    compose_env = compose["services"]["viewer"]["environment"]
    settings = _check_env(GatewaySettings, {**env, **compose_env}, monkeypatch, "viewer")
    assert str(settings.web_dir) == dist[1]
    # Local npm installs and bundles stay out of the build context.
    for gone in ("clients/web/node_modules/three/package.json", "clients/web/dist/viewer.js"):
        assert _dockerignored(gone, d), gone


def test_the_controller_image_holds_the_shipped_model_and_nothing_else_of_models(monkeypatch):
    d = Dockerfile(CONTROLLER_DOCKERFILE)
    s = _check_env(ControllerSettings, {k: v for k, v in d.env.items() if k.startswith("RACON_")},
                   monkeypatch, "controller image")  # fmt: skip
    assert d.context_path(s.checkpoint) == SHIPPED_MODEL
    assert not _dockerignored(SHIPPED_MODEL, d)
    assert _dockerignored(UNSHIPPED_MODEL, d)
    # The copied folder is there before the model is (the image then plays kinematically).
    (models,) = [src for src in d.copy_sources() if SHIPPED_MODEL.startswith(src + "/")]
    assert (REPO / models).is_dir()


def test_the_shipped_model_is_a_checkpoint_the_controller_reads():
    path = REPO / SHIPPED_MODEL
    if not path.exists():
        pytest.skip(f"{SHIPPED_MODEL} is not committed yet: the controller plays kinematically")
    from safetensors import safe_open

    with safe_open(str(path), framework="numpy") as f:
        meta = f.metadata() or {}
    assert "config" in meta, "racon.rl.checkpoint reads its training config from the metadata"


@pytest.mark.parametrize("path", DOCKERFILES, ids=lambda p: p.parent.name)
def test_torch_is_the_cpu_build_of_2_13_0(path):
    d = Dockerfile(path)
    build_runs = d.ops("RUN", d.stage("build"))
    installs = [r for r in build_runs if "pip install" in r]
    if path.parent.name in ("retriever", "viewer"):
        assert not any("torch" in r or "train]" in r for r in installs)
        return
    assert installs[0] == TORCH_CPU, installs
    assert any("-c constraints.txt" in r and "train" in r for r in installs[1:])
    assert "torch==2.13.0" in (REPO / "constraints.txt").read_text().split()


def test_the_retriever_and_viewer_images_need_no_torch():
    code = (
        "import sys; from racon.cli import app; import racon.runtime.retriever_server; "
        "import racon.cli_deploy; import racon.gateway.server; "
        "sys.exit(int('torch' in sys.modules))"
    )
    assert subprocess.run([sys.executable, "-c", code], timeout=120).returncode == 0


# --- Kubernetes -------------------------------------------------------------------------------


def _k8s_docs() -> list[tuple[str, dict]]:
    out = []
    for path in sorted(K8S.glob("*.yaml")):
        if path.name == "kustomization.yaml":
            continue
        out += [(path.name, d) for d in yaml.safe_load_all(path.read_text()) if d]
    return out


def _workloads():
    for name, doc in _k8s_docs():
        if doc["kind"] in ("Deployment", "StatefulSet", "Job"):
            yield name, doc, doc["spec"]["template"]["spec"]


@pytest.mark.parametrize("version", ["1.29.0", "1.37.0"])
def test_kubernetes_manifests_follow_the_kubernetes_schemas(version):
    import kubernetes_validate

    docs = _k8s_docs()
    assert {d["kind"] for _, d in docs} >= {
        "Namespace", "Service", "Deployment", "StatefulSet", "Job", "PodDisruptionBudget",
        "PersistentVolumeClaim",
    }  # fmt: skip
    for _, doc in docs:
        kubernetes_validate.validate(doc, version, strict=True)
    # Strict validation does refuse unknown fields.
    _, deployment = next((n, d) for n, d in docs if d["kind"] == "Deployment")
    bad = yaml.safe_load(yaml.safe_dump(deployment))
    bad["spec"]["template"]["spec"]["containers"][0]["readinesProbe"] = {"grpc": {"port": 1}}
    with pytest.raises(kubernetes_validate.ValidationError):
        kubernetes_validate.validate(bad, version, strict=True)


def test_kustomization_lists_every_manifest_and_image():
    kust = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    files = {p.name for p in K8S.glob("*.yaml")} - {"kustomization.yaml"}
    assert set(kust["resources"]) == files
    images = {c["image"] for _, _, spec in _workloads() for c in spec["containers"]}
    ours = {i for i in images if not DIGEST.match(i)}
    assert ours == {i["name"] for i in kust["images"]}
    compose = yaml.safe_load(COMPOSE.read_text())["services"]
    assert {s["image"].split(":")[0] for s in _racon_services({"services": compose}).values()} == (
        ours
    )
    assert images - ours == {compose["redis"]["image"]}


def test_kubernetes_workloads_have_probes_resources_and_graceful_termination(monkeypatch):
    services = {d["metadata"]["name"]: d for _, d in _k8s_docs() if d["kind"] == "Service"}
    claims = {d["metadata"]["name"] for _, d in _k8s_docs() if d["kind"] == "PersistentVolumeClaim"}
    seen, built, mounted, gateway_targets = set(), {}, {}, ()
    for fname, _, spec in _workloads():
        assert spec["securityContext"]["runAsNonRoot"] is True, fname
        assert spec["terminationGracePeriodSeconds"] >= 30, fname  # controllers exit < 25 s
        for vol in spec.get("volumes", []):
            if "persistentVolumeClaim" in vol:
                assert vol["persistentVolumeClaim"]["claimName"] in claims
        claim_of = {v["name"]: v.get("persistentVolumeClaim", {}).get("claimName")
                    for v in spec.get("volumes", [])}  # fmt: skip
        for c in spec["containers"]:
            assert c["resources"]["requests"].keys() >= {"cpu", "memory"}, c["name"]
            assert "memory" in c["resources"]["limits"]
            assert c["securityContext"]["allowPrivilegeEscalation"] is False
            assert "livenessProbe" in c, c["name"]
            if c["image"] == "redis" or DIGEST.match(c["image"]):
                assert c["readinessProbe"]["exec"]["command"] == ["redis-cli", "ping"]
                continue
            role = _role(c["args"])
            cls = role.settings
            _click_command(c["args"][1:])
            env = {e["name"]: e["value"] for e in c.get("env", []) if "value" in e}
            refs = [e["name"] for e in c.get("env", []) if "valueFrom" in e]
            s = _check_env(cls, {**env, **dict.fromkeys(refs, "x")}, monkeypatch, c["name"])
            ports = {p["containerPort"]: p["name"] for p in c.get("ports", [])}
            assert set(ports) == {getattr(s, f) for f in role.ports if getattr(s, f)}
            seen.add(c["name"])
            built[c["name"]] = s
            mounted[c["name"]] = {m["mountPath"]: claim_of[m["name"]]
                                  for m in c.get("volumeMounts", [])}  # fmt: skip
            if role.http_health is not None:  # GET on its health path (run for real below)
                port = getattr(s, HEALTH_PORT_FIELD[cls])
                for kind in ("startupProbe", "readinessProbe", "livenessProbe"):
                    get = c[kind]["httpGet"]
                    assert get["path"] == role.http_health, (c["name"], kind)
                    assert get["port"] in (port, ports[port]), (c["name"], kind)
            elif role.grpc_health is None:  # a worker: the trainer lists it
                probe_cmd = c["livenessProbe"]["exec"]["command"]
                assert probe_cmd[:4] == ["python", "-m", "racon.cli_deploy", "health"]
                assert probe_cmd[4] == s.trainer and probe_cmd[5:] == ["--worker"]
                host, port = _host_port(s.trainer)
                assert port in {p["port"] for p in services[host]["spec"]["ports"]}
                continue
            else:
                grpc_port = getattr(s, HEALTH_PORT_FIELD[cls])
                for kind in ("readinessProbe", "startupProbe"):
                    assert c[kind]["grpc"] == {"port": grpc_port, "service": role.grpc_health}
                assert c["livenessProbe"]["grpc"]["port"] == grpc_port
            for url in (getattr(s, "redis_url", None),):
                if url:
                    host, port = _host_port(url)
                    assert services[host]["spec"]["ports"][0]["port"] == port
            if cls is ControllerSettings:
                host, port = _host_port(s.retriever_address)
                assert s.retriever_address.startswith("dns:///")
                assert services[host]["spec"]["clusterIP"] == "None"  # every pod's address
                assert port in {p["port"] for p in services[host]["spec"]["ports"]}
                # By default the shipped model, which the image holds.
                image = Dockerfile(CONTROLLER_DOCKERFILE)
                assert image.context_path(s.checkpoint) == SHIPPED_MODEL, s.checkpoint
            if cls is GatewaySettings:
                gateway_targets = (s.controller_address, s.retriever_url)
    assert seen == {"retriever", "controller", "trainer", "worker", "viewer"}
    # What the trainer writes can be served instead (deploy/k8s/controller.yaml says how):
    # the controllers mount the trainer's volume where the trainer has it.
    runs = str(built["trainer"].run_dir.parent)
    assert mounted["controller"][runs] == mounted["trainer"][runs] == "racon-checkpoints"
    trained = built["trainer"].run_dir / "last.safetensors"
    assert str(trained) in (K8S / "controller.yaml").read_text()
    # The viewer reaches the controllers' gRPC port through their headless Service (every
    # controller pod) and the retrievers' REST port.
    controller_address, retriever_url = gateway_targets
    for target, role, port in (
        (controller_address, "controller", built["controller"].port),
        (retriever_url, "retriever", built["retriever"].http_port),
    ):
        host, target_port = _host_port(target)
        svc = services[host]["spec"]
        assert svc["selector"]["app.kubernetes.io/name"] == f"racon-{role}", target
        assert target_port == port and port in {p["port"] for p in svc["ports"]}, target
    assert services[_host_port(controller_address)[0]]["spec"]["clusterIP"] == "None"


def test_kubernetes_controllers_follow_the_retrievers_store_and_can_follow_the_trainer(
    monkeypatch,
):
    containers = {c["name"]: c for _, _, spec in _workloads() for c in spec["containers"]}

    def settings_of(name, **override):
        c = containers[name]
        env = {e["name"]: e["value"] for e in c.get("env", []) if "value" in e}
        return _check_env(_role(c["args"]).settings, {**env, **override}, monkeypatch, name)

    env = {e["name"] for e in containers["controller"]["env"]}
    names = _env_names(ControllerSettings)
    for var in (*STORE_ENV, POLICY_RUN_ENV):
        assert var in env and var in names, var
    run = _trainer_run(containers["trainer"]["args"])
    _check_controller_follows(
        settings_of("retriever"), settings_of("controller"), settings_of("trainer"),
        settings_of("controller", **{POLICY_RUN_ENV: run}), run, "kubernetes",
    )  # fmt: skip
    assert f"`{run}`" in (K8S / "controller.yaml").read_text()  # the comment names the run


def test_kubernetes_services_select_pods_and_name_their_ports():
    docs = _k8s_docs()
    templates = [
        (d["spec"]["template"]["metadata"]["labels"], d["spec"]["template"]["spec"])
        for _, d in docs
        if d["kind"] in ("Deployment", "StatefulSet", "Job")
    ]
    for _, svc in docs:
        if svc["kind"] != "Service":
            continue
        pods = [
            spec for labels, spec in templates if svc["spec"]["selector"].items() <= labels.items()
        ]
        assert pods, f"Service {svc['metadata']['name']} selects no pod"
        names = {p["name"] for c in pods[0]["containers"] for p in c.get("ports", [])}
        for port in svc["spec"]["ports"]:
            assert port["targetPort"] in names, (svc["metadata"]["name"], port)
    heads = {d["metadata"]["name"] for _, d in docs
             if d["kind"] == "Service" and d["spec"].get("clusterIP") == "None"}  # fmt: skip
    assert {"retriever", "controller"} <= heads
    for _, d in docs:
        if d["kind"] == "PodDisruptionBudget":
            assert d["spec"]["minAvailable"] == 1


# --- the viewer's health checks, run -----------------------------------------------------


@pytest.fixture(scope="module")
def gateway(tmp_path_factory):
    """A real gateway whose controller is not there (as while the controller starts)."""
    from racon.gateway.server import ThreadedGateway
    from racon.runtime.ports import free_port

    settings = GatewaySettings(
        host="127.0.0.1",
        port=0,
        controller_address=f"127.0.0.1:{free_port()}",
        retriever_url=None,
        web_dir=tmp_path_factory.mktemp("web"),
    )
    with ThreadedGateway(settings) as server:
        yield server


def _answers(url: str) -> int:
    import urllib.error
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=5) as reply:
            return reply.status
    except urllib.error.HTTPError as exc:
        return exc.code


def test_the_viewer_health_checks_pass_on_a_gateway_and_fail_without_one(gateway, compose):
    from racon.runtime.ports import free_port

    port, nobody = gateway.port, free_port()
    assert _answers(f"http://127.0.0.1:{port}{GATEWAY_HEALTH}") == 200
    assert _answers(f"http://127.0.0.1:{port}/health") == 404  # the path matters
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}

    def run(argv, **extra) -> int:
        return subprocess.run(argv, env={**env, **extra}, timeout=60).returncode

    # The image's HEALTHCHECK (a shell command; the port from RACON_GATEWAY_PORT).
    d = Dockerfile(VIEWER_DOCKERFILE)
    check = d.ops("HEALTHCHECK")[0].split(" CMD ", 1)[1]
    assert run(["sh", "-c", check], RACON_GATEWAY_PORT=str(port)) == 0
    assert run(["sh", "-c", check], RACON_GATEWAY_PORT=str(nobody)) != 0
    # compose's (exec form, its port written out: pointed here at the test's gateway).
    test = compose["services"]["viewer"]["healthcheck"]["test"][1:]
    written = HTTP_URL.search(test[-1]).group(2)
    for target, ok in ((port, True), (nobody, False)):
        argv = [*test[:-1], test[-1].replace(f":{written}/", f":{target}/")]
        assert (run(argv) == 0) is ok, (argv, target)
    # Kubernetes' httpGet probes ask the same path.
    for _, _, spec in _workloads():
        for c in spec["containers"]:
            if c.get("args") == ["racon", "view"]:
                for kind in ("startupProbe", "readinessProbe", "livenessProbe"):
                    path = c[kind]["httpGet"]["path"]
                    assert _answers(f"http://127.0.0.1:{port}{path}") == 200, kind


# --- racon up with replicas, the health probe ----------------------------------------------


def test_replica_plan_gives_each_replica_its_ports_and_every_retriever(monkeypatch):
    plan = ReplicaPlan(retrievers=2, controllers=3, redis_url="redis://127.0.0.1:6379/0")
    assert plan.retriever_target == "127.0.0.1:50051,127.0.0.1:50151"
    assert balanced_target(plan.retriever_target) == "ipv4:127.0.0.1:50051,127.0.0.1:50151"
    assert [plan.controller_ports(j) for j in range(3)] == [
        (50052, 9102), (50152, 9202), (50252, 9302)
    ]  # fmt: skip
    for i in range(2):
        s = _check_env(RetrieverSettings, plan.retriever_env(i), monkeypatch, f"retriever {i}")
        assert (s.grpc_port, s.http_port) == plan.retriever_ports(i)
        assert s.redis_url == "redis://127.0.0.1:6379/0"
    for j in range(3):
        s = _check_env(ControllerSettings, plan.controller_env(j), monkeypatch, f"ctl {j}")
        assert s.retriever_address == plan.retriever_target
        assert (s.port, s.metrics_port) == plan.controller_ports(j)
    single = ReplicaPlan(separate_retriever=False, retrievers=1)
    assert "RACON_CONTROLLER_RETRIEVER_ADDRESS" not in single.controller_env(0)
    with pytest.raises(ReplicaError, match="collide"):
        ReplicaPlan(retrievers=2, controllers=2, port_step=1)  # 50051+1 is the controller
    with pytest.raises(ReplicaError):
        ReplicaPlan(retrievers=2, separate_retriever=False)
    with pytest.raises(ReplicaError):
        ReplicaPlan(controllers=0)


def test_replica_plan_controllers_follow_the_retrievers_store(monkeypatch, tmp_path):
    from racon.database.registry import cache_dir
    from racon.retrieval.store import open_store

    url = "redis://127.0.0.1:6379/0"

    def first(plan):
        r = _check_env(RetrieverSettings, plan.retriever_env(0), monkeypatch, "retriever")
        c = _check_env(ControllerSettings, plan.controller_env(0), monkeypatch, "controller")
        return r, c

    # With --redis: the same URL and prefix (the retrievers' default one unless given).
    defaults = {cls.model_fields["redis_prefix"].default
                for cls in (RetrieverSettings, ControllerSettings)}  # fmt: skip
    assert defaults == {DEFAULT_REDIS_PREFIX}
    for prefix in (None, "racon-test-x:"):
        plan = ReplicaPlan(retrievers=2, controllers=2, redis_url=url, redis_prefix=prefix)
        for i, j in ((0, 0), (1, 1)):
            r = _check_env(RetrieverSettings, plan.retriever_env(i), monkeypatch, f"r{i}")
            c = _check_env(ControllerSettings, plan.controller_env(j), monkeypatch, f"c{j}")
            assert c.redis_url == r.redis_url == url
            assert c.redis_prefix == r.redis_prefix == (prefix or DEFAULT_REDIS_PREFIX)
            assert c.store_dir is None
    # Without it: the folder the retrievers share, the one given or their own default.
    r, c = first(ReplicaPlan(retrievers=2, controllers=2, store_dir=tmp_path / "store"))
    assert c.store_dir == r.store_dir == tmp_path / "store" and c.redis_url is None
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    plan = ReplicaPlan()
    r, c = first(plan)
    assert c.store_dir == r.store_dir == cache_dir() / "retriever"
    assert open_store(None, None).root == c.store_dir  # what a retriever uses when not told
    assert ReplicaSet(plan).status()["store_dir"] == str(c.store_dir)
    # The in-process retriever has no folder store to follow; Redis it follows.
    env = ReplicaPlan(separate_retriever=False).controller_env(0)
    assert not [k for k in env if "STORE" in k or "REDIS" in k], env
    plan = ReplicaPlan(separate_retriever=False, redis_url=url)
    assert _check_env(ControllerSettings, plan.controller_env(0), monkeypatch, "c").redis_url == url
    # Replicas start with the caller's environment under the plan's: a policy run set there
    # is followed in the plan's Redis.
    replicas = ReplicaSet(ReplicaPlan(redis_url=url), env={POLICY_RUN_ENV: "racon"})
    c = _check_env(ControllerSettings, replicas.controllers[0].env, monkeypatch, "c")
    assert (c.policy_run, c.redis_url) == ("racon", url)
    status = replicas.status()
    assert (status["redis"], status["redis_prefix"], status["store_dir"]) == (
        url, DEFAULT_REDIS_PREFIX, None
    )  # fmt: skip


def test_replica_set_fails_fast_when_a_replica_dies_before_it_is_healthy():
    def spawn(args, env):
        return subprocess.Popen([sys.executable, "-c", "raise SystemExit(3)"])

    replicas = ReplicaSet(ReplicaPlan(retriever_port=1, retriever_http_port=2), spawn=spawn)
    t0 = time.monotonic()
    with pytest.raises(ReplicaError, match="exited with 3"):
        replicas.start(timeout_s=30)
    assert time.monotonic() - t0 < 10
    replicas.stop()


def test_balanced_target_takes_lists_of_addresses_only():
    assert balanced_target("127.0.0.1:1") == "127.0.0.1:1"
    assert balanced_target("dns:///retriever:50051") == "dns:///retriever:50051"
    assert balanced_target("localhost:1,127.0.0.2:2") == "ipv4:127.0.0.1:1,127.0.0.2:2"
    assert balanced_target("[::1]:1,[::1]:2") == "ipv6:[::1]:1,[::1]:2"
    with pytest.raises(ValueError, match="dns:///"):
        balanced_target("a.example:1,b.example:1")
    with pytest.raises(ValueError):
        balanced_target("127.0.0.1:1,[::1]:2")


def test_up_command_takes_the_replica_options():
    _, params = _click_command(
        ["up", "--retrievers", "2", "--controllers", "2", "--redis", "redis://x:6379/0"]
    )
    assert (params["retrievers"], params["controllers"], params["redis"]) == (
        2, 2, "redis://x:6379/0"
    )  # fmt: skip
    _, params = _click_command(["up", "--drive", "demo"])  # the README's `make run`
    assert params["drive_course"] == "demo" and params["retrievers"] == 1


def test_health_probe_says_no_for_a_port_nobody_serves():
    from racon.runtime.ports import free_port

    port = free_port()
    assert probe(f"127.0.0.1:{port}", timeout_s=1) is False
    rc = subprocess.run(
        [sys.executable, "-m", "racon.cli_deploy", "health", f"127.0.0.1:{port}",
         "--timeout-s", "1"], timeout=60,
    ).returncode  # fmt: skip
    assert rc == 1
