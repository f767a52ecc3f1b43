"""Shared test fixtures: where the real motion capture is, and skipping without it; a
smoke training run to continue from."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import pytest
from typer.testing import CliRunner

from racon.cli import app
from racon.database.sources import shared_mocap_dir


@pytest.fixture(scope="session")
def mocap() -> Path:
    """../shared/data/mocap (real capture); tests that need it skip where it is absent."""
    folder = shared_mocap_dir()
    if folder is None:
        pytest.skip("../shared/data/mocap is not present")
    return folder


@pytest.fixture(scope="session")
def bandai_member(mocap: Path, tmp_path_factory):
    """Extract one member of the Bandai zip into a temporary folder."""
    out = tmp_path_factory.mktemp("bandai")

    def extract(member: str) -> Path:
        target = out / Path(member).name
        with (
            zipfile.ZipFile(mocap / "bandai" / "bandai-locomotion.zip") as z,
            z.open(member) as src,
        ):
            with target.open("wb") as dst:
                shutil.copyfileobj(src, dst)
        return target

    return extract


@pytest.fixture(scope="session")
def plain_run(tmp_path_factory) -> Path:
    """A smoke run (configs/train/smoke.yaml) with one controller and one retrieval policy,
    and scaled values (its critics have statistics): the checkpoint the expert tests
    continue from. Tests read it, never write it."""
    run = tmp_path_factory.mktemp("plain")
    args = ["train", "configs/train/smoke.yaml", "--run-dir", str(run)]
    result = CliRunner().invoke(app, [*args, "--set", "ppo.normalize_value=true"])
    assert result.exit_code == 0, result.output
    return run / "last.safetensors"
