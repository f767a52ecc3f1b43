"""Importers on real capture: plausible retargeting, and clear errors for bad files."""

from __future__ import annotations

import io
import zipfile
from pathlib import Path

import numpy as np
import pytest

from racon.motion.errors import MotionFormatError
from racon.motion.importers.amass import load_amass
from racon.motion.importers.bvh_import import load_bvh_motion
from racon.motion.importers.cmu_amp import load_cmu_amp
from racon.motion.importers.deepmimic import load_deepmimic
from racon.motion.motion import windowed_speed
from racon.motion.pipeline import pose_to_motions
from racon.motion.preview import foot_heights
from racon.sim.humanoid import layout

pytestmark = pytest.mark.shared_data


def _pybullet_motion(name: str) -> Path:
    pybullet_data = pytest.importorskip("pybullet_data")
    return Path(pybullet_data.getDataPath()) / "data" / "motions" / name


def _check_plausible(pose, max_foot_error_m: float | None = 0.03):
    """Walking clips keep a foot on the floor; runs have flight phases (pass None)."""
    motions = pose_to_motions(pose)
    assert motions, "nothing survived import"
    lay = layout()
    for m in motions:
        if max_foot_error_m is not None:
            feet = foot_heights(m).min(axis=1)
            assert np.median(np.abs(feet)) < max_foot_error_m, f"{m.name}: feet off the floor"
        angles = m.joint_angles.astype(np.float64)
        assert np.all(angles >= lay.lower - 1e-5) and np.all(angles <= lay.upper + 1e-5)
        assert m.provenance["clamped_fraction"] < 0.02, (
            f"{m.name}: retargeting leaned on the limits"
        )
        a, b = m.provenance["source_frames"]
        source = windowed_speed(pose.times[a:b], pose.root_pos[a:b, :2])
        ours = windowed_speed(np.arange(m.num_frames) / m.fps, m.root_pos[:, :2].astype(np.float64))
        assert ours == pytest.approx(source, rel=0.05, abs=0.01), f"{m.name}: speed changed"
    return motions


def test_deepmimic_walk_and_run():
    walk = _check_plausible(load_deepmimic(_pybullet_motion("humanoid3d_walk.txt")))
    run = _check_plausible(load_deepmimic(_pybullet_motion("humanoid3d_run.txt")), None)
    assert 0.8 < walk[0].horizontal_speed() < 1.3
    assert 3.0 < run[0].horizontal_speed() < 4.5
    assert walk[0].qpos[:, 0][-1] > walk[0].qpos[:, 0][0]  # walks along +X, as in DeepMimic


def test_cmu_amp_walks(mocap):
    for name in ("walk/cmu_02_01.npz", "walk/cmu_07_01.npz", "turn_walk/cmu_16_17.npz"):
        motions = _check_plausible(load_cmu_amp(mocap / "cmu_amp" / name))
        assert 0.5 < motions[0].horizontal_speed() < 2.0


def test_cmu_amp_drops_the_leading_rest_pose_glitch(mocap):
    """Some converted clips start with one frame of rest pose; the importer cuts it."""
    motions = pose_to_motions(load_cmu_amp(mocap / "cmu_amp" / "walk" / "cmu_02_01.npz"))
    assert motions[0].provenance["source_frames"][0] == 1


def test_cmu_bvh_walk_and_start_stop(mocap):
    for name in ("02_02.bvh", "131_01.bvh"):
        motions = _check_plausible(load_bvh_motion(mocap / "cmu_bvh" / name))
        assert motions[0].provenance["skeleton"].startswith("cmu31")


def test_bandai_walk_and_run(bandai_member):
    walk = _check_plausible(
        load_bvh_motion(bandai_member("dataset-2/dataset-2_walk_normal_001.bvh"))
    )
    run = _check_plausible(
        load_bvh_motion(bandai_member("dataset-2/dataset-2_run_normal_001.bvh")), None
    )
    assert 0.9 < walk[0].horizontal_speed() < 1.5
    assert run[0].horizontal_speed() > 2.5


