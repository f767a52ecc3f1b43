"""Tests for the strict BVH reader: every malformed input, the kinematics, and real files."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np
import pytest

from racon.motion.bvh import BvhData, load_bvh, parse_bvh
from racon.motion.errors import MotionFormatError

SOURCE = "test.bvh"
CMU_UNIT_M = 0.056444  # CMU BVH: 1 unit = 0.056444 m

# Line numbers matter for the messages: rows are lines 19 and 20.
TWO_JOINTS = """\
HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Spine
  {
    OFFSET 0 2 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 1 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.5
0 0 0 0 0 0 0 0 0
1 2 3 0 0 0 0 0 0
"""

# Root -> Upper -> Lower; frame 2 turns the root 90° about Z and Upper 90° about X.
CHAIN = """\
HIERARCHY
ROOT Root
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation
  JOINT Upper
  {
    OFFSET 0 2 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    JOINT Lower
    {
      OFFSET 0 0 1
      CHANNELS 3 Zrotation Yrotation Xrotation
      End Site
      {
        OFFSET 0 0 1
      }
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
0 0 0 0 0 0 0 0 0 0 0 0
10 0 0 90 0 0 0 0 90 0 0 0
"""


def rot_x(degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def rot_y(degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_z(degrees: float) -> np.ndarray:
    c, s = np.cos(np.radians(degrees)), np.sin(np.radians(degrees))
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def single_joint(channels: str, row: str) -> str:
    """A root with the given channels and one End Site at (0, 0, 1), one frame."""
    count = len(channels.split())
    return (
        f"HIERARCHY\nROOT A\n{{\n  OFFSET 0 0 0\n  CHANNELS {count} {channels}\n"
        "  JOINT B\n  {\n    OFFSET 0 0 1\n    CHANNELS 0\n  }\n}\n"
        f"MOTION\nFrames: 1\nFrame Time: 0.01\n{row}\n"
    )


def parse_error(text: str) -> str:
    with pytest.raises(MotionFormatError) as caught:
        parse_bvh(text, source=SOURCE)
    assert caught.value.source == SOURCE
    message = str(caught.value)
    assert message.startswith(f"{SOURCE}: ")
    return message


# --- malformed files ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("old", "new", "expected"),
    [
        ("HIERARCHY\n", "", "missing HIERARCHY keyword"),
        ("ROOT Hips", "JOINT Hips", "missing ROOT joint after HIERARCHY (found 'JOINT' at line 2)"),
        ("MOTION\n", "", "missing MOTION section after the hierarchy (found 'Frames:' at line 16)"),
        (
            "MOTION\nFrames: 2\nFrame Time: 0.5\n0 0 0 0 0 0 0 0 0\n1 2 3 0 0 0 0 0 0\n",
            "",
            "missing MOTION section after the hierarchy",
        ),
        ("Frames: 2\n", "", 'missing "Frames:" line after MOTION (at line 17)'),
        ("Frame Time: 0.5\n", "", 'missing "Frame Time:" line'),
        ("    }\n  }\n}\n", "    }\n  }\n", "unbalanced braces: joint 'Hips' opened at line 2"),
        ("  }\n}\n", "  }\n}\n}\n", "unbalanced braces: unexpected '}' at line 16"),
        (
            "    End Site",
            "    SCALE 2\n    End Site",
            "unknown keyword 'SCALE' at line 10 in joint 'Spine'",
        ),
        ("OFFSET 0 2 0", "OFSET 0 2 0", "unknown keyword 'OFSET' at line 8 in joint 'Spine'"),
        (
            "CHANNELS 3 Zrotation",
            "CHANNELS 4 Zrotation",
            "CHANNELS of joint 'Spine' at line 9 declares 4 channels but lists 3",
        ),
        (
            "Yrotation Xrotation\n    End",
            "Yrotation Wrotation\n    End",
            "unknown channel name 'Wrotation' for joint 'Spine' at line 9",
        ),
        (
            "JOINT Spine",
            "JOINT Hips",
            "duplicate joint name 'Hips' at line 6 (first defined at line 2)",
        ),
        ("Frames: 2", "Frames: 3", "declares 3 frames but has 2 frame rows (truncated file?)"),
        ("Frames: 2", "Frames: 1", "declares 1 frames but has 2 frame rows"),
        ("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 0", "frame 2 (line 20) has 8 values, expected 9"),
        ("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 0 0 0", "frame 2 (line 20) has 10 values, expected 9"),
        (
            "1 2 3 0 0 0 0 0 0",
            "1 2 abc 0 0 0 0 0 0",
            "non-numeric value 'abc' in frame 2 (line 20)",
        ),
        ("1 2 3 0 0 0 0 0 0", "1 2 3 0 0 0 0 1,5 0", "non-numeric value '1,5' in frame 2"),
        (
            "Frames: 2\nFrame Time: 0.5\n0 0 0 0 0 0 0 0 0\n1 2 3 0 0 0 0 0 0\n",
            "Frames: 0\nFrame Time: 0.5\n",
            "the file declares zero frames",
        ),
        ("Frames: 2", "Frames: two", "Frames: 'two' at line 17 is not a whole number"),
    ],
)
def test_malformed_file_names_source_and_problem(old: str, new: str, expected: str) -> None:
    assert old in TWO_JOINTS
    assert expected in parse_error(TWO_JOINTS.replace(old, new, 1))


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", "1e999"])
def test_non_finite_values_report_the_frame_and_channel(value: str) -> None:
    text = TWO_JOINTS.replace("1 2 3 0 0 0 0 0 0", f"1 2 3 0 0 0 0 {value} 0")
    message = parse_error(text)
    assert "NaN or infinite value" in message
    assert "frame 2 (line 20), channel Spine Yrotation" in message


def test_non_finite_values_report_the_first_bad_frame() -> None:
    text = TWO_JOINTS.replace("0 0 0 0 0 0 0 0 0", "0 0 0 0 0 inf 0 0 0").replace(
        "1 2 3 0 0 0 0 0 0", "nan 2 3 0 0 0 0 0 0"
    )
    assert "in frame 1 (line 19), channel Hips Xrotation" in parse_error(text)


@pytest.mark.parametrize("seconds", ["0", "-0.01", "nan", "inf", "fast"])
def test_frame_time_must_be_positive_and_finite(seconds: str) -> None:
    message = parse_error(TWO_JOINTS.replace("Frame Time: 0.5", f"Frame Time: {seconds}"))
    assert f"Frame Time must be a positive number of seconds, got {seconds!r}" in message


def test_a_second_root_is_rejected() -> None:
    text = TWO_JOINTS.replace("MOTION", "ROOT Other\n{\n}\nMOTION")
    assert "a second ROOT at line 16: only one ROOT is supported" in parse_error(text)


def test_offset_and_end_site_problems_are_reported() -> None:
    assert "OFFSET of joint 'Spine' at line 8 needs 3 numbers, got 2" in parse_error(
        TWO_JOINTS.replace("OFFSET 0 2 0", "OFFSET 0 2")
    )
    assert "non-numeric OFFSET of joint 'Spine' at line 8" in parse_error(
        TWO_JOINTS.replace("OFFSET 0 2 0", "OFFSET 0 two 0")
    )
    assert "expected CHANNELS in joint 'Spine', found 'JOINT' at line 9" in parse_error(
        TWO_JOINTS.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "JOINT")
    )
    assert "joint 'Spine' has more than one End Site" in parse_error(
        TWO_JOINTS.replace(
            "    End Site", "    End Site\n    {\n      OFFSET 0 1 0\n    }\n    End Site"
        )
    )


def test_repeated_channel_is_rejected() -> None:
    text = TWO_JOINTS.replace(
        "Zrotation Yrotation Xrotation\n    End", "Zrotation Zrotation Xrotation\n    End"
    )
    assert "repeated channel for joint 'Spine' at line 9" in parse_error(text)


def test_unknown_joint_name_is_reported() -> None:
    data = parse_bvh(TWO_JOINTS, source=SOURCE)
    with pytest.raises(MotionFormatError, match=r"^test\.bvh: no joint named 'Tail'$"):
        data.joint_index("Tail")


# --- structure and kinematics ---------------------------------------------------------------


def test_structure_is_read_as_written() -> None:
    data = parse_bvh(TWO_JOINTS, source=SOURCE)
    assert isinstance(data, BvhData)
    assert data.source == SOURCE
    assert [joint.name for joint in data.joints] == ["Hips", "Spine"]
    assert [joint.parent for joint in data.joints] == [-1, 0]
    hips, spine = data.joints
    assert hips.channels == (
        "Xposition",
        "Yposition",
        "Zposition",
        "Zrotation",
        "Yrotation",
        "Xrotation",
    )
    assert spine.channels == ("Zrotation", "Yrotation", "Xrotation")
    np.testing.assert_array_equal(spine.offset, [0, 2, 0])
    assert hips.end_site is None
    np.testing.assert_array_equal(spine.end_site, [0, 1, 0])
    assert data.frame_time == 0.5
    assert data.fps == 2.0
    assert data.values.shape == (2, 9)
    assert data.values.dtype == np.float64
    assert data.joint_index("Spine") == 1
    assert data.children(0) == [1]
    assert data.children(1) == []


def test_forward_kinematics_of_a_chain_matches_hand_computation() -> None:
    data = parse_bvh(CHAIN, source=SOURCE)
    positions, rotations = data.forward_kinematics()
    assert positions.shape == (2, 3, 3)
    assert rotations.shape == (2, 3, 3, 3)
    # Rest pose: offsets add up.
    np.testing.assert_allclose(positions[0], [[0, 0, 0], [0, 2, 0], [0, 2, 1]], atol=1e-12)
    # Frame 2: Upper = (10,0,0) + Rz90 (0,2,0) = (8,0,0);
    # Lower = Upper + Rz90 Rx90 (0,0,1) = (8,0,0) + Rz90 (0,-1,0) = (9,0,0).
    np.testing.assert_allclose(positions[1], [[10, 0, 0], [8, 0, 0], [9, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(rotations[1, 2], rot_z(90) @ rot_x(90), atol=1e-12)


def test_channel_order_zyx_and_xyz_give_different_correct_results() -> None:
    zyx = parse_bvh(single_joint("Zrotation Yrotation Xrotation", "90 0 90"), SOURCE)
    xyz = parse_bvh(single_joint("Xrotation Yrotation Zrotation", "90 0 90"), SOURCE)
    # Rz90 Rx90 (0,0,1) = Rz90 (0,-1,0) = (1,0,0); Rx90 Rz90 (0,0,1) = Rx90 (0,0,1) = (0,-1,0).
    np.testing.assert_allclose(zyx.forward_kinematics()[0][0, 1], [1, 0, 0], atol=1e-12)
    np.testing.assert_allclose(xyz.forward_kinematics()[0][0, 1], [0, -1, 0], atol=1e-12)


def test_local_rotations_are_the_product_in_listed_order() -> None:
    angles = {"Z": 30.0, "X": -50.0, "Y": 75.0}  # Bandai's order is Z X Y
    data = parse_bvh(single_joint("Zrotation Xrotation Yrotation", "30 -50 75"), SOURCE)
    rotations = data.local_rotations()
    assert rotations.shape == (1, 2, 3, 3)
    expected = rot_z(angles["Z"]) @ rot_x(angles["X"]) @ rot_y(angles["Y"])
    np.testing.assert_allclose(rotations[0, 0], expected, atol=1e-12)
    np.testing.assert_array_equal(rotations[0, 1], np.eye(3))  # no rotation channels


def test_position_channels_replace_the_offset() -> None:
    text = TWO_JOINTS.replace("OFFSET 0 0 0", "OFFSET 5 5 5").replace(
        "CHANNELS 3 Zrotation Yrotation Xrotation",
        "CHANNELS 4 Yposition Zrotation Yrotation Xrotation",
    )
    text = text.replace("0 0 0 0 0 0 0 0 0\n", "0 0 0 0 0 0 2 0 0 0\n")
    text = text.replace("1 2 3 0 0 0 0 0 0\n", "1 2 3 0 0 0 7 0 0 0\n")
    data = parse_bvh(text, SOURCE)
    translations = data.local_translations()
    np.testing.assert_allclose(translations[:, 0], [[0, 0, 0], [1, 2, 3]])
    # Only the axis that has a channel is replaced; X and Z keep the OFFSET's values.
    np.testing.assert_allclose(translations[:, 1], [[0, 2, 0], [0, 7, 0]])
    np.testing.assert_allclose(data.forward_kinematics()[0][1, 1], [1, 9, 3])


def test_crlf_tabs_bom_and_trailing_blank_lines_are_accepted() -> None:
    text = "\ufeff" + TWO_JOINTS.replace("  ", "\t").replace("\n", "\r\n") + "\r\n\r\n"
    data = parse_bvh(text, SOURCE)
    assert data.values.shape == (2, 9)
    np.testing.assert_array_equal(data.values[1, :3], [1, 2, 3])


def test_load_bvh_reads_utf8_and_latin1(tmp_path: Path) -> None:
    text = TWO_JOINTS.replace("Spine", "Épaule")
    for encoding in ("utf-8", "latin-1"):
        path = tmp_path / f"{encoding}.bvh"
        path.write_bytes(text.encode(encoding))
        data = load_bvh(path)
        assert data.source == str(path)
        assert data.joints[1].name == "Épaule"


def test_load_bvh_errors_name_the_path(tmp_path: Path) -> None:
    path = tmp_path / "broken.bvh"
    path.write_text(TWO_JOINTS.replace("Frames: 2", "Frames: 5"))
    with pytest.raises(MotionFormatError, match="declares 5 frames") as caught:
        load_bvh(path)
    assert str(caught.value).startswith(f"{path}: ")


# --- real files -----------------------------------------------------------------------------


def shared_mocap_dir() -> Path:
    configured = os.environ.get("RACON_SHARED_MOCAP")
    if configured:
        return Path(configured)
    return Path(__file__).resolve().parents[2] / "shared" / "data" / "mocap"


def shared_file(relative: str) -> Path:
    path = shared_mocap_dir() / relative
    if not path.is_file():
        pytest.skip(f"shared mocap data not found: {path}")
    return path


@pytest.mark.shared_data
def test_cmu_file_parses_with_plausible_y_up_hips() -> None:
    data = load_bvh(shared_file("cmu_bvh/104_41.bvh"))
    assert len(data.joints) == 31
    assert data.fps == pytest.approx(120, abs=0.01)
    assert data.values.shape == (1559, 96)
    positions, _ = data.forward_kinematics()
    hips, head, toe = (data.joint_index(name) for name in ("Hips", "Head", "LeftToeBase"))
    hip_height_m = positions[:, hips, 1].mean() * CMU_UNIT_M
    assert 0.8 < hip_height_m < 1.1
    # Y is up: the head stands above the hips, the hips above the toes, mostly along Y.
    body = (positions[:, head] - positions[:, toe]).mean(axis=0)
    assert positions[:, head, 1].mean() > positions[:, hips, 1].mean() > positions[:, toe, 1].mean()
    assert body[1] > 3 * max(abs(body[0]), abs(body[2]))


@pytest.mark.shared_data
def test_bandai_member_parses_and_supports_the_replace_rule() -> None:
    archive = shared_file("bandai/bandai-locomotion.zip")
    with zipfile.ZipFile(archive) as members:
        text = members.read("dataset-2/dataset-2_walk_normal_001.bvh").decode("utf-8")
    data = parse_bvh(text, source=f"{archive}:dataset-2_walk_normal_001.bvh")
    assert len(data.joints) == 22
    assert data.fps == pytest.approx(30, abs=0.01)
    assert all(len(joint.channels) == 6 for joint in data.joints)
    # The evidence for "position channels replace the OFFSET": below the hips they equal it.
    translations = data.local_translations()
    spine = data.joint_index("Spine")
    np.testing.assert_allclose(
        translations[:, spine],
        np.tile(data.joints[spine].offset, (len(translations), 1)),
        atol=1e-3,
    )
    # Replacing gives a hip height of about 0.9 m (adding would double it); centimetres, Y up.
    positions, _ = data.forward_kinematics()
    assert 0.8 < positions[:, data.joint_index("Hips"), 1].mean() / 100 < 1.1
