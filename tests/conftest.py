"""Shared test fixtures: where the real motion capture is, and skipping without it."""

from __future__ import annotations

import shutil
import zipfile
from pathlib import Path

import pytest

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