def test_amass_samples(mocap):
    for name in ("amass_sample_male_5s.npz", "amass_sample_female_2s.npz"):
        pose = load_amass(mocap / "amass" / name)
        motions = pose_to_motions(pose)
        m = motions[0]
        assert pose.notes["gender"] in ("male", "female")
        a, b = m.provenance["source_frames"]
        assert windowed_speed(
            np.arange(m.num_frames) / m.fps, m.root_pos[:, :2].astype(float)
        ) == pytest.approx(
            windowed_speed(pose.times[a:b], pose.root_pos[a:b, :2]), rel=0.05, abs=0.01
        )
        # Upright: the head above the pelvis in every frame.
        assert np.all(m.body_pos[:, 2, 2] > m.body_pos[:, 0, 2])


# --- bad files ---------------------------------------------------------------------------


def _truncated_bvh(mocap, tmp_path) -> Path:
    text = (mocap / "cmu_bvh" / "02_02.bvh").read_text()
    bad = tmp_path / "truncated.bvh"
    bad.write_text(text[: len(text) // 2])
    return bad


def test_truncated_bvh_names_file_and_problem(mocap, tmp_path):
    bad = _truncated_bvh(mocap, tmp_path)
    with pytest.raises(MotionFormatError) as err:
        load_bvh_motion(bad)
    assert str(bad) in str(err.value) and "frame" in err.value.problem.lower()


def test_bvh_with_a_joint_the_mapping_does_not_know(mocap, tmp_path):
    text = (
        (mocap / "cmu_bvh" / "02_02.bvh")
        .read_text()
        .replace("JOINT LeftToeBase", "JOINT LeftToeTip", 1)
    )
    bad = tmp_path / "renamed.bvh"
    bad.write_text(text)
    with pytest.raises(MotionFormatError, match=r"LeftToeTip.*cmu31"):
        load_bvh_motion(bad, skeleton="cmu31")
    with pytest.raises(MotionFormatError, match="no skeleton mapping fits"):
        load_bvh_motion(bad)


def test_npz_with_pickled_objects_is_refused(tmp_path):
    bad = tmp_path / "pickled.npz"
    np.savez(
        bad,
        poses=np.zeros((4, 156)),
        trans=np.zeros((4, 3)),
        mocap_framerate=np.array(30.0),
        gender=np.array([{"evil": "object"}], dtype=object),
    )
    with pytest.raises(MotionFormatError, match="pickled objects"):
        load_amass(bad)


def test_npz_with_nan_values(tmp_path):
    poses = np.zeros((10, 156))
    poses[4, 7] = np.nan
    bad = tmp_path / "nan.npz"
    np.savez(bad, poses=poses, trans=np.zeros((10, 3)), mocap_framerate=np.array(30.0))
    with pytest.raises(MotionFormatError, match=r"NaN.*frame 4"):
        load_amass(bad)


def test_not_an_npz(tmp_path):
    bad = tmp_path / "junk.npz"
    bad.write_bytes(b"this is not a zip file")
    with pytest.raises(MotionFormatError, match=r"junk\.npz"):
        load_amass(bad)


def test_deepmimic_with_wrong_row_width(tmp_path):
    bad = tmp_path / "short.txt"
    bad.write_text('{"Loop": "wrap", "Frames": [[0.033, 0, 0.9, 0, 1, 0, 0, 0]]}')
    with pytest.raises(MotionFormatError, match=r"expected \(T, 44\)"):
        load_deepmimic(bad)


def test_cmu_amp_with_other_bodies(tmp_path):
    buf = io.BytesIO()
    np.savez(
        buf,
        rotation=np.zeros((5, 3, 4)),
        root_translation=np.zeros((5, 3)),
        fps=np.array(60.0),
        node_names=np.array(["a", "b", "c"]),
    )
    bad = tmp_path / "other.npz"
    bad.write_bytes(buf.getvalue())
    with pytest.raises(MotionFormatError, match="node names"):
        load_cmu_amp(bad)
    assert zipfile.is_zipfile(bad)
