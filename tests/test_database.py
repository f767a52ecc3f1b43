"""Clip databases: the committed defaults, building, storage and the CLI."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from racon.cli import app
from racon.database import registry
from racon.database.build import BuildConfig, SourceSpec, build_database, load_config
from racon.database.clipdb import ClipDatabase, DatabaseError
from racon.database.features import LOCOMOTION_V1
from racon.motion import quat

runner = CliRunner()


def _inspect(name: str) -> dict:
    result = runner.invoke(app, ["db", "inspect", name, "--json"])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def test_default_locomotion_spans_speeds_and_both_turn_directions():
    s = _inspect("locomotion")
    assert s["speed_mps"]["min"] < 0.1 and s["speed_mps"]["max"] > 4.0
    assert (
        s["turn_deg_per_clip"]["left_clips"] > 100 and s["turn_deg_per_clip"]["right_clips"] > 100
    )
    assert s["feature_layout"] == LOCOMOTION_V1.name and s["feature_width"] == 24
    assert set(s["licences"]) == {"cmu", "deepmimic"}


@pytest.mark.parametrize("name", ["cartwheel", "zombie"])
def test_default_cartwheel_and_zombie_exist(name):
    s = _inspect(name)
    assert s["clips"] > 100 and s["clip_frames"] == 15
    assert "left/right mirrored copies" in s["derived_by_project"]


def test_landed_cartwheels_are_the_cartwheel_motions_that_end_upright():
    """cartwheel_landed (max_end_tilt_deg: 30) keeps exactly the cartwheel set's motions whose
    last frame is within 30 degrees of upright, and names the others per source."""
    full, landed = registry.load("cartwheel"), registry.load("cartwheel_landed")
    names = [m["name"] for m in full.manifest["motions"]]
    last = full.qpos[full.motion_start + full.motion_length - 1, 3:7]
    end_tilt = quat.tilt_from_upright_deg(last)
    expected = [n for n, t in zip(names, end_tilt, strict=True) if t <= 30.0]
    assert [m["name"] for m in landed.manifest["motions"]] == expected
    assert 0 < len(expected) < len(names)
    left_out = [n for s in landed.manifest["sources"] for n in s.get("left_out_ending_tilted", [])]
    # The mirrored copies are made after the selection, so only originals are listed.
    assert sorted(left_out) == sorted(
        n for n in names if n not in expected and not n.endswith("_mirrored")
    )
    ends = landed.qpos[landed.motion_start + landed.motion_length - 1, 3:7]
    assert quat.tilt_from_upright_deg(ends).max() <= 30.0


def test_database_round_trips_and_keys_match_recomputed_frames(tmp_path):
    db = registry.load("zombie")
    copy = db.save(tmp_path / "zombie")
    again = ClipDatabase.load(copy)
    np.testing.assert_array_equal(again.keys, db.keys)
    assert again.manifest == db.manifest
    # Velocities and body poses are derived on load; the stored keys must agree with them.
    from racon.database.features import clip_keys

    first = np.flatnonzero(again.clip_motion == 0)
    start, length = again.motion_start[0], again.motion_length[0]
    sl = slice(start, start + length)
    keys = clip_keys(
        again.qpos[sl].astype(float),
        again.qvel[sl].astype(float),
        again.body_pos[sl].astype(float),
        again.clip_start[first] - start,
        again.clip_frames,
        again.fps,
    )
    np.testing.assert_allclose(keys, again.keys[first], atol=2e-3)


def test_manifest_records_sources_and_licences():
    m = registry.load("locomotion").manifest
    assert m["format"] == "racon-clipdb" and m["format_version"] == 1
    assert "mocap.cs.cmu.edu" in m["licences"]["cmu"]["acknowledgement"]
    assert all(not s["file"].startswith("/") for s in m["sources"]), "paths must be portable"
    assert m["num_clips"] == len(registry.load("locomotion").keys)


def test_other_format_version_is_refused(tmp_path):
    folder = registry.load("cartwheel").save(tmp_path / "cartwheel")
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["format_version"] = 99
    (folder / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatabaseError, match="format version 99"):
        ClipDatabase.load(folder)


@pytest.mark.shared_data
@pytest.mark.parametrize("name", ["locomotion", "cartwheel", "zombie", "cartwheel_landed"])
def test_committed_default_is_what_its_config_builds(mocap, name):
    """data/databases must be what the code and the config make of the sources today (until
    session 16 the cartwheel and zombie folders were left from an earlier pipeline)."""
    built = build_database(load_config(f"configs/databases/{name}.yaml"))
    committed = ClipDatabase.load(registry.default_dir() / name)
    assert [m["name"] for m in built.manifest["motions"]] == [
        m["name"] for m in committed.manifest["motions"]
    ]
    for field in ("qpos", "motion_start", "clip_start", "clip_motion", "keys", "key_mean"):
        np.testing.assert_array_equal(getattr(built, field), getattr(committed, field), field)


def test_no_clip_starts_in_the_standing_starts_of_the_locomotion_set():
    """The learned retrieval looped on the first second of two standing-start walks (session
    37): no clip of theirs, or of their mirrored copies, starts there; their frames stay."""
    db = registry.load("locomotion")
    names = [m["name"] for m in db.manifest["motions"]]
    trimmed = ("cmu_55_04", "cmu_55_04_mirrored", "cmu_10_04", "cmu_10_04_mirrored")
    first_start = {
        name: (db.clip_start[db.clip_motion == i] - db.motion_start[i]).min()
        for i, name in enumerate(names)
    }
    assert {first_start[n] for n in trimmed} == {30}
    assert {s for n, s in first_start.items() if n not in trimmed} == {0}
    assert all(db.motion_length[names.index(n)] > 100 for n in trimmed)
    assert "no clip starts in the first 1 s of cmu_55_04" in db.manifest["derived_by_project"]


def test_no_clip_starts_refuses_unknown_motions_and_non_positive_seconds():
    source = SourceSpec(root="pybullet:data/motions", include=["humanoid3d_walk.txt"])
    config = BuildConfig(name="walk", mirror=False, sources=[source])
    assert build_database(config).num_clips > 0
    typo = config.model_copy(update={"no_clip_starts_s": {"humanoid3d_wlak": 1.0}})
    with pytest.raises(DatabaseError, match=r"names no imported motion.*humanoid3d_wlak"):
        build_database(typo)
    # A mirrored copy follows its original: naming the copy would have changed nothing.
    copy = config.model_copy(
        update={"mirror": True, "no_clip_starts_s": {"humanoid3d_walk_mirrored": 1.0}}
    )
    with pytest.raises(DatabaseError, match="names no imported motion"):
        build_database(copy)
    whole = config.model_copy(update={"no_clip_starts_s": {"humanoid3d_walk": 100.0}})
    with pytest.raises(DatabaseError, match="leaves no clip"):
        build_database(whole)
    with pytest.raises(ValueError, match="must be positive seconds"):
        BuildConfig(name="walk", no_clip_starts_s={"humanoid3d_walk": 0}, sources=[source])


@pytest.mark.shared_data
def test_unseen_cmu_bvh_becomes_a_database_in_one_command(mocap, tmp_path):
    """137_23 (a stylised walk) is used by no default database and no other test."""
    result = runner.invoke(
        app,
        [
            "db",
            "build",
            str(mocap / "cmu_bvh" / "137_23.bvh"),
            "--name",
            "stylised",
            "--licence",
            "cmu",
            "--out",
            str(tmp_path),
        ],
    )
    assert result.exit_code == 0, result.output
    db = ClipDatabase.load(tmp_path / "stylised")
    assert db.num_clips > 50
    assert db.manifest["motions"][0]["provenance"]["skeleton"] == "cmu31"


@pytest.mark.shared_data
def test_bad_file_fails_the_build_and_writes_nothing(mocap, tmp_path):
    good = tmp_path / "in" / "good.bvh"
    good.parent.mkdir()
    shutil.copy(mocap / "cmu_bvh" / "02_02.bvh", good)
    bad = tmp_path / "in" / "bad.bvh"
    bad.write_text(good.read_text()[:5000])
    out = tmp_path / "out"
    result = runner.invoke(
        app, ["db", "build", str(good), str(bad), "--name", "mixed", "--out", str(out)]
    )
    assert result.exit_code == 2
    assert "bad.bvh" in result.output
    assert not (out / "mixed").exists()


def test_invalid_config_is_a_clear_error_and_builds_nothing(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: bad\nmax_end_tilt_deg: -5\nsources: []\n")
    result = CliRunner().invoke(app, ["db", "build", str(bad), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2
    assert "invalid database config" in result.output and "max_end_tilt_deg" in result.output
    assert not (tmp_path / "out").exists()


def test_missing_pattern_is_a_clear_error(tmp_path):
    config = BuildConfig(name="empty", sources=[SourceSpec(root=str(tmp_path), include=["*.bvh"])])
    with pytest.raises(DatabaseError, match="matches no file"):
        build_database(config)


def test_unknown_database_name():
    result = runner.invoke(app, ["db", "inspect", "no-such-db"])
    assert result.exit_code == 2 and "no database named 'no-such-db'" in result.output
